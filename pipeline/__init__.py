"""tearsheet's pipeline: the scene file, the simulation stage and the texture stage, as a Python API
(the command lines `python -m pipeline simulate|texture` are thin layers over the same functions).

    import pipeline
    from render import render_frame

    scene = pipeline.load_scene("scenes/default.toml").replace({"sheet": {"resolution": 48}}, name="r48")
    for step in pipeline.simulate(scene):            # steps 0..N, one at a time
        print(step.index, step.positions.shape, len(step.cracks))
        pipeline.write_step(scene, step, "build/r48")   # OUT/sim/step_NNNN.{ply,cracks.json}

Packages: `pipeline.sim` (mesh, mechanics, fracture, remeshing, cracks, solvers), `pipeline.texture`
(ribbons, noise, alpha maps, the trimmed sheet), `pipeline.io` (PLY, EXR, atomic writes and the
build-folder layout). Names below are imported on first use, so `import pipeline` stays light.
"""
from __future__ import annotations

import importlib
import os
from typing import Any

# OpenMP teams of one thread in this process (read when the OpenMP runtime loads, so before
# CHOLMOD's): CHOLMOD's supernodal factor asks for its own thread count, whatever omp_set_num_threads
# says, and a process whose OpenMP runtime has started a team cannot fork (the forked worker's
# next team waits for threads it does not have), so the tear loop's trial workers would hang
# (pipeline.sim.shell.workers checks the limit before it forks). The bytes do not depend on it.
os.environ.setdefault("OMP_THREAD_LIMIT", "1")

_API = {
    "Scene": "pipeline.scene",
    "SceneError": "pipeline.scene",
    "load_scene": "pipeline.scene",
    "parse_scene": "pipeline.scene",
    "parse_scene_text": "pipeline.scene",
    "Step": "pipeline.sim.stage",
    "simulate": "pipeline.sim.stage",
    "write_step": "pipeline.sim.stage",
    "run_simulation": ("pipeline.sim.stage", "run"),
    "bake_step": "pipeline.texture",
    "Layout": "pipeline.io.layout",
}
__all__ = sorted(_API)


def __getattr__(name: str) -> Any:
    target = _API.get(name)
    if target is None:
        raise AttributeError(f"module 'pipeline' has no attribute {name!r}")
    module, attr = target if isinstance(target, tuple) else (target, name)
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
