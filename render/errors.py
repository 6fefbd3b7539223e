"""The render stage's error: a missing or inconsistent input, or a Mitsuba variant that cannot run.
The message is one line for the user (the CLI prints it and exits non-zero)."""
from __future__ import annotations


class RenderError(RuntimeError):
    """A frame that cannot be rendered; the message is one line for the user."""
