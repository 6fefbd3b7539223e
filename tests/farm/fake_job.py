"""A stand-in job command for the farm tests, set through TEARSHEET_FARM_JOB:
`python tests/farm/fake_job.py STAGE SCENE [--step N] --out DIR`.

It fails (exit 3) for the `stage:step` pairs listed (comma-separated) in FARM_FAKE_FAIL, and on the
first attempt only for those in FARM_FAKE_FAIL_ONCE (a marker under OUT/farm/fake/ remembers the
attempt); otherwise it runs the real job command of the stage."""
from __future__ import annotations

import os
import sys
from pathlib import Path

REAL = {"simulate": ["-m", "pipeline", "simulate"], "texture": ["-m", "pipeline", "texture"],
        "render": ["-m", "render", "frame"]}


def _listed(var: str, key: str) -> bool:
    return key in {k.strip() for k in os.environ.get(var, "").split(",") if k.strip()}


def main(argv: list[str]) -> int:
    stage, rest = argv[0], argv[1:]
    step = rest[rest.index("--step") + 1] if "--step" in rest else "-"
    out = Path(rest[rest.index("--out") + 1])
    key = f"{stage}:{step}"
    if _listed("FARM_FAKE_FAIL", key):
        print(f"fake job: {key} fails (FARM_FAKE_FAIL)", flush=True)
        return 3
    if _listed("FARM_FAKE_FAIL_ONCE", key):
        marker = out / "farm" / "fake" / key.replace(":", "_")
        if not marker.exists():
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.touch()
            print(f"fake job: {key} fails once (FARM_FAKE_FAIL_ONCE)", flush=True)
            return 3
    os.execv(sys.executable, [sys.executable, *REAL[stage], *rest])
    return 0  # not reached


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
