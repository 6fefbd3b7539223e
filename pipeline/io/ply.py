"""Binary little-endian PLY for triangle meshes with named per-vertex fields (no time stamps, so
equal meshes give equal bytes; `comments` carry what made the file, e.g. the versions)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.io.atomic import write_bytes

_PLY_TYPES = {np.dtype("<f4"): "float", np.dtype("<f8"): "double", np.dtype("<i4"): "int",
              np.dtype("<u1"): "uchar", np.dtype("<u4"): "uint"}
_NUMPY_TYPES = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8", "int": "<i4",
                "int32": "<i4", "uint": "<u4", "uint32": "<u4", "uchar": "<u1", "uint8": "<u1",
                "char": "<i1", "int8": "<i1", "short": "<i2", "ushort": "<u2"}


class PlyError(ValueError):
    """A PLY file this reader cannot use."""


def ply_bytes(fields: dict[str, np.ndarray], faces: np.ndarray, comments: tuple[str, ...] = ()) -> bytes:
    """Encode vertex `fields` (name → (n,) array of float32, float64, int32, uint32 or uint8) and (m, 3)
    triangle `faces` as binary little-endian PLY, with one header `comment` line per entry of
    `comments` (ASCII, one line each)."""
    names = list(fields)
    n = len(fields[names[0]]) if names else 0
    cols = []
    for name in names:
        a = np.asarray(fields[name])
        if a.shape != (n,):
            raise ValueError(f"field {name}: shape {a.shape}, expected ({n},)")
        dt = a.dtype.newbyteorder("<")
        if dt not in _PLY_TYPES:
            raise ValueError(f"field {name}: dtype {a.dtype} has no PLY type (use float32, float64, int32)")
        cols.append((name, dt, a))
    vdt = np.dtype([(name, dt) for name, dt, _ in cols])
    vert = np.empty(n, dtype=vdt)
    for name, dt, a in cols:
        vert[name] = a.astype(dt)
    faces = np.asarray(faces)
    fdt = np.dtype([("n", "<u1"), ("v", "<i4", (3,))])
    face = np.empty(len(faces), dtype=fdt)
    face["n"] = 3
    face["v"] = faces.astype("<i4")
    for c in comments:
        if "\n" in c or "\r" in c or not c.isascii():
            raise ValueError(f"PLY comment {c!r}: expected one line of ASCII")
    header = ["ply", "format binary_little_endian 1.0", *(f"comment {c}" for c in comments), f"element vertex {n}"]
    header += [f"property {_PLY_TYPES[dt]} {name}" for name, dt, _ in cols]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vert.tobytes() + face.tobytes()


def write_ply(path: str | Path, fields: dict[str, np.ndarray], faces: np.ndarray,
              comments: tuple[str, ...] = ()) -> None:
    """Write a triangle mesh atomically (see `ply_bytes`)."""
    write_bytes(path, ply_bytes(fields, faces, comments))


def read_ply_comments(path: str | Path) -> list[str]:
    """The header `comment` lines of the PLY at `path` (without the word "comment")."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    lines = data[:max(end, 0)].decode("ascii", "replace").splitlines()
    return [line[len("comment "):] for line in lines if line.startswith("comment ")]


def read_ply(path: str | Path) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Read a binary little-endian triangle PLY: (vertex fields name → (n,) array, (m, 3) int64 faces)."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise PlyError(f"{path}: not a PLY file")
    lines = data[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise PlyError(f"{path}: only binary little-endian PLY is supported")
    elements: list[tuple[str, int, list]] = []
    for line in lines:
        parts = line.split()
        if parts[:1] == ["element"]:
            elements.append((parts[1], int(parts[2]), []))
        elif parts[:1] == ["property"] and elements:
            elements[-1][2].append(parts[1:])
    offset = end + len(b"end_header\n")
    fields: dict[str, np.ndarray] = {}
    faces = np.zeros((0, 3), dtype=np.int64)
    try:
        for name, count, props in elements:
            if name == "vertex":
                dt = np.dtype([(p[1], _NUMPY_TYPES[p[0]]) for p in props])
                arr = np.frombuffer(data, dtype=dt, count=count, offset=offset)
                offset += dt.itemsize * count
                fields = {k: arr[k].copy() for k in dt.names}
            elif name == "face":
                if len(props) != 1 or props[0][0] != "list":
                    raise PlyError(f"{path}: face element must be one list property")
                cnt_t, idx_t = _NUMPY_TYPES[props[0][1]], _NUMPY_TYPES[props[0][2]]
                dt = np.dtype([("n", cnt_t), ("v", idx_t, (3,))])
                arr = np.frombuffer(data, dtype=dt, count=count, offset=offset)
                if count and np.any(arr["n"] != 3):
                    raise PlyError(f"{path}: only triangle faces are supported")
                offset += dt.itemsize * count
                faces = arr["v"].astype(np.int64)
            else:
                raise PlyError(f"{path}: unexpected element {name!r}")
    except (KeyError, ValueError) as exc:
        if isinstance(exc, PlyError):
            raise
        raise PlyError(f"{path}: truncated or malformed PLY ({exc})") from None
    return fields, faces
