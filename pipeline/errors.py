"""The pipeline's failure that is not the user's input: a stage that cannot produce a valid output
(a non-finite result, a singular system, a runaway sheet). Bad input is `pipeline.scene.SceneError`."""
from __future__ import annotations


class StageError(RuntimeError):
    """A stage could not produce a valid output; nothing was published. The message is one line for
    the user, naming the step (or file) and what went wrong; the command lines exit with 1."""
