"""The image-test references: three tiny shots (tests/scenes/ref_flat.toml, ref_torn.toml, ref_closed.toml) rendered
from `render.fixtures` inputs and stored per variant as tests/references/<variant>/<shot>.exr
(half-float RGBA, ZIP: ~11 KB each). `python -m render references` (`make references`)
re-renders them; tests compare fresh renders against them with `render.imagediff`."""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np
import OpenEXR

from pipeline.io.atomic import atomic_path
from pipeline.scene import load_scene

from .fixtures import write_closed_fixture, write_flat_fixture, write_torn_fixture
from .frame import render_frame
from .imagediff import read_rgba
from .variant import choose_variant

ROOT = Path(__file__).resolve().parents[1]
SCENES_DIR = ROOT / "tests" / "scenes"
REFERENCES_DIR = ROOT / "tests" / "references"
FIXTURES: dict[str, Callable[..., None]] = {"ref_flat": write_flat_fixture, "ref_torn": write_torn_fixture,
                                            "ref_closed": write_closed_fixture}


def reference_path(shot: str, variant: str) -> Path:
    return REFERENCES_DIR / variant / f"{shot}.exr"


def reference_scene(shot: str) -> Any:
    return load_scene(SCENES_DIR / f"{shot}.toml")


def render_shot(scene: Any, shot: str, dest: Path, variant: str | None = None,
                fixture: Callable[..., None] | None = None, log: Callable[[str], None] = lambda s: None) -> Path:
    """Render `scene` on the inputs of `shot`'s fixture (or `fixture(out, scene)`) to `dest`."""
    with tempfile.TemporaryDirectory(prefix=f"tearsheet-{shot}-") as out:
        (fixture or FIXTURES[shot])(out, scene)
        return Path(render_frame(scene, out, 0, log=log, dest=dest, variant=variant).path)


def write_half_rgba(path: Path, rgba: np.ndarray, header: dict[str, str]) -> None:
    """(h, w, 4) RGBA as a half-float ZIP EXR, atomically (references only: frames stay float32)."""
    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    hdr.update(header)
    chans = {c: np.ascontiguousarray(rgba[:, :, i], dtype=np.float16) for i, c in enumerate("RGBA")}
    with atomic_path(path) as tmp:
        with OpenEXR.File(hdr, chans) as f:
            f.write(str(tmp))


def render_references(log: Callable[[str], None] = print, variant: str | None = None) -> list[Path]:
    """Re-render every reference shot on `variant` (default: the run-time choice)."""
    variant = variant or choose_variant("auto", log=log)
    written = []
    for shot in FIXTURES:
        scene = reference_scene(shot)
        dest = reference_path(shot, variant)
        with tempfile.TemporaryDirectory() as tmp:
            frame = render_shot(scene, shot, Path(tmp) / "frame.exr", variant=variant)
            rgba, header = read_rgba(frame)
        keep = {k: header[k] for k in ("variant", "spp", "seed", "scene_digest", "mitsuba_version")}
        write_half_rgba(dest, rgba, keep)
        log(f"reference {shot}: {dest} ({dest.stat().st_size} bytes)")
        written.append(dest)
    return written
