"""The lock (requirements.lock, `make lock`): exact versions that `make setup` installs, within the
ranges of pyproject.toml, and the environment running the tests was installed from it."""
from __future__ import annotations

import re
import sys
import sysconfig
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from tests.conftest import ROOT

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

LOCK = ROOT / "requirements.lock"
INSTALLED_LOCK = Path(sys.prefix) / "installed.lock"  # written by `make setup` beside the venv's stamp


def locked(text: str) -> dict[str, str]:
    pins = {}
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        m = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([^\s;]+)", line)
        assert m, f"requirements.lock: {line!r} is not an exact pin"
        pins[canonicalize_name(m.group(1))] = m.group(2)
    return pins


def project_requirements(extras: tuple[str, ...] | None = None) -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    groups = project["optional-dependencies"]
    names = tuple(groups) if extras is None else extras
    reqs = [Requirement(r) for r in project["dependencies"]]
    reqs += [Requirement(r) for extra in names for r in groups[extra]]
    return [r for r in reqs if r.marker is None or r.marker.evaluate()]


def test_the_lock_pins_every_requirement_and_extra_within_pyprojects_ranges():
    pins = locked(LOCK.read_text())
    for req in project_requirements():  # every extra: CHOLMOD, contact, denoiser, tests
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} (pyproject.toml) is not in requirements.lock: run make lock"
        assert req.specifier.contains(pins[name], prereleases=True), \
            f"requirements.lock pins {req.name}=={pins[name]}, outside pyproject's {req.specifier}"
    assert "tearsheet" not in pins


def test_installed_versions_match_the_lock():
    if not INSTALLED_LOCK.is_file():
        pytest.skip(f"this environment ({sys.prefix}) was not installed by `make setup` from requirements.lock")
    if INSTALLED_LOCK.read_text() != LOCK.read_text():
        pytest.skip("requirements.lock changed since this environment was installed: run make setup")
    pins = locked(LOCK.read_text())
    # the environment's own site-packages only: importing setuptools puts its vendored copies
    # (packaging, ...) on sys.path, and those are not what `make setup` installed
    site = sorted({sysconfig.get_paths()[k] for k in ("purelib", "platlib")})
    installed = {canonicalize_name(d.metadata["Name"]): d.version for d in metadata.distributions(path=site)}
    wrong = {n: (installed[n], v) for n, v in pins.items() if n in installed and installed[n] != v}
    assert not wrong, f"installed (found, locked): {wrong}"
    for req in project_requirements(("test", "fast")):  # what make setup installs
        assert canonicalize_name(req.name) in installed, f"{req.name} is locked but not installed"
