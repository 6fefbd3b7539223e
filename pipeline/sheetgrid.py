"""The sheet's rest rectangle as the scene gives it, knowable without meshing (pure Python: the
scene parser, the memory budget and the mesher share it): its grid shape, and whether float64 can
compute with its triangles."""
from __future__ import annotations

import math


def grid_shape(width: float, height: float, resolution: int) -> tuple[int, int]:
    """Cells (nx, ny) for `resolution` cells along the longer side, cells as square as possible."""
    if width >= height:
        return resolution, max(1, round(_cells(resolution, height, width)))
    return max(1, round(_cells(resolution, width, height))), resolution


def _cells(resolution: int, short: float, long_: float) -> float:
    """resolution × short / long_, in that order (the meshes' cell counts as they always were); where
    resolution × short overflows (a sheet near float64's largest number), as resolution × (short / long_)."""
    cells = resolution * short / long_
    return cells if cells != float("inf") else resolution * (short / long_)


def sheet_problem(width: float, height: float, resolution: int) -> str | None:
    """What makes a sheet of `width` × `height` m at `resolution` cells impossible to simulate in
    float64, knowable before any step (None if nothing): a cell area (m²) that underflows to zero or
    overflows, or whose inverse does (the shape gradients divide by it). The scene parser rejects
    `[sheet].width` and `height` with this message. Python's float is IEEE float64, whose overflow
    gives inf and underflow 0 as numpy's does."""
    nx, ny = grid_shape(width, height, resolution)
    cell = 0.5 * (float(width) / nx) * (float(height) / ny)
    if not (math.isfinite(cell) and cell > 0.0 and math.isfinite(1.0 / cell)):
        return (f"a {width:.3g} m × {height:.3g} m sheet at resolution {resolution} has triangles of "
                f"{cell:.3g} m², which float64 cannot compute with; expected a sheet size within about "
                "1e-150 … 1e150 m")
    return None
