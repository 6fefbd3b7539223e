"""A throw-away single-node SLURM cluster on localhost for the farm tests: its own munge key and
munged socket, a generated slurm.conf (non-default ports, every state/spool/pid/log path in a
temporary folder), `slurmctld` and `slurmd`. Daemons are stopped by the pids in their pid files
(never by name), even when the test fails. The configuration follows ../shared/notes/SLURM.md."""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

DAEMONS = ("munged", "slurmctld", "slurmd")
CLIENTS = ("sbatch", "squeue", "sinfo", "scancel", "munge", "unmunge")
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0


class ClusterError(RuntimeError):
    """The test cluster did not start; the message carries the daemon's log tail."""


@dataclass(frozen=True)
class SlurmCluster:
    """A running cluster: its folder, slurm.conf and the environment its clients need."""

    root: Path
    conf: Path
    node: str

    @property
    def env(self) -> dict[str, str]:
        return dict(os.environ, SLURM_CONF=str(self.conf))


def missing_commands() -> list[str]:
    """The SLURM and munge commands this machine lacks (Debian: slurm-wlm, munge)."""
    return [c for c in DAEMONS + CLIENTS if shutil.which(c) is None]


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _mem_total_mib() -> int:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemTotal:"):
            return int(line.split()[1]) // 1024
    raise ClusterError("no MemTotal in /proc/meminfo")


def slurm_conf(root: Path, node: str, cpus: int, mem_mib: int, ctld_port: int, slurmd_port: int) -> str:
    """slurm.conf of a one-node cluster whose files all live under `root`."""
    return "\n".join([
        "ClusterName=tearsheet-test",
        f"SlurmctldHost={node}",
        f"SlurmctldPort={ctld_port}",
        f"SlurmdPort={slurmd_port}",
        "SlurmUser=root",
        "SlurmdUser=root",
        "AuthType=auth/munge",
        "CredType=cred/munge",
        f"AuthInfo=socket={root / 'munge' / 'munge.socket'}",
        "ProctrackType=proctrack/linuxproc",
        "TaskPlugin=task/none",
        "SelectType=select/cons_tres",
        "SelectTypeParameters=CR_Core",
        "ReturnToService=2",
        "MpiDefault=none",
        "JobAcctGatherType=jobacct_gather/none",
        "AccountingStorageType=accounting_storage/none",
        "SchedulerType=sched/backfill",
        f"StateSaveLocation={root / 'state'}",
        f"SlurmdSpoolDir={root / 'spool'}",
        f"SlurmctldPidFile={root / 'slurmctld.pid'}",
        f"SlurmdPidFile={root / 'slurmd.pid'}",
        f"SlurmctldLogFile={root / 'slurmctld.log'}",
        f"SlurmdLogFile={root / 'slurmd.log'}",
        f"NodeName={node} CPUs={cpus} RealMemory={mem_mib} State=UNKNOWN",
        f"PartitionName=test Nodes={node} Default=YES MaxTime=INFINITE State=UP",
        "",
    ])


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return f"({path.name}: no log)"


def _start(argv: list[str], pid_file: Path, log: Path, env: dict[str, str]) -> None:
    """Start a forking daemon and wait for its pid file."""
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=START_TIMEOUT_S)
    deadline = time.monotonic() + START_TIMEOUT_S
    while not pid_file.is_file() or not pid_file.read_text().strip():
        if proc.returncode != 0 or time.monotonic() > deadline:
            raise ClusterError(f"{Path(argv[0]).name} did not start (exit {proc.returncode}): "
                               f"{proc.stderr.strip()}\n{_tail(log)}")
        time.sleep(0.1)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie (already exited, not yet reaped by its parent) counts as stopped.
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][:1] != "Z"
    except OSError:
        return False


def stop_by_pid_file(pid_file: Path) -> None:
    """SIGTERM the daemon whose pid `pid_file` holds, SIGKILL it when it outlives STOP_TIMEOUT_S."""
    try:
        pid = int(pid_file.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + STOP_TIMEOUT_S
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        if not _alive(pid):
            return


def _wait_idle(env: dict[str, str], root: Path) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    state = ""
    while time.monotonic() < deadline:
        proc = subprocess.run(["sinfo", "-h", "-o", "%T"], env=env, capture_output=True, text=True, timeout=10)
        state = proc.stdout.strip()
        if state == "idle":
            return
        time.sleep(0.3)
    raise ClusterError(f"node not idle after {START_TIMEOUT_S:g} s (sinfo: {state!r})\n"
                       f"{_tail(root / 'slurmctld.log')}\n{_tail(root / 'slurmd.log')}")


@contextmanager
def slurm_cluster() -> Iterator[SlurmCluster]:
    """Start munged, slurmctld and slurmd in a fresh temporary folder; stop them on exit."""
    # Not pytest's tmp_path: munged wants every folder on its socket's path accessible to all.
    root = Path(tempfile.mkdtemp(prefix="tearsheet-slurm-"))
    started: list[Path] = []
    try:
        root.chmod(0o755)
        munge_dir = root / "munge"
        for d in (munge_dir, root / "state", root / "spool"):
            d.mkdir(mode=0o755)
        key = munge_dir / "munge.key"
        key.write_bytes(os.urandom(1024))
        key.chmod(0o400)
        sock = munge_dir / "munge.socket"
        env = dict(os.environ)
        started.append(munge_dir / "munged.pid")
        _start(["munged", f"--key-file={key}", f"--socket={sock}", f"--pid-file={started[-1]}",
                f"--log-file={munge_dir / 'munged.log'}", f"--seed-file={munge_dir / 'munged.seed'}"],
               started[-1], munge_dir / "munged.log", env)
        cred = subprocess.run(["munge", "-n", "-S", str(sock)], capture_output=True, timeout=10).stdout
        check = subprocess.run(["unmunge", "-S", str(sock)], input=cred, capture_output=True, timeout=10)
        if check.returncode != 0:
            raise ClusterError(f"munge -n | unmunge failed: {check.stderr.decode(errors='replace').strip()}")
        node = subprocess.run(["hostname", "-s"], capture_output=True, text=True, check=True).stdout.strip()
        conf = root / "slurm.conf"
        conf.write_text(slurm_conf(root, node, os.cpu_count() or 1, max(_mem_total_mib() - 1024, 256),
                                   *_free_ports(2)))
        cluster = SlurmCluster(root, conf, node)
        for daemon in ("slurmctld", "slurmd"):
            started.append(root / f"{daemon}.pid")
            _start([daemon, "-f", str(conf)], started[-1], root / f"{daemon}.log", cluster.env)
        _wait_idle(cluster.env, root)
        yield cluster
    finally:
        if (root / "slurmctld.pid").is_file():  # the controller is up: cancel what is left
            subprocess.run(["scancel", f"--user={os.getuid()}"], env=dict(os.environ, SLURM_CONF=str(root / "slurm.conf")),
                           capture_output=True, timeout=30)
        for pid_file in reversed(started):
            stop_by_pid_file(pid_file)
        shutil.rmtree(root, ignore_errors=True)
