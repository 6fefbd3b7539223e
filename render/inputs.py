"""Reading one step's render inputs from the build folder: the texture set `tex/step_NNNN/` as its
`manifest.json` lists it — the sheet mesh and the torn-edge ribbons with their alpha maps — and
nothing else (the render stage never reads `sim/`). No Mitsuba here: plain arrays."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.io.exr import ExrError, read_exr
from pipeline.io.layout import Layout
from pipeline.io.ply import PlyError, read_ply

from .errors import RenderError


@dataclass(frozen=True)
class MeshData:
    """A triangle mesh: `positions` (n, 3) float32 m, `uv` (n, 2) float32, `faces` (m, 3) uint32,
    `normals` (n, 3) float32 unit vertex normals when the PLY has `nx ny nz` (else None: flat
    shading from the faces)."""

    name: str
    positions: np.ndarray
    uv: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None


@dataclass(frozen=True)
class Ribbon:
    """A torn-edge strip: its mesh and alpha map (nv, nu) float32, row 0 ↔ v ≈ 0, column 0 ↔ u ≈ 0."""

    crack: int
    side: int
    mesh: MeshData
    alpha: np.ndarray


@dataclass(frozen=True)
class StepInputs:
    """Everything one frame shows: the sheet and its ribbons; `files` lists what was read;
    `texel_size` (m) of the alpha maps; `bounds` ((3,), (3,)) m, the whole shot's bounding box when
    the manifest gives one (3D sheets), else None."""

    step: int
    sheet: MeshData
    ribbons: tuple[Ribbon, ...]
    files: tuple[str, ...]
    texel_size: float = 0.0
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None


def read_mesh(path: Path, name: str) -> MeshData:
    """A PLY with float vertex fields x y z u v and triangles (RenderError when unusable)."""
    try:
        fields, faces = read_ply(path)
    except FileNotFoundError:
        raise RenderError(f"{path}: missing") from None
    except PlyError as exc:
        raise RenderError(str(exc)) from None
    missing = [k for k in ("x", "y", "z", "u", "v") if k not in fields]
    if missing:
        raise RenderError(f"{path}: vertex fields {', '.join(missing)} missing (need x y z u v)")
    n = len(fields["x"])
    if n == 0 or len(faces) == 0:
        raise RenderError(f"{path}: empty mesh ({n} vertices, {len(faces)} faces)")
    if faces.min() < 0 or faces.max() >= n:
        raise RenderError(f"{path}: face indices outside 0..{n - 1}")
    positions = np.stack([fields[k] for k in ("x", "y", "z")], axis=1).astype(np.float32)
    uv = np.stack([fields["u"], fields["v"]], axis=1).astype(np.float32)
    if not (np.isfinite(positions).all() and np.isfinite(uv).all()):
        raise RenderError(f"{path}: non-finite vertex positions or texture coordinates")
    normals = None
    if all(k in fields for k in ("nx", "ny", "nz")):
        normals = np.stack([fields[k] for k in ("nx", "ny", "nz")], axis=1).astype(np.float32)
        length = np.linalg.norm(normals, axis=1)
        if not (np.isfinite(normals).all() and (length > 0).all()):
            raise RenderError(f"{path}: vertex normals nx ny nz must be finite and non-zero")
        normals /= length[:, None]
    return MeshData(name, positions, uv, faces.astype(np.uint32), normals)


def read_alpha(path: Path, texels: tuple[int, int]) -> np.ndarray:
    """The single-channel ("Y") alpha map at `path`, checked against `texels` = (nu, nv)."""
    try:
        channels, _ = read_exr(path)
    except ExrError as exc:
        raise RenderError(str(exc)) from None
    if "Y" not in channels:
        raise RenderError(f"{path}: no \"Y\" channel (has {', '.join(sorted(channels))})")
    alpha = np.asarray(channels["Y"], dtype=np.float32)
    nu, nv = texels
    if alpha.shape != (nv, nu):
        raise RenderError(f"{path}: alpha map is {alpha.shape[1]}x{alpha.shape[0]} texels, manifest says {nu}x{nv}")
    if not np.isfinite(alpha).all():
        raise RenderError(f"{path}: non-finite alpha values")
    return np.clip(alpha, 0.0, 1.0)


def file_in_folder(manifest_path: Path, key: str, name: object) -> Path:
    """The file `name` (a manifest field, `key` for messages) inside the texture folder holding
    `manifest_path`: a plain relative file name that stays in that folder (no absolute path, no
    "..", no link out of it), else RenderError."""
    folder = manifest_path.parent
    if not isinstance(name, str) or not name or "\0" in name:
        raise RenderError(f"{manifest_path}: {key} = {name!r}, expected the name of a file in {folder}")
    candidate = folder / name
    inside = Path(name).parts and not Path(name).is_absolute() and ".." not in Path(name).parts
    if inside:
        try:
            inside = candidate.resolve().is_relative_to(folder.resolve())
        except (OSError, RuntimeError):
            inside = False
    if not inside:
        raise RenderError(f"{manifest_path}: {key} = {name!r} leaves the texture folder {folder}; "
                          "a texture set names only its own files")
    return candidate


def _manifest_entry(path: Path, entry: object, i: int) -> tuple[int, int, str, str, tuple[int, int]]:
    try:
        crack, side = int(entry["crack"]), int(entry["side"])
        mesh, alpha = entry["mesh"], entry["alpha"]
        nu, nv = (int(x) for x in entry["texels"])
    except (TypeError, KeyError, ValueError, OverflowError) as exc:
        raise RenderError(f"{path}: ribbons[{i}]: malformed entry ({type(exc).__name__}: {exc})") from None
    if not (isinstance(mesh, str) and isinstance(alpha, str)):
        raise RenderError(f"{path}: ribbons[{i}]: mesh = {mesh!r}, alpha = {alpha!r}, expected file names")
    if nu < 1 or nv < 1:
        raise RenderError(f"{path}: ribbons[{i}].texels = [{nu}, {nv}], expected positive sizes")
    return crack, side, mesh, alpha, (nu, nv)


def read_step(out: str | Path, step: int, scene_digest: str | None = None) -> StepInputs:
    """Read step `step` from build folder `out`. With `scene_digest` (the scene's texture-stage
    digest), a texture set baked from another version of those sections is an error (stale inputs)."""
    layout = Layout(out)
    manifest_path = layout.manifest(step)
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RenderError(f"{manifest_path}: missing; bake it first with "
                          f"`python -m pipeline texture SCENE --step {step}`") from None
    except (OSError, ValueError) as exc:
        raise RenderError(f"{manifest_path}: cannot read ({exc})") from None
    if not isinstance(manifest, dict):
        raise RenderError(f"{manifest_path}: expected a JSON object")
    if manifest.get("step") != step:
        raise RenderError(f"{manifest_path}: step = {manifest.get('step')!r}, expected {step}")
    if scene_digest is not None and manifest.get("scene_digest") != scene_digest:
        raise RenderError(f"{manifest_path}: baked from another version of the scene file "
                          "(scene_digest differs); re-run the texture stage")
    files = [str(manifest_path)]
    sheet_name = manifest.get("sheet")
    if not isinstance(sheet_name, str) or not sheet_name:
        raise RenderError(f"{manifest_path}: sheet = {sheet_name!r}, expected the file name of the sheet mesh "
                          "(a texture set of an older version: re-run the texture stage)")
    sheet_path = file_in_folder(manifest_path, "sheet", sheet_name)
    sheet = read_mesh(sheet_path, "sheet")
    files.append(str(sheet_path))
    ribbons = []
    entries = manifest.get("ribbons") or []
    if not isinstance(entries, list):
        raise RenderError(f"{manifest_path}: ribbons must be a list")
    for i, entry in enumerate(entries):
        crack, side, mesh_name, alpha_name, texels = _manifest_entry(manifest_path, entry, i)
        mesh_path = file_in_folder(manifest_path, f"ribbons[{i}].mesh", mesh_name)
        alpha_path = file_in_folder(manifest_path, f"ribbons[{i}].alpha", alpha_name)
        mesh = read_mesh(mesh_path, f"crack_{crack:04d}_side{side}")
        alpha = read_alpha(alpha_path, texels)
        files += [str(mesh_path), str(alpha_path)]
        ribbons.append(Ribbon(crack, side, mesh, alpha))
    texel_size = manifest.get("texel_size", 0.0)
    if ribbons and not (isinstance(texel_size, (int, float)) and texel_size > 0):
        raise RenderError(f"{manifest_path}: texel_size = {texel_size!r}, expected a positive size (m)")
    return StepInputs(step, sheet, tuple(ribbons), tuple(files), float(texel_size or 0.0),
                      manifest_bounds(manifest_path, manifest.get("bounds")))


def manifest_bounds(path: Path, value: object) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
    """The manifest's optional `bounds` [[xmin, ymin, zmin], [xmax, ymax, zmax]] (m), checked."""
    if value is None:
        return None
    try:
        lo, hi = (tuple(float(x) for x in corner) for corner in value)
        ok = len(lo) == 3 and len(hi) == 3 and all(np.isfinite(lo + hi)) and all(a <= b for a, b in zip(lo, hi))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise RenderError(f"{path}: bounds = {value!r}, expected [[xmin, ymin, zmin], [xmax, ymax, zmax]] (m)")
    return lo, hi
