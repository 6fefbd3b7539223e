"""Farm settings: partition, time limit, CPUs and memory per task, retries. They come from the
scene's optional `[farm]` section (when the scene parser has one) and are overridden by CLI flags
(which the Makefile's variables map to)."""
from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any

from pipeline.scene import FARM_KEYS


class FarmError(ValueError):
    """A farm run that cannot be set up or did not finish; the message is one line for the user."""


@dataclass(frozen=True)
class FarmSettings:
    """Per-task resources and policy of a farm run.

    partition: SLURM partition ("" = the cluster's default partition).
    time_limit: wall-clock limit per task in minutes (0 = the partition's / queue's limit).
    cpus_per_task: CPU cores per task; also the render's thread count.
    mem: memory per task in MiB (0 = the cluster's default).
    retries: extra attempts of a failing task inside the same task, before it is reported.
    """

    partition: str = ""
    time_limit: int = 0
    cpus_per_task: int = 1
    mem: int = 0
    retries: int = 1


FIELDS = tuple(f.name for f in dataclasses.fields(FarmSettings))
_MEM_UNITS = {"K": 1 / 1024, "M": 1, "G": 1024, "T": 1024 * 1024}


def parse_mem(text: str | int) -> int:
    """Memory in MiB from an int or a SLURM-style size ("512", "512M", "4G")."""
    if isinstance(text, int):
        return text
    m = re.fullmatch(r"\s*(\d+)\s*([KMGT]?)i?B?\s*", str(text), re.IGNORECASE)
    if not m:
        raise FarmError(f"mem = {text!r}: expected MiB or a size like 512M, 4G")
    return int(round(int(m.group(1)) * _MEM_UNITS[(m.group(2) or "M").upper()]))


def check(settings: FarmSettings) -> FarmSettings:
    """`settings` when every value is in range, else FarmError naming the key: the ranges of the
    scene's `[farm]` keys (pipeline.scene.FARM_KEYS), so a flag takes what the scene file takes."""
    for key in FARM_KEYS:
        value = getattr(settings, key.name)
        if key.check is not None and not key.check(value):
            unit = f" ({key.unit})" if key.unit else ""
            raise FarmError(f"{key.name} = {value!r}: expected {key.expected}{unit}")
    return settings


def from_scene(scene: Any) -> FarmSettings:
    """The scene's `[farm]` section as settings; defaults for keys (or a section) it lacks."""
    section = getattr(scene, "farm", None)
    base = FarmSettings()
    if section is None:
        return base
    values = {name: getattr(section, name) for name in FIELDS if getattr(section, name, None) is not None}
    if "mem" in values:
        values["mem"] = parse_mem(values["mem"])
    return check(dataclasses.replace(base, **values))


def resolve(scene: Any, **overrides: Any) -> FarmSettings:
    """Scene settings with the CLI's `overrides` (None = not given) applied."""
    given = {k: v for k, v in overrides.items() if v is not None}
    unknown = set(given) - set(FIELDS)
    if unknown:
        raise FarmError(f"unknown farm setting(s): {', '.join(sorted(unknown))}")
    if "mem" in given:
        given["mem"] = parse_mem(given["mem"])
    return check(dataclasses.replace(from_scene(scene), **given))
