"""The texture stage's output (`python -m pipeline texture SCENE --step N`): one step's texture set
written into a temporary folder beside OUT/tex/step_NNNN/ and renamed into place, manifest last."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.errors import StageError
from pipeline.io.atomic import old_prefix, remove_stale_temps, temp_prefix, write_json
from pipeline.io.exr import write_exr
from pipeline.io.layout import MANIFEST_FILE, Layout
from pipeline.io.ply import write_ply
from pipeline.geometry import vertex_normals
from pipeline.io.versions import stage_versions, versions_comment, versions_line
from pipeline.scene import Scene
from pipeline.texture.inputs import read_step
from pipeline.texture.ribbons import TextureSet, bake

STAGE = "texture"
SHEET_FILE = "sheet.ply"  # the sheet with the crack bands cut away (the step mesh when there are none)


def _f32(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def _vertex_fields(pos: np.ndarray, uv: np.ndarray, faces: np.ndarray, normals: bool) -> dict:
    """A mesh's PLY vertex fields: x y z, with `normals` nx ny nz (area-weighted, faces counter-
    clockwise in rest space, so the normal is the sheet's front), then u v."""
    fields = {"x": _f32(pos[:, 0]), "y": _f32(pos[:, 1]), "z": _f32(pos[:, 2])}
    if normals:
        nrm = vertex_normals(pos, faces)
        fields.update({"nx": _f32(nrm[:, 0]), "ny": _f32(nrm[:, 1]), "nz": _f32(nrm[:, 2])})
    fields.update({"u": _f32(uv[:, 0]), "v": _f32(uv[:, 1])})
    return fields


def write_texture_set(scene: Scene, texset: TextureSet, folder: Path, bounds: list | None = None) -> dict:
    """Write the files of `texset` into the (empty) `folder`, the manifest last; returns it.
    bounds: the whole shot's 3D box [[xmin, ymin, zmin], [xmax, ymax, zmax]] (m) from the
    simulation's .done record (shell scenes), which the render's default camera frames."""
    tex = scene.texture
    size = np.array([scene.sheet.width, scene.sheet.height])
    versions, comment = stage_versions(STAGE), versions_comment(STAGE)
    shell = scene.simulation.mechanics == "shell"  # a 3D sheet: meshes carry vertex normals
    entries = []
    for cb in texset.cracks:
        for r in cb.sides:
            write_ply(folder / f"{r.name}.ply", _vertex_fields(r.pos, r.uv, r.faces, shell), r.faces, comment)
            write_exr(folder / f"{r.name}.exr", {"Y": r.alpha},
                      {"tearsheet_crack": str(r.crack), "tearsheet_side": str(r.side),
                       "tearsheet_texel_size": repr(float(tex.texel_size)),
                       "tearsheet_scene_digest": scene.stage_digest(STAGE), "tearsheet_versions": versions_line(STAGE)})
            entries.append({"crack": r.crack, "side": r.side, "mesh": f"{r.name}.ply", "alpha": f"{r.name}.exr",
                            "texels": [int(r.alpha.shape[1]), int(r.alpha.shape[0])],
                            "s_range": [float(r.s_range[0]), float(r.s_range[1])]})
    sh = texset.sheet
    uv = sh.rest / size
    write_ply(folder / SHEET_FILE, _vertex_fields(sh.pos, uv, sh.faces, shell), sh.faces, comment)
    manifest = {"step": texset.step, "scene_digest": scene.stage_digest(STAGE), "texel_size": float(tex.texel_size),
                "fringe_width": float(tex.fringe_width), "sheet": SHEET_FILE,
                "ribbons": sorted(entries, key=lambda e: (e["crack"], e["side"])), "versions": versions}
    if bounds is not None:
        manifest["bounds"] = bounds
    write_json(folder / MANIFEST_FILE, manifest)
    return manifest


def _bad_count(a: np.ndarray) -> int:
    """How many values of `a` are not finite as written (float32: a float64 beyond 3.4e38 is inf)."""
    with np.errstate(over="ignore"):
        return int(np.size(a) - np.count_nonzero(np.isfinite(np.asarray(a, dtype=np.float32))))


def non_finite(texset: TextureSet) -> str | None:
    """None when every array of `texset` is finite as it will be written, else what is not (for the
    error line). Vectorized per array: cheap beside the bake."""
    for cb in texset.cracks:
        for r in cb.sides:
            for what, a in (("alpha map", r.alpha), ("ribbon positions", r.pos), ("ribbon uv", r.uv)):
                if bad := _bad_count(a):
                    return f"crack {r.crack} side {r.side}: {bad} non-finite {what} value(s)"
    sh = texset.sheet
    for what, a in (("sheet positions", sh.pos), ("sheet rest positions", sh.rest)):
        if bad := _bad_count(a):
            return f"{bad} non-finite {what} value(s)"
    return None


def _shot_bounds(layout: Layout) -> list | None:
    """The shot's 3D box from OUT/sim/.done (present for shell scenes), or None."""
    try:
        bounds = json.loads(layout.sim_done.read_text()).get("bounds")
    except (OSError, ValueError, AttributeError):
        return None
    ok = (isinstance(bounds, list) and len(bounds) == 2
          and all(isinstance(c, list) and len(c) == 3 and all(isinstance(v, (int, float)) for v in c) for c in bounds))
    return bounds if ok else None


def _replace_folder(tmp: Path, final: Path) -> None:
    """Move the finished folder `tmp` to `final`, replacing an older one."""
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=old_prefix(final.name), dir=final.parent))
        os.replace(final, old / final.name)
        os.replace(tmp, final)
        shutil.rmtree(old)
    else:
        os.replace(tmp, final)


def bake_step(scene: Scene, out_dir: str | Path, step: int, log: Callable[[str], None] = print) -> TextureSet:
    """Bake step `step` of `scene`: read OUT/sim/step_NNNN.*, write OUT/tex/step_NNNN/.

    The folder is assembled under a temporary name beside it and renamed into place at the end, so a
    failed bake leaves neither a manifest nor stray files; what a killed bake of this step left (its
    temporary folder, a half-finished folder swap) is removed first, unless its writer still runs.
    Bad input raises SceneError, a texture set with a non-finite value StageError (one line)."""
    t0 = time.perf_counter()
    mesh, cracks = read_step(scene, out_dir, step)
    texset = bake(scene, mesh, cracks, step)
    layout = Layout(out_dir)
    final = layout.tex_step(step)
    bad = non_finite(texset)
    if bad is not None:
        raise StageError(f"texture step {step}: {bad}; nothing written to {final}")
    tex_dir = layout.tex_dir
    made_tex_dir = not tex_dir.exists()
    tex_dir.mkdir(parents=True, exist_ok=True)
    removed = remove_stale_temps(tex_dir, final.name)
    if removed:
        log(f"texture {final}: removed {len(removed)} stale temporary file(s) of a killed bake")
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(final.name), suffix=".tmp", dir=tex_dir))
    try:
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private; the folder is an ordinary output
        write_texture_set(scene, texset, tmp, _shot_bounds(layout))
        _replace_folder(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if made_tex_dir:
            try:
                tex_dir.rmdir()
            except OSError:
                pass
        raise
    texels = sum(r.alpha.size for cb in texset.cracks for r in cb.sides)
    sheet = texset.sheet
    trimmed = f", sheet: {sheet.clipped} triangle(s) clipped, {len(sheet.faces)} in all"
    log(f"texture {final}: {len(texset.cracks)} crack(s), {2 * len(texset.cracks)} ribbon(s), "
        f"{texels / 1e6:.2f} Mtexel{trimmed}, {time.perf_counter() - t0:.3f} s")
    return texset
