"""Assembly of the free block of K for a Cholesky factorization: its lower triangle as CSC, in a
node-based elimination order, straight from the element matrices through a cached scatter map.

Nodes, not dofs, are ordered and patterned: both dofs of a node are always free or prescribed
together (fixed points, grips and held pieces hold whole nodes), so the scalar pattern is the 2×2
expansion of the node graph's pattern, which has a sixth of the entries to sort. With the free
nodes at elimination positions 0 … f−1 (node position p owns dofs 2p, 2p+1), node column p of the
lower block pattern with c_p entries (the diagonal first) becomes dof columns 2p (2c_p entries)
and 2p+1 (2c_p − 1 entries, above the diagonal dropped).

A `LowerPattern` is built once per elimination order (`lower_pattern`) and then follows the
remeshing (`update_pattern`): a break changes a few elements and appends nodes, which the kept
order places last, so every new coupling is a row below the old ones of its column; the update
appends those rows and shifts the scatter map of the untouched elements (one gather over the
map, no sorting). Couplings that a break removed stay as explicit zeros (a superset pattern gives
the same factor values) until the next fresh order rebuilds the pattern.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.sparse as sp

# Block keys are column · KEY_BASE + row (int64), independent of the number of free nodes.
KEY_BASE = np.int64(1) << np.int64(31)


@dataclass(frozen=True, eq=False)
class LowerPattern:
    """The lower-triangle CSC pattern of the free block and where every element entry goes.

    corners:  (k, c) int64 node ids of the elements it was built for.
    position: (n,) int64 elimination position of every node, −1 where the node is prescribed.
    indptr:   (2f + 1,), indices: (nnz,) the scalar CSC pattern, rows sorted (int32 or int64).
    slot:     (k · P,) 1 + index into the CSC data of each element entry (a, b) in `local` order
              (P pairs a ≤ b of an element's local dofs); 0 for an entry of a prescribed dof.
    column:   (k · P,) the scalar column of each entry (−1 where prescribed), to shift `slot`.
    local:    ((P,), (P,)) the local dof pairs.
    node_indptr, node_rows: (f + 1,), (nb,) int64 the node-level (block) lower pattern.
    node_keys: (nb,) int64 sorted block keys (column · KEY_BASE + row).
    """

    corners: np.ndarray
    position: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    slot: np.ndarray
    column: np.ndarray
    local: tuple[np.ndarray, np.ndarray]
    node_indptr: np.ndarray
    node_rows: np.ndarray
    node_keys: np.ndarray

    @property
    def n_free(self) -> int:
        """Free dofs (rows of the block)."""
        return len(self.indptr) - 1

    @property
    def nnz(self) -> int:
        return len(self.indices)


def natural_positions(free_nodes: np.ndarray) -> np.ndarray:
    """(n,) int64 elimination positions of the free nodes in increasing id order, −1 elsewhere."""
    return np.where(free_nodes, np.cumsum(free_nodes) - 1, -1).astype(np.int64)


@lru_cache(maxsize=None)
def _corner_pairs(c: int) -> tuple[np.ndarray, np.ndarray]:
    """The off-diagonal corner pairs (a < b) of an element with c corners (read-only)."""
    ca, cb = np.triu_indices(c, 1)
    ca.flags.writeable = cb.flags.writeable = False
    return ca, cb


def _edges(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Corner pairs off the diagonal of elements with (k, c) node positions: (ca, cb) local corners,
    and per (element, pair) the row and column node position, both-free mask and whether b's
    node is the row node."""
    ca, cb = _corner_pairs(pos.shape[1])
    pa, pb = pos[:, ca], pos[:, cb]
    return ca, cb, np.maximum(pa, pb), np.minimum(pa, pb), (pa >= 0) & (pb >= 0), pa < pb


def _scalar_layout(bptr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Where the dof columns of a block lower pattern start: node column p with c_p entries gives
    column 2p at start0 = 4·bptr[p] − p (2c_p entries) and 2p+1 at start1 = start0 + 2c_p
    (2c_p − 1 entries). Returns the scalar CSC indptr, start0, start1 and nnz."""
    f = len(bptr) - 1
    start0 = 4 * bptr[:-1] - np.arange(f, dtype=np.int64)
    start1 = start0 + 2 * np.diff(bptr)
    nnz = int(4 * bptr[-1] - f)
    indptr = np.empty(2 * f + 1, dtype=np.int32 if nnz < 2**31 - 1 else np.int64)
    indptr[0:-1:2], indptr[1:-1:2], indptr[-1] = start0, start1, nnz
    return indptr, start0, start1, nnz


def _place_rows(indices: np.ndarray, start0: np.ndarray, start1: np.ndarray, col: np.ndarray, rank: np.ndarray,
                row: np.ndarray) -> None:
    """Write the scalar rows of block entries (row node q, column node p, rank j in its column)
    into `indices`: column 2p gets rows 2q and 2q + 1; column 2p + 1 rows 2q and 2q + 1 below its
    diagonal block (j > 0), or only its diagonal 2p + 1 (j = 0)."""
    at0 = start0[col] + 2 * rank
    indices[at0], indices[at0 + 1] = 2 * row, 2 * row + 1
    off = rank > 0
    at1 = start1[col[off]] + 2 * rank[off] - 1
    indices[at1], indices[at1 + 1] = 2 * row[off], 2 * row[off] + 1
    indices[start1[col[~off]]] = 2 * row[~off] + 1


def _scalar_pattern(bptr: np.ndarray, brow: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scalar CSC (indptr, indices) of a block lower pattern, and start0 (`_scalar_layout`)."""
    indptr, start0, start1, nnz = _scalar_layout(bptr)
    indices = np.empty(nnz, dtype=indptr.dtype)
    bcol = np.repeat(np.arange(len(bptr) - 1, dtype=np.int64), np.diff(bptr))
    _place_rows(indices, start0, start1, bcol, np.arange(len(brow)) - bptr[bcol], brow)
    return indptr, indices, start0


@lru_cache(maxsize=None)
def _local_pairs(c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For elements of c corners: the local dof pairs (a ≤ b), and per pair its corner pair (an
    index into the c diagonal blocks followed by the off-diagonal edges of `_edges`) and the
    components (ra, rb) of its two dofs."""
    a, b = np.triu_indices(2 * c)
    ca, cb = _corner_pairs(c)
    block = np.empty((c, c), dtype=np.int64)
    block[np.arange(c), np.arange(c)] = np.arange(c)
    block[ca, cb] = c + np.arange(len(ca))
    out = (a, b, block[a // 2, b // 2], a % 2, b % 2)
    for x in out:
        x.flags.writeable = False  # cached: shared by every call
    return out


def _element_slots(pos: np.ndarray, bptr: np.ndarray, bkeys: np.ndarray, start0: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Slots (1-based, 0 = prescribed) and scalar columns (−1 = prescribed) of the element entries
    of elements with (k, c) node positions `pos`, each (k, P), and the local dof pairs.

    Entry (row dof 2q + r, column dof 2p + s) of block (q, p) at rank j in its column goes to
    start0[p] + s (2c_p − 1) + 2j + r."""
    k, c = pos.shape
    _, _, prow, pcol, keep, swap = _edges(pos)
    # Per corner pair (the c diagonal blocks, then the edges): column node, rank, swap, kept.
    col = np.concatenate([pos, pcol], axis=1).clip(0)
    row = np.concatenate([pos, prow], axis=1)
    rank = np.searchsorted(bkeys, col * KEY_BASE + row) - bptr[col]
    kept = np.concatenate([pos >= 0, keep], axis=1)
    swapped = np.concatenate([np.zeros_like(pos, dtype=bool), swap], axis=1)
    a, b, pair, ra, rb = _local_pairs(c)
    sw = swapped[:, pair]
    # Row and column components: (ra, rb) as is, swapped when b's node is the row node, and in a
    # diagonal block the larger component is the row.
    r_row = np.where(sw, rb, ra)
    r_col = np.where(sw, ra, rb)
    diag = pair < c
    r_row = np.where(diag, np.maximum(ra, rb), r_row)
    r_col = np.where(diag, np.minimum(ra, rb), r_col)
    colp = col[:, pair]
    slot = start0[colp] + r_col * (2 * (bptr[colp + 1] - bptr[colp]) - 1) + 2 * rank[:, pair] + r_row + 1
    column = 2 * colp + r_col
    dropped = ~kept[:, pair]
    itype = np.int32 if 4 * int(bptr[-1]) < 2**31 - 2 else np.int64
    return np.where(dropped, 0, slot).astype(itype), np.where(dropped, -1, column).astype(itype), (a, b)


def _block_pattern(corners: np.ndarray, position: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The node-level lower pattern of elements with (k, c) node `corners` at (n,) elimination
    `position`s (−1: prescribed): (f + 1,) indptr and row positions, column-major with sorted rows
    and every free node's diagonal first; also the corners' positions (k, c) and f."""
    f = int(position.max()) + 1 if len(position) else 0
    pos = position[corners]  # (k, c)
    present = np.zeros(f + 1, dtype=bool)
    present[pos] = True  # pos = −1 marks the spare last entry
    if not present[:f].all():
        raise ValueError(f"{int((~present[:f]).sum())} free node(s) belong to no element")
    _, _, prow, pcol, keep, _ = _edges(pos)
    diag = np.arange(f, dtype=np.int64)
    block = sp.csc_matrix((np.ones(int(keep.sum()) + f), (np.concatenate([prow[keep], diag]),
                                                          np.concatenate([pcol[keep], diag]))), shape=(f, f))
    block.sum_duplicates()  # sorts the rows of every column and merges repeated pairs
    return block.indptr.astype(np.int64), block.indices.astype(np.int64), pos, f


def node_graph(corners: np.ndarray, position: np.ndarray) -> sp.csc_matrix:
    """(f, f) lower-triangle node adjacency (ones) of the elements in elimination positions, for a
    fill-reducing ordering (no scatter map)."""
    bptr, brow, _, f = _block_pattern(corners, position)
    return sp.csc_matrix((np.ones(len(brow)), brow, bptr), shape=(f, f))


def lower_pattern(corners: np.ndarray, position: np.ndarray) -> LowerPattern:
    """The pattern and scatter map of the free block for elements with (k, c) node `corners` (each
    element's dofs ordered (x₀, y₀, x₁, y₁, …)) and (n,) node elimination `position`s (−1:
    prescribed). Every free node must belong to an element (else K would be singular)."""
    bptr, brow, pos, f = _block_pattern(corners, position)
    bkeys = np.repeat(np.arange(f, dtype=np.int64), np.diff(bptr)) * KEY_BASE + brow
    indptr, indices, start0 = _scalar_pattern(bptr, brow)
    slot, column, local = _element_slots(pos, bptr, bkeys, start0)
    return LowerPattern(corners=corners, position=position, indptr=indptr, indices=indices, slot=slot.ravel(),
                        column=column.ravel(), local=local, node_indptr=bptr, node_rows=brow, node_keys=bkeys)


def update_pattern(old: LowerPattern, corners: np.ndarray, position: np.ndarray) -> LowerPattern | None:
    """`old` carried over to elements `corners` and node `position`s after remeshing, or None when
    that is not an append-only change (then build afresh with `lower_pattern`): the old nodes keep
    their positions, new nodes come after them, elements are only changed or appended, and every
    new coupling involves a new node. Returns `old` itself when nothing changed."""
    k0, k = len(old.corners), len(corners)
    n0, f0 = len(old.position), len(old.node_indptr) - 1
    if k < k0 or corners.shape[1:] != old.corners.shape[1:] or len(position) < n0 \
            or not np.array_equal(position[:n0], old.position):
        return None
    new_nodes = position[n0:]
    f = f0 + int((new_nodes >= 0).sum())
    if f > f0 and not np.array_equal(np.sort(new_nodes[new_nodes >= 0]), np.arange(f0, f)):
        return None
    changed = np.flatnonzero((corners[:k0] != old.corners).any(axis=1))
    if len(changed) == 0 and k == k0 and f == f0:
        return old
    rows = np.concatenate([changed, np.arange(k0, k)])
    pos = position[corners[rows]]
    if (pos >= f).any():
        return None
    present = np.zeros(f + 1, dtype=bool)
    present[pos] = True
    if not present[f0:f].all():
        return None  # a new node outside every element: lower_pattern reports it
    # New block entries: couplings of the touched elements not in the old pattern, and the new diagonals.
    _, _, prow, pcol, keep, _ = _edges(pos)
    keys = np.unique(np.concatenate([(pcol * KEY_BASE + prow)[keep], np.arange(f0, f) * (KEY_BASE + 1)]))
    fresh = keys
    if len(old.node_keys):
        at = np.searchsorted(old.node_keys, keys).clip(max=len(old.node_keys) - 1)
        fresh = keys[old.node_keys[at] != keys]
    fcol, frow = fresh // KEY_BASE, fresh % KEY_BASE
    if (frow < f0).any():
        return None  # a coupling between two old nodes that did not exist: not a local append
    # Merge: every column keeps its old rows and takes its new ones (all larger) after them.
    count0 = np.zeros(f, dtype=np.int64)
    count0[:f0] = np.diff(old.node_indptr)
    added = np.bincount(fcol, minlength=f)
    bptr = np.zeros(f + 1, dtype=np.int64)
    np.cumsum(count0 + added, out=bptr[1:])
    brow = np.empty(int(bptr[-1]), dtype=np.int64)
    ocol = np.repeat(np.arange(f0, dtype=np.int64), count0[:f0])
    brow[bptr[ocol] + np.arange(len(ocol)) - old.node_indptr[ocol]] = old.node_rows
    first_fresh = np.searchsorted(fcol, fcol)  # fresh keys are sorted: rank among a column's new rows
    brow[bptr[fcol] + count0[fcol] + np.arange(len(fresh)) - first_fresh] = frow
    bkeys = np.repeat(np.arange(f, dtype=np.int64), np.diff(bptr)) * KEY_BASE + brow
    # The scalar pattern: old entries keep their rows and move with their column, by 4 Δbptr[p]
    # (column 2p) plus 2 Δc_p (column 2p + 1); the fresh block entries fill the new places.
    indptr, start0, start1, nnz = _scalar_layout(bptr)
    shift0 = start0[:f0] - (4 * old.node_indptr[:-1] - np.arange(f0))
    shift = np.zeros(2 * f0 + 1, dtype=np.int64)  # the last entry: prescribed entries stay 0
    shift[0:-1:2], shift[1:-1:2] = shift0, shift0 + 2 * added[:f0]
    indices = np.empty(nnz, dtype=indptr.dtype)
    indices[np.arange(old.nnz) + np.repeat(shift[:-1], np.diff(old.indptr))] = old.indices
    _place_rows(indices, start0, start1, fcol, count0[fcol] + np.arange(len(fresh)) - first_fresh, frow)
    shift = shift.astype(old.slot.dtype)
    P = len(old.local[0])
    slot = np.empty(k * P, dtype=indptr.dtype)
    column = np.empty_like(slot)
    slot[:k0 * P] = old.slot + shift[old.column]
    column[:k0 * P] = old.column
    new_slot, new_column, _ = _element_slots(pos, bptr, bkeys, start0)
    slot2, column2 = slot.reshape(k, P), column.reshape(k, P)
    slot2[rows], column2[rows] = new_slot, new_column
    return LowerPattern(corners=corners, position=position, indptr=indptr, indices=indices, slot=slot,
                        column=column, local=old.local, node_indptr=bptr, node_rows=brow, node_keys=bkeys)


def lower_values(pattern: LowerPattern, Ke: np.ndarray) -> np.ndarray:
    """(nnz,) CSC data of the free block's lower triangle from (k, d, d) element matrices."""
    a, b = pattern.local
    d = Ke.shape[-1]
    values = np.take(Ke.reshape(len(Ke), d * d), a * d + b, axis=1).ravel()
    return np.bincount(pattern.slot, weights=values, minlength=pattern.nnz + 1)[1:]


def lower_matrix(pattern: LowerPattern, Ke: np.ndarray) -> sp.csc_matrix:
    """The free block's lower triangle (f, f) CSC in elimination order, rows sorted."""
    n = pattern.n_free
    return sp.csc_matrix((lower_values(pattern, Ke), pattern.indices, pattern.indptr), shape=(n, n))
