"""The Mitsuba 3 stage of tearsheet: variant choice, the paper BSDF, scene assembly from the step
mesh and texture set, frame rendering to EXR, previews, image diff and the test references.

Entry point: `python -m render {frame,preview,diff,references} ...` (see `render.cli`); from Python,
`render.render_frame(scene, out, step)` renders one frame of a build folder."""

from typing import Any as _Any

_API = {"render_frame": "render.frame", "FrameStats": "render.frame", "write_previews": "render.preview",
        "compare_files": "render.imagediff", "RenderError": "render.errors"}
__all__ = sorted(_API)


def __getattr__(name: str) -> _Any:  # imported on first use: `import render` does not start Mitsuba
    if name not in _API:
        raise AttributeError(f"module 'render' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value
    return value
