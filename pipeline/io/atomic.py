"""Atomic file output: everything is written to a temporary file in the target folder and renamed
into place, so an interrupted job never leaves a truncated file that `make` would take as done.

Temporary names carry their writer: `.NAME.HOST+PID+RANDOM.tmp` (a file or a folder being
assembled) and `.NAME.old.HOST+PID+RANDOM` (the previous folder during a folder swap), so that a
rerun can remove what a killed writer left (`remove_stale_temps`) without touching the temporaries
of a job still running, here or on another machine sharing the folder."""
from __future__ import annotations

import json
import os
import re
import shutil
import socket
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


def _host() -> str:
    """This machine's name as it appears in temporary names (no dots, pluses or slashes)."""
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname().split(".")[0]) or "host"


def owner_tag() -> str:
    """`HOST+PID+`: what a temporary name of this process carries (mkstemp appends the random part)."""
    return f"{_host()}+{os.getpid()}+"


def temp_prefix(name: str) -> str:
    """The prefix of this process's temporary files or folders for the output named `name`."""
    return f".{name}.{owner_tag()}"


def old_prefix(name: str) -> str:
    """The prefix of the folder an older `name` is moved into while a new one takes its place."""
    return f".{name}.old.{owner_tag()}"


_TAGGED = re.compile(r"^\.(?P<name>.+?)\.(?:old\.)?(?P<host>[A-Za-z0-9-]+)\+(?P<pid>\d+)\+[A-Za-z0-9_]+(?:\.tmp)?$")


def _process_start(pid: int) -> float | None:
    """The start time (s since the epoch) of process `pid` on this machine, None if unknown."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        btime = next(float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                     if line.startswith("btime"))
        return btime + int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def owner_alive(path: Path) -> bool | None:
    """Whether the writer named in temporary `path`'s name may still be running: False when it was
    a process of this machine that is gone (or whose pid now belongs to a process started after the
    file was last written), True when it runs (or is this process), None for a name without a
    writer or a writer on another machine (unknown)."""
    m = _TAGGED.match(path.name)
    if m is None or m["host"] != _host():
        return None
    pid = int(m["pid"])
    if pid == os.getpid():
        return True  # another thread of this process may be writing it
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's live process
    except OSError:
        return None
    started = _process_start(pid)
    try:
        written = path.lstat().st_mtime
    except OSError:
        return False
    return not (started is not None and started > written + 2.0)  # pid reused since


def stale_temps(folder: str | Path, name: str | None = None, untagged: bool = False) -> list[Path]:
    """The temporaries of output `name` (None: of every output) in `folder` whose writer is gone:
    files and folders `.NAME.*.tmp` and swap folders `.NAME.old.*` written by a process of this
    machine that no longer runs. `untagged`: also those whose name carries no writer (written before writers were
    named, or by hand) and those of other machines — only for a caller that knows no other job
    writes `name` (the farm's task, which owns its step)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    stem = "*" if name is None else glob_escape(name)
    found = set(folder.glob(f".{stem}.*.tmp")) | set(folder.glob(f".{stem}.old.*"))
    stale = []
    for p in sorted(found):
        alive = owner_alive(p)
        if alive is False or (untagged and alive is None):
            stale.append(p)
    return stale


def glob_escape(name: str) -> str:
    """`name` with glob's special characters escaped."""
    return re.sub(r"([*?\[])", r"[\1]", name)


def remove_stale_temps(folder: str | Path, name: str | None = None, untagged: bool = False) -> list[Path]:
    """Delete `stale_temps(folder, name, untagged)` (files, and folders with what they hold); returns
    what was deleted. Every stage calls it for its output before writing it, so a rerun cleans up
    after a killed run of its own (a SIGKILL skips the writer's clean-up)."""
    removed = []
    for p in stale_temps(folder, name, untagged):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        removed.append(p)
    return removed


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it to `path` (with the umask's
    ordinary file permissions), on error delete it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path.name), suffix=".tmp", dir=path.parent)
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
