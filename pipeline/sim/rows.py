"""Persistent arrays of rows: immutable, with O(changed rows) copies for local edits.

The sheet's per-vertex and per-triangle arrays change a few rows per break (a vertex copied, a
triangle split), while the sheet has up to hundreds of thousands of rows. A `Rows` is a read-only
base array plus the chunks of CHUNK_ROWS rows that edits replaced or appended since: an edit copies
only the chunks it touches and shares everything else with the version it came from, so every
version stays valid and unchanged (the immutable-mesh rule of STYLE.md) and a break costs what it
edits, not the size of the sheet. `array()` assembles the contiguous array once per version
(read-only, cached) for the vectorized code that reads the whole sheet, and `Rows.of` of that array
starts a fresh base. A version holds at most one replaced copy per chunk: an edit copies the table
of replaced chunks (a dict of at most n / CHUNK_ROWS entries, ~30 µs at 250k rows) and the chunks
it touches. (Folding the replaced chunks into a new base from time to time was measured to cost
more: it copies the whole array every few breaks.)
"""
from __future__ import annotations

import numpy as np

CHUNK_ROWS = 256  # a chunk of triangles is 6 kB; of vertex incidence 32 kB


def frozen(a: np.ndarray) -> np.ndarray:
    """`a`, made read-only: for an array its caller has just created and hands over (to `Rows.of`)."""
    a.flags.writeable = False
    return a


class Rows:
    """An immutable (n, ...) array: a read-only base and replaced or appended chunks."""

    __slots__ = ("_base", "_over", "_n", "_array")

    def __init__(self, base: np.ndarray, over: dict[int, np.ndarray], n: int):
        self._base, self._over, self._n = base, over, n
        self._array = base if not over and n == len(base) else None

    @classmethod
    def of(cls, a: np.ndarray | "Rows") -> "Rows":
        """Rows holding the values of array `a` (a Rows is returned as is). A read-only array that
        owns its data (what `array()` returns, or a fresh result passed through `frozen`) is
        shared, anything else copied."""
        if isinstance(a, Rows):
            return a
        if not (isinstance(a, np.ndarray) and not a.flags.writeable and a.flags.owndata):
            a = frozen(np.array(a, copy=True))
        return cls(a, {}, len(a))

    def __len__(self) -> int:
        return self._n

    @property
    def dtype(self) -> np.dtype:
        return self._base.dtype

    @property
    def row_shape(self) -> tuple[int, ...]:
        return self._base.shape[1:]

    def _chunk(self, c: int) -> np.ndarray:
        got = self._over.get(c)
        return got if got is not None else self._base[c * CHUNK_ROWS:(c + 1) * CHUNK_ROWS]

    def array(self) -> np.ndarray:
        """The contiguous (n, ...) array (read-only; assembled once per version)."""
        if self._array is None:
            out = np.empty((self._n,) + self.row_shape, self.dtype)
            m = min(len(self._base), self._n)
            out[:m] = self._base[:m]
            for c, chunk in self._over.items():  # loops over the replaced chunks (a bounded few)
                out[c * CHUNK_ROWS:c * CHUNK_ROWS + len(chunk)] = chunk
            self._array = frozen(out)
        return self._array

    def row(self, i: int) -> np.ndarray:
        """Row i (a read-only view)."""
        if not 0 <= i < self._n:
            raise IndexError(f"row {i} of {self._n}")
        if self._array is not None:
            return self._array[i]
        return self._chunk(i // CHUNK_ROWS)[i % CHUNK_ROWS]

    def take(self, idx) -> np.ndarray:
        """Rows idx (k,) as a new (k, ...) array."""
        idx = np.asarray(idx, dtype=np.int64).ravel()
        if self._array is not None:
            return self._array[idx]
        out = np.empty((len(idx),) + self.row_shape, self.dtype)
        for j, i in enumerate(idx.tolist()):  # loops over the requested rows (a local edit's few)
            out[j] = self.row(i)
        return out

    def with_rows(self, idx, values) -> "Rows":
        """A version with rows idx (k,) set to values (k, ...); copies only the touched chunks."""
        idx = np.asarray(idx, dtype=np.int64).ravel()
        if len(idx) == 0:
            return self
        if idx.min() < 0 or idx.max() >= self._n:
            raise IndexError(f"rows {idx.tolist()} of {self._n}")
        values = np.asarray(values, dtype=self.dtype).reshape((len(idx),) + self.row_shape)
        over = dict(self._over)
        which = idx // CHUNK_ROWS
        for c in np.unique(which).tolist():  # loops over the touched chunks
            sel = which == c
            chunk = self._chunk(c).copy()
            chunk[idx[sel] % CHUNK_ROWS] = values[sel]
            over[c] = frozen(chunk)
        return Rows(self._base, over, self._n)

    def appended(self, values) -> "Rows":
        """A version with rows (k, ...) appended; copies at most the last, partial chunk."""
        values = np.asarray(values, dtype=self.dtype).reshape((-1,) + self.row_shape)
        if len(values) == 0:
            return self
        over = dict(self._over)
        n, start = self._n + len(values), self._n
        fill = (-start) % CHUNK_ROWS  # free rows in the last, partial chunk
        if fill and start:
            c = start // CHUNK_ROWS
            over[c] = frozen(np.concatenate([self._chunk(c)[:start - c * CHUNK_ROWS], values[:fill]]))
            values, start = values[fill:], start + min(fill, len(values))
        for i in range(0, len(values), CHUNK_ROWS):  # loops over new chunks (one per CHUNK_ROWS rows)
            over[(start + i) // CHUNK_ROWS] = frozen(values[i:i + CHUNK_ROWS].copy())
        return Rows(self._base, over, n)
