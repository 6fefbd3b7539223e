"""OpenEXR I/O for float32 images: alpha maps (one channel) and frames (RGBA), with string header
attributes. Writes are atomic and ZIP-compressed; no time stamps, so equal pixels give equal bytes."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR

from pipeline.io.atomic import atomic_path


class ExrError(ValueError):
    """An EXR file that cannot be read."""


def write_exr(path: str | Path, channels: dict[str, np.ndarray], header: dict[str, str] | None = None) -> None:
    """Write (h, w) float32 `channels` (name → array; "R", "G", "B", "A" or "Y" …) and string
    `header` attributes to `path` atomically. Row 0 is the top scanline of the image."""
    shapes = {np.asarray(a).shape for a in channels.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise ValueError(f"channels must be 2D arrays of one shape, got {shapes}")
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    hdr.update({k: str(v) for k, v in (header or {}).items()})
    chans = {k: np.ascontiguousarray(a, dtype=np.float32) for k, a in channels.items()}
    with atomic_path(path) as tmp:
        with OpenEXR.File(hdr, chans) as f:
            f.write(str(tmp))


def read_exr(path: str | Path) -> tuple[dict[str, np.ndarray], dict]:
    """Read an EXR: (channel name → (h, w) array, header dict)."""
    if not Path(path).is_file():  # checked here: the OpenEXR library would print its own message too
        raise ExrError(f"{path}: no such EXR file")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            header = dict(f.header())
            channels = {k: np.array(c.pixels) for k, c in f.channels().items()}
    except Exception as exc:  # OpenEXR raises plain RuntimeError/ValueError with the reason
        raise ExrError(f"{path}: cannot read EXR ({exc})") from None
    return channels, header
