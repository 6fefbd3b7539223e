"""ENGINE=slurm for real: a single-node SLURM cluster on localhost (tests/farm/slurm_cluster.py)
runs the tiny farm shot as a simulation job and two job arrays; the frames must be byte-identical
to the ENGINE=local frames, a resubmission must skip them, and a frame that fails twice must be
reported with its log while a frame that fails once is retried."""
from __future__ import annotations

import pytest

from farm import jobs
from tests.farm.helpers import FAKE_JOB, SCENE, explain, farm_env, frame_bytes, frame_path, run_farm
from tests.farm.slurm_cluster import missing_commands, slurm_cluster

pytestmark = pytest.mark.slow  # a cluster start and three job chains: about a minute in all

WAIT_S = 150  # generous: the chain of three jobs takes ~15 s on a 2-core machine


@pytest.fixture(scope="module")
def cluster():
    missing = missing_commands()
    if missing:
        pytest.skip(f"needs SLURM and munge ({', '.join(missing)} not installed; Debian: apt-get install "
                    "slurm-wlm munge, which `make setup` does)")
    with slurm_cluster() as c:
        yield c


def slurm_run(cluster, out, **env: str):
    return run_farm("run", SCENE, "--engine", "slurm", "--out", out, "--cpus-per-task", 1,
                    "--timeout", WAIT_S, env=farm_env(SLURM_CONF=str(cluster.conf), **env), timeout=WAIT_S + 60)


@pytest.fixture(scope="module")
def slurm_out(cluster, tmp_path_factory):
    out = tmp_path_factory.mktemp("farm_slurm")
    proc = slurm_run(cluster, out)
    assert proc.returncode == 0, explain(proc)
    return out


def test_slurm_frames_are_byte_identical_to_local_frames(slurm_out, local_out):
    assert frame_bytes(slurm_out) == frame_bytes(local_out)
    assert len(frame_bytes(slurm_out)) == 3


def test_slurm_runs_a_task_per_step_with_its_log(slurm_out):
    logs = jobs.logs_dir(slurm_out)
    for label in ("simulate", "texture_0000", "texture_0002", "render_0000", "render_0001", "render_0002"):
        text = (logs / f"{label}.log").read_text()
        assert f"--- {label} attempt 1/2" in text and f"--- {label} attempt 1: ok" in text
    assert "--array=0-2" in (slurm_out / "farm" / "slurm" / "render.sbatch").read_text()
    assert (logs / "slurm" / "render_0002.out").is_file()  # SLURM's own output, per array task


def test_slurm_resubmission_skips_valid_frames(cluster, slurm_out):
    before = {k: frame_path(slurm_out, k).stat().st_mtime_ns for k in range(3)}
    proc = slurm_run(cluster, slurm_out)
    assert proc.returncode == 0, explain(proc)
    assert {k: frame_path(slurm_out, k).stat().st_mtime_ns for k in range(3)} == before
    assert "exists and is valid, skipped" in (jobs.logs_dir(slurm_out) / "render_0001.log").read_text()


def test_slurm_retries_a_failing_frame_once_then_reports_it_with_its_log(cluster, local_out, tmp_path):
    proc = slurm_run(cluster, tmp_path, TEARSHEET_FARM_JOB=FAKE_JOB, FARM_FAKE_FAIL="render:1",
                     FARM_FAKE_FAIL_ONCE="render:2")
    assert proc.returncode == 1, explain(proc)
    log = jobs.logs_dir(tmp_path) / "render_0001.log"
    assert f"failed: frame 1: render failed; log {log}" in proc.stderr, explain(proc)
    assert "frame 0" not in proc.stderr and "frame 2" not in proc.stderr
    assert "2/3 frame(s) valid" in proc.stdout
    assert log.read_text().count("fails (FARM_FAKE_FAIL)") == 2  # the attempt and its one retry
    frames = frame_bytes(tmp_path)
    assert sorted(frames) == [0, 2] and frames[2] == frame_bytes(local_out)[2]
