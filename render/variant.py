"""Run-time choice of the Mitsuba variant: `cuda_ad_rgb` when a CUDA device works, else
`llvm_ad_rgb`, else `scalar_rgb` with a warning. `[render] variant` or the environment variable
TEARSHEET_VARIANT (which wins) names one explicitly; an explicit variant that cannot run is an error."""
from __future__ import annotations

import os
from typing import Callable, Mapping

from .errors import RenderError

ENV_VAR = "TEARSHEET_VARIANT"
AUTO_ORDER = ("cuda_ad_rgb", "llvm_ad_rgb")
FALLBACK = "scalar_rgb"
KNOWN = ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")


def _backend_present(name: str) -> bool:
    """True when drjit reports the JIT backend that `name` needs (never raises, never initialises
    CUDA on a machine without a driver)."""
    import drjit as dr

    if name.startswith("cuda_"):
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    if name.startswith("llvm_"):
        return bool(dr.has_backend(dr.JitBackend.LLVM))
    return True


def try_variant(name: str) -> str | None:
    """Activate Mitsuba variant `name` and run a tiny kernel on it; None when that works, else the
    reason (one line)."""
    import mitsuba as mi

    if name not in mi.variants():
        return f"not built into this Mitsuba (available: {', '.join(mi.variants())})"
    if not _backend_present(name):
        return "its JIT backend (CUDA driver or LLVM library) is not available"
    try:
        mi.set_variant(name)
        import drjit as dr

        # A kernel with min/max: Mitsuba 3.9 on LLVM 15 fails here ("Cannot select fminimum").
        x = dr.minimum(mi.Float(1.0, 2.0), 1.5) + dr.maximum(mi.Float(0.0, 3.0), 0.5)
        dr.eval(x)
        _ = dr.sum(x)
    except Exception as exc:  # noqa: BLE001 - any failure means "this variant cannot run here"
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'failed'}"
    return None


def requested_variant(scene_variant: str, env: Mapping[str, str] | None = None) -> str:
    """The variant asked for: TEARSHEET_VARIANT when set and not empty, else `[render] variant`."""
    env = os.environ if env is None else env
    name = env.get(ENV_VAR, "").strip() or scene_variant
    if name != "auto" and name not in KNOWN:
        raise RenderError(f"{ENV_VAR} = {name!r}: expected auto or one of {', '.join(KNOWN)}")
    return name


def choose_variant(scene_variant: str = "auto", env: Mapping[str, str] | None = None,
                   log: Callable[[str], None] = print) -> str:
    """Activate and return the variant to render with; logs which one and why."""
    name = requested_variant(scene_variant, env)
    if name != "auto":
        reason = try_variant(name)
        if reason is not None:
            raise RenderError(f"variant {name} cannot run here: {reason}")
        log(f"variant: {name} (requested)")
        return name
    skipped = []
    for candidate in AUTO_ORDER:
        reason = try_variant(candidate)
        if reason is None:
            log(f"variant: {candidate} (auto)")
            return candidate
        skipped.append(f"{candidate}: {reason}")
    reason = try_variant(FALLBACK)
    if reason is not None:
        raise RenderError(f"no Mitsuba variant can run here ({'; '.join(skipped)}; {FALLBACK}: {reason})")
    log(f"warning: falling back to {FALLBACK}, which is slow ({'; '.join(skipped)})")
    log(f"variant: {FALLBACK} (auto)")
    return FALLBACK
