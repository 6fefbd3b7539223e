"""Previews of a build's frames under OUT/preview/: one tonemapped sRGB PNG per frame
(frame_NNNN.png), a contact sheet (contact_sheet.png), an animated GIF (animation.gif) and, when an
ffmpeg executable is found (`imageio-ffmpeg`'s bundled one, else `ffmpeg` on PATH), an H.264 MP4
(animation.mp4, yuv420p, even frame size).

Tonemapping: linear radiance × 2^exposure, clipped to [0, 1], sRGB transfer curve (IEC 61966-2-1),
8 bits. One fixed exposure for all frames, so the animation does not flicker."""
from __future__ import annotations

import io
import math
import shutil
import subprocess
from pathlib import Path
from typing import Callable

import numpy as np
from PIL import Image, ImageDraw

from pipeline.io.atomic import write_bytes
from pipeline.io.layout import Layout

from .errors import RenderError
from .imagediff import read_rgba

CONTACT_WIDTH = 160  # px per thumbnail on the contact sheet
GIF_FRAME_MS = 100


def srgb_8bit(rgb: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """(h, w, 3) linear radiance → (h, w, 3) uint8 sRGB."""
    x = np.clip(np.asarray(rgb, np.float64) * 2.0 ** exposure, 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return (s * 255 + 0.5).astype(np.uint8)


def over_background(rgba: np.ndarray, header: dict) -> np.ndarray:
    """(h, w, 3) premultiplied RGBA composited over the frame's `background` header radiance (the
    environment the frame's matte cut away; black when the header has none)."""
    try:
        bg = np.array([float(x) for x in str(header.get("background", "0 0 0")).split()][:3])
    except ValueError:
        bg = np.zeros(3)
    if bg.shape != (3,):
        bg = np.zeros(3)
    return rgba[:, :, :3] + (1.0 - rgba[:, :, 3:4]) * bg


def _png_bytes(image: Image.Image) -> bytes:
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    return buf.getvalue()


def contact_sheet(images: list[Image.Image], labels: list[str]) -> Image.Image:
    """The images as a labelled grid of CONTACT_WIDTH-wide thumbnails (about square overall)."""
    w0, h0 = images[0].size
    tw, th = CONTACT_WIDTH, max(1, round(CONTACT_WIDTH * h0 / w0))
    cols = math.ceil(math.sqrt(len(images)))
    rows = math.ceil(len(images) / cols)
    sheet = Image.new("RGB", (cols * tw, rows * (th + 12)), (0, 0, 0))
    draw = ImageDraw.Draw(sheet)
    for i, (img, label) in enumerate(zip(images, labels)):
        x, y = (i % cols) * tw, (i // cols) * (th + 12)
        sheet.paste(img.resize((tw, th), Image.Resampling.BILINEAR), (x, y))
        draw.text((x + 2, y + th), label, fill=(220, 220, 220))
    return sheet


def write_previews(out: str | Path, exposure: float = 0.0, log: Callable[[str], None] = print) -> list[Path]:
    """Write the PNGs, contact sheet and GIF of every OUT/frames/frame_NNNN.exr; returns the paths."""
    layout = Layout(out)
    frames = layout.frames()
    if not frames:
        raise RenderError(f"{layout.frames_dir}: no frame_NNNN.exr to preview; render frames first")
    folder = layout.preview_dir
    images, labels, written = [], [], []
    for path in frames:
        rgba, header = read_rgba(path)
        img = Image.fromarray(srgb_8bit(over_background(rgba, header), exposure), "RGB")
        dest = folder / (path.stem + ".png")
        write_bytes(dest, _png_bytes(img))
        images.append(img)
        labels.append(path.stem.replace("frame_", "step "))
        written.append(dest)
    sheet = folder / "contact_sheet.png"
    write_bytes(sheet, _png_bytes(contact_sheet(images, labels)))
    gif = folder / "animation.gif"
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=GIF_FRAME_MS, loop=0)
    write_bytes(gif, buf.getvalue())
    written += [sheet, gif]
    mp4 = folder / "animation.mp4"
    if write_mp4(mp4, images):
        written.append(mp4)
    log(f"preview: {len(frames)} frame PNG(s), {sheet}, {gif}" + (f", {mp4}" if mp4 in written else
                                                                  " (no ffmpeg: no MP4)"))
    return written


def ffmpeg_executable() -> str | None:
    """imageio-ffmpeg's bundled ffmpeg, else `ffmpeg` on PATH, else None."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def write_mp4(path: Path, images: list[Image.Image], fps: float = 1000.0 / GIF_FRAME_MS) -> bool:
    """Encode `images` as an H.264 MP4 at `path` (atomically); False when no ffmpeg is found."""
    exe = ffmpeg_executable()
    if exe is None:
        return False
    w, h = images[0].size
    w2, h2 = w - w % 2, h - h % 2  # yuv420p needs even sizes
    raw = b"".join(np.asarray(img)[:h2, :w2].tobytes() for img in images)
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    path.parent.mkdir(parents=True, exist_ok=True)
    cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w2}x{h2}",
           "-r", f"{fps:g}", "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-fflags", "+bitexact", str(tmp)]
    result = subprocess.run(cmd, input=raw, capture_output=True)
    if result.returncode != 0:
        tmp.unlink(missing_ok=True)
        raise RenderError(f"{path}: ffmpeg failed ({result.stderr.decode(errors='replace').strip().splitlines()[-1:]})")
    tmp.replace(path)
    return True
