"""Atomic file output: everything is written to a temporary file in the target folder and renamed
into place, so an interrupted job never leaves a truncated file that `make` would take as done."""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp creates files readable by their owner only; outputs get the usual permissions instead
# (a farm's other users and services read the frames).
FILE_MODE = 0o666 & ~_umask()


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it to `path` (with the umask's
    ordinary file permissions), on error delete it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def record_json(record: dict) -> bytes:
    """A dict as stable JSON (sorted keys): one top-level key per line, and one line per record of a
    top-level list of records (the cracks). Readable and diffable, yet written by json's C encoder
    (an indented dump runs its pure-Python one, which dominated writing a step with many cracks)."""
    lines = []
    for key in sorted(record):
        value = record[key]
        if isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            items = ",\n  ".join(json.dumps(v, sort_keys=True) for v in value)
            text = f"[\n  {items}\n ]"
        else:
            text = json.dumps(value, sort_keys=True)
        lines.append(f" {json.dumps(key)}: {text}")
    return ("{\n" + ",\n".join(lines) + "\n}\n").encode()


def write_json(path: str | Path, obj: object) -> None:
    """Write `obj` as stable, indented JSON (sorted keys) atomically."""
    write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode())
