"""The versions that made an output: tearsheet's own and its numeric and rendering libraries',
recorded in every stage output (cracks JSON, sim/.done, texture manifest, a `comment` line in every
PLY, alpha maps' and frames' EXR headers) so that a farm can tell when frames of one shot came from different installs (`python -m
farm report`). The same inputs give the same bytes only under the same versions: the lock file
(`requirements.lock`, `make lock`) pins them."""
from __future__ import annotations

from functools import lru_cache
from importlib import metadata

# What each stage's numbers depend on (distribution names), beside tearsheet itself.
STAGE_PACKAGES: dict[str, tuple[str, ...]] = {
    "simulate": ("numpy", "scipy", "scikit-sparse"),
    "texture": ("numpy", "shapely", "OpenEXR"),
    "render": ("numpy", "mitsuba", "drjit", "OpenEXR"),
}


@lru_cache(maxsize=None)
def version_of(distribution: str) -> str:
    """The installed version of `distribution`, "none" when it is not installed."""
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "none"


def stage_versions(stage: str) -> dict[str, str]:
    """{distribution: version} of tearsheet and the libraries `stage` computes with."""
    return {name: version_of(name) for name in ("tearsheet", *STAGE_PACKAGES[stage])}


def versions_line(stage: str) -> str:
    """`tearsheet=0.1.0 numpy=…`: stage_versions as one line (PLY comments, EXR attributes)."""
    return " ".join(f"{k}={v}" for k, v in stage_versions(stage).items())


def versions_comment(stage: str) -> tuple[str]:
    """The PLY header comment of a `stage` output: `versions tearsheet=0.1.0 numpy=…`."""
    return (f"versions {versions_line(stage)}",)
