"""Persistent row arrays: every version keeps its values, edits copy only what they touch."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim import rows as rows_mod
from pipeline.sim.rows import Rows


@pytest.fixture(autouse=True)
def small_chunks(monkeypatch):
    monkeypatch.setattr(rows_mod, "CHUNK_ROWS", 4)


def test_edits_and_appends_leave_every_older_version_unchanged():
    rng = np.random.default_rng(0)
    base = rng.integers(0, 100, size=(10, 3))
    versions = [(Rows.of(base), base.copy())]
    for k in range(30):  # random edits and appends, each checked against a plain numpy model
        r, a = versions[-1]
        if k % 3 == 0:
            new = rng.integers(0, 100, size=(rng.integers(1, 7), 3))
            versions.append((r.appended(new), np.concatenate([a, new])))
        else:
            idx = rng.choice(len(a), size=3, replace=False)
            vals = rng.integers(0, 100, size=(3, 3))
            b = a.copy()
            b[idx] = vals
            versions.append((r.with_rows(idx, vals), b))
    for r, a in versions:
        assert len(r) == len(a)
        np.testing.assert_array_equal(r.array(), a)
        np.testing.assert_array_equal(r.take([0, len(a) - 1]), a[[0, -1]])
        assert all(np.array_equal(r.row(i), a[i]) for i in range(len(a)))


def test_an_edit_copies_only_its_chunk():
    r = Rows.of(np.arange(400))
    s = r.with_rows([5], [-1])
    assert s._base is r._base and list(s._over) == [1]  # chunk 1 of 4-row chunks, the rest shared
    assert r.array()[5] == 5 and s.array()[5] == -1
    t = s
    for i in range(0, 400, 4):  # touch every chunk: at most one replaced copy per chunk
        t = t.with_rows([i], [-i])
    assert len(t._over) == 100 and t._base is r._base
    expected = np.where(np.arange(400) % 4 == 0, -np.arange(400), np.where(np.arange(400) == 5, -1, np.arange(400)))
    np.testing.assert_array_equal(t.array(), expected)
    fresh = Rows.of(t.array())  # the assembled array is the base of a fresh version, shared
    assert fresh._base is t.array() and not fresh._over


def test_arrays_are_read_only_and_the_source_is_copied():
    src = np.arange(6.0)
    r = Rows.of(src)
    src[0] = 99.0
    assert r.array()[0] == 0.0
    with pytest.raises(ValueError):
        r.array()[1] = 1.0
    with pytest.raises(IndexError):
        r.row(6)
