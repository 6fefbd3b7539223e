"""The distribution ships every sub-package of the stages (a non-editable install must work too)."""
from __future__ import annotations

import sys

import setuptools

from tests.conftest import ROOT

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def test_every_stage_package_is_in_the_distribution():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    shipped = set(setuptools.find_packages(where=str(ROOT), include=config["include"]))
    on_disk = {str(p.parent.relative_to(ROOT)).replace("/", ".")
               for top in ("pipeline", "render", "farm") for p in (ROOT / top).rglob("__init__.py")}
    assert on_disk <= shipped
    assert {"pipeline.sim", "pipeline.texture", "pipeline.io"} <= shipped
    assert not any(name.split(".")[0] == "tests" for name in shipped)
