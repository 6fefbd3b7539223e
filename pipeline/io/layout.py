"""The build folder: where every stage's files live under OUT. The one place the layout is spelled
(the Makefile's targets repeat it, and tests/test_makefile.py checks that they agree).

    OUT/digests/{simulate,texture,render}   per-stage scene digests (rewritten only when they change)
    OUT/sim/step_NNNN.ply, .cracks.json     the simulation, one mesh and crack record per step,
    OUT/sim/step_NNNN.json                  and one step record (reactions, energies, Newton)
    OUT/sim/.done                           written last by the simulation (its steps and digest)
    OUT/tex/step_NNNN/                      one texture set per step, manifest.json written last
    OUT/frames/frame_NNNN.exr               one frame per step
    OUT/preview/                            tonemapped PNGs, contact sheet, animation
    OUT/plots/                              force-displacement and energy plots of the step records
    OUT/farm/logs/, slurm/, openjd/         the render farm's per-task logs and job files

OUT defaults to build/<scene name>, relative to the working directory.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

BUILD_ROOT = Path("build")
STEP_DIGITS = 4
MANIFEST_FILE = "manifest.json"  # in each texture folder, written last


def default_out(scene_name: str) -> Path:
    """The default build folder of a scene, `build/<scene name>` (relative to the working directory)."""
    return BUILD_ROOT / scene_name


def step_name(k: int) -> str:
    """`step_NNNN`: the stem of step k's files and texture folder."""
    return f"step_{k:0{STEP_DIGITS}d}"


def frame_name(k: int) -> str:
    """`frame_NNNN.exr`: the file name of frame k."""
    return f"frame_{k:0{STEP_DIGITS}d}.exr"


@dataclass(frozen=True)
class Layout:
    """The paths of one build folder `out`."""

    out: Path

    def __init__(self, out: str | Path):
        object.__setattr__(self, "out", Path(out))

    # --- digests ---------------------------------------------------------------------------------
    def digest(self, stage: str) -> Path:
        return self.out / "digests" / stage

    # --- simulation ------------------------------------------------------------------------------
    @property
    def sim_dir(self) -> Path:
        return self.out / "sim"

    @property
    def sim_done(self) -> Path:
        return self.sim_dir / ".done"

    def step_mesh(self, k: int) -> Path:
        return self.sim_dir / f"{step_name(k)}.ply"

    def step_cracks(self, k: int) -> Path:
        return self.sim_dir / f"{step_name(k)}.cracks.json"

    def step_record(self, k: int) -> Path:
        return self.sim_dir / f"{step_name(k)}.json"

    @property
    def plots_dir(self) -> Path:
        """`python -m pipeline plot`'s figures of the step records."""
        return self.out / "plots"

    def step_files(self) -> list[Path]:
        """The step files now in sim/ (any step number), sorted."""
        return sorted(self.sim_dir.glob("step_[0-9][0-9][0-9][0-9].*"))

    @staticmethod
    def step_of(path: Path) -> int | None:
        """The step number of a file or folder named `step_NNNN…`, or None."""
        digits = path.name[5:5 + STEP_DIGITS]
        return int(digits) if path.name.startswith("step_") and digits.isdigit() else None

    # --- texture ---------------------------------------------------------------------------------
    @property
    def tex_dir(self) -> Path:
        return self.out / "tex"

    def tex_step(self, k: int) -> Path:
        return self.tex_dir / step_name(k)

    def manifest(self, k: int) -> Path:
        return self.tex_step(k) / MANIFEST_FILE

    # --- render ----------------------------------------------------------------------------------
    @property
    def frames_dir(self) -> Path:
        return self.out / "frames"

    def frame(self, k: int) -> Path:
        return self.frames_dir / frame_name(k)

    def frames(self) -> list[Path]:
        """The frames now in frames/, sorted."""
        return sorted(self.frames_dir.glob("frame_[0-9][0-9][0-9][0-9].exr"))

    @property
    def preview_dir(self) -> Path:
        return self.out / "preview"

    # --- farm ------------------------------------------------------------------------------------
    @property
    def farm_dir(self) -> Path:
        """The farm's own files: logs/, and slurm/ or openjd/ with the engine's job files."""
        return self.out / "farm"

    @property
    def farm_logs(self) -> Path:
        return self.farm_dir / "logs"
