"""Fibre strands vary in direction, curl and length (issue 15: photographs of torn office paper show
fibres of varied length, direction and curl leaving the outline), measured on the strand field of
the default scene's first 6 cm of crack; the same measurement with the lean and curl switched off
gives exactly zero, so it can fail."""
from __future__ import annotations

import unittest.mock as mock

import numpy as np
import pytest

from pipeline.scene import load_scene
from pipeline.texture import edge
from tests.conftest import ROOT

GAP = 8        # rows between the two rows whose strands are matched
WINDOW = 64    # columns per lean measurement
SHIFTS = np.arange(-12, 13)


@pytest.fixture(scope="module")
def scene():
    return load_scene(ROOT / "scenes" / "default.toml")


def _field(scene, length_cm: float = 6.0):
    tex = scene.texture
    grid = edge.texel_grid(0.0, length_cm / 100, tex.texel_size, tex.fringe_width)
    s, lam = grid.s_centres(), grid.lambda_rows()
    _, table = edge.crack_tables(scene, 0)
    strands, length = edge.fibre_field(s, lam, table, tex)
    return s, lam, table, strands, length


def _leans_deg(strands: np.ndarray, row: int) -> np.ndarray:
    """Per window of WINDOW columns, the strands' lean from the edge normal (degrees): the column
    shift that best matches row `row` with row `row + GAP` (cross-correlation), over GAP rows."""
    a, b = strands[row].astype(np.float64), strands[row + GAP].astype(np.float64)
    out = []
    for k in range(SHIFTS.max(), len(a) - WINDOW - SHIFTS.max(), WINDOW):
        x = a[k:k + WINDOW] - a[k:k + WINDOW].mean()
        corr = [np.dot(x, b[k + d:k + d + WINDOW] - b[k + d:k + d + WINDOW].mean()) for d in SHIFTS]
        out.append(np.degrees(np.arctan(SHIFTS[int(np.argmax(corr))] / GAP)))
    return np.array(out)


def test_strands_lean_and_curl_differently_along_the_edge(scene):
    *_, strands, _ = _field(scene)
    inner, outer = _leans_deg(strands, 10), _leans_deg(strands, 60)
    assert len(inner) > 30
    # measured 11.5° and 16.8° spread; the lean bound is atan(FIBRE_LEAN) = 35°
    assert 5.0 < np.std(inner) and 5.0 < np.std(outer)
    assert np.abs(np.concatenate([inner, outer])).max() <= np.degrees(np.arctan(edge.FIBRE_LEAN + edge.FIBRE_CURL)) + 8
    assert np.mean(np.abs(outer - inner)) > 5.0  # curl: a strand's lean changes across the fringe (13°)


def test_without_lean_and_curl_every_strand_runs_along_the_normal(scene):
    with mock.patch.multiple(edge, FIBRE_LEAN=0.0, FIBRE_CURL=0.0):
        *_, strands, _ = _field(scene)
    assert np.all(_leans_deg(strands, 10) == 0) and np.all(_leans_deg(strands, 60) == 0)


def test_strands_have_their_own_length_and_never_cross(scene):
    s, lam, table, _, length = _field(scene)
    spread = edge.FIBRE_LENGTH_SPREAD
    assert length.min() > 1 - spread and length.max() < 1 + spread
    assert np.std(length) > 0.1  # measured 0.23
    c = edge.strand_coordinate(s, lam, table, scene.texture)
    assert (np.diff(c, axis=1) > 0).all()  # c grows with s on every row: strands do not cross

