"""Neighbour search: cell-linked lists on sorted cell keys and a Verlet list with a skin.

Pair criterion (symmetric, variable h): particles i and j are neighbours when

    r_ij < SUPPORT * (h_i + h_j) / 2,

i.e. the support of the kernel evaluated with the pair's mean smoothing length
``h_ij = (h_i + h_j) / 2`` (the equations use the same ``h_ij``, so every pair inside the
support is found and no pair outside is kept). The Verlet list holds the pairs within
that radius plus a skin; it stays valid while ``2 max|x - x_build| + SUPPORT max(h -
h_build) <= skin`` (each particle moved less than skin/2 when h is constant) and is rebuilt
otherwise.

Cells have half the size of the largest search radius (``_SUBCELLS``), so a query scans
5 rows of 5 cells (5 x 5 in 2-D, 25 rows in 3-D). Instead of a dense grid, particles are
sorted by their linear cell key and a row of consecutive cells (consecutive keys) is found
with one binary search, or from a dense array of cell starts when the grid is not much
larger than the cloud: memory is O(N) whatever the extent of the cloud (fragments flying
apart do not blow up a grid). The lists are in gather form (CSR, every particle holds all
its neighbours, itself excluded), built in two parallel passes (count, fill) so that
threads never write to the same memory; the distance test has no jump.
"""

import math

import numba
import numpy as np
from numba import njit, prange

from .half_pairs import upper_pairs
from .kernels import SUPPORT

#: Largest number of cells along all axes together for which int64 cell keys are used.
_MAX_KEY = 2**62
#: A dense array of cell starts is used up to this many cells per particle.
_DENSE_CELLS_PER_POINT = 8
#: Search cells per search radius along each axis: with cells of half the radius a query
#: scans 5^d cells, (5/2)^d radii^d instead of 3^d, i.e. 1.7x fewer candidates in 3-D.
#: The grid is padded by this many layers, so a query's cells are always inside it.
_SUBCELLS = 2


def _grid(x, n, cell_size):
    """Origin and padded cell counts of a grid of cells covering x[:n]."""
    dim = x.shape[1]
    lo = x[:n].min(axis=0) if n > 0 else np.zeros(dim)
    hi = x[:n].max(axis=0) if n > 0 else np.zeros(dim)
    ncell = np.ones(3, dtype=np.int64)
    ncell[:dim] = np.floor((hi - lo) / cell_size).astype(np.int64) + 1 + 2 * _SUBCELLS
    if float(np.prod(ncell.astype(np.float64))) > _MAX_KEY:
        raise ValueError(
            "neighbour search: the particle cloud spans too many cells; remove particles that "
            "flew far away or increase the smoothing length"
        )
    lo3 = np.zeros(3)
    lo3[:dim] = lo
    return lo3, ncell


@njit(cache=True)
def _keys(x, start, stop, lo, inv_cell, ncell):
    """Linear cell key of each particle in x[start:stop] (cells padded by _SUBCELLS
    layers)."""
    dim = x.shape[1]
    keys = np.empty(stop - start, dtype=np.int64)
    for i in range(start, stop):
        key = 0
        stride = 1
        for a in range(dim):
            c = int((x[i, a] - lo[a]) * inv_cell) + _SUBCELLS
            c = min(max(c, 0), ncell[a] - 1)
            key += c * stride
            stride *= ncell[a]
        keys[i - start] = key
    return keys


@njit(cache=True)
def _lower_bound(a, value):
    lo = 0
    hi = a.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < value:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _cell_coord(xa, lo, inv_cell, n):
    c = int((xa - lo) * inv_cell) + _SUBCELLS
    return min(max(c, _SUBCELLS), n - 1 - _SUBCELLS)


@njit(cache=True)
def _search_one(i, xq, hq, x, h, sorted_keys, cell_start, order, lo, inv_cell, ncell, skin,
                exclude, out):
    """Neighbours of query point i: their number, and if out is not empty they are stored
    in out[:count]. Branch-free on the distance test (a third of the candidates are
    neighbours, in no order: a jump per candidate would be mispredicted often), so out
    needs one slot per candidate. Returns (neighbours, candidates)."""
    dim = x.shape[1]
    cx = _cell_coord(xq[i, 0], lo[0], inv_cell, ncell[0])
    cy = _cell_coord(xq[i, 1], lo[1], inv_cell, ncell[1]) if dim >= 2 else 0
    cz = _cell_coord(xq[i, 2], lo[2], inv_cell, ncell[2]) if dim == 3 else 0
    hi = hq[i]
    write = out.shape[0] > 0
    count = 0
    candidates = 0
    zr = _SUBCELLS if dim == 3 else 0
    yr = _SUBCELLS if dim >= 2 else 0
    for dz in range(-zr, zr + 1):
        for dy in range(-yr, yr + 1):
            base = (cz + dz) * ncell[0] * ncell[1] + (cy + dy) * ncell[0] + cx
            if cell_start.shape[0] > 0:
                s = cell_start[base - _SUBCELLS]
                e = cell_start[base + _SUBCELLS + 1]
            else:
                s = _lower_bound(sorted_keys, base - _SUBCELLS)
                e = _lower_bound(sorted_keys, base + _SUBCELLS + 1)
            candidates += e - s
            for t in range(s, e):
                j = order[t]
                r2 = 0.0
                for a in range(dim):
                    d = xq[i, a] - x[j, a]
                    r2 += d * d
                rc = 0.5 * SUPPORT * (hi + h[j]) + skin
                inside = (r2 < rc * rc) & (j != exclude)
                if write:
                    out[count] = j
                count += inside
    return count, candidates


@njit(parallel=True, cache=True)
def _build_csr(xq, hq, n_query, x, h, sorted_keys, cell_start, order, lo, inv_cell, ncell,
               skin, self_exclude, n_chunks):
    counts = np.zeros(n_query + 1, dtype=np.int64)
    candidates = np.zeros(n_query, dtype=np.int64)
    none = np.empty(0, dtype=np.int64)
    for i in prange(n_query):
        exclude = i if self_exclude else -1
        counts[i + 1], candidates[i] = _search_one(i, xq, hq, x, h, sorted_keys, cell_start, order,
                                                   lo, inv_cell, ncell, skin, exclude,
                                                   none)
    offsets = np.cumsum(counts)
    indices = np.empty(offsets[n_query], dtype=np.int64)
    # the fill pass in chunks, each with a scratch row of one slot per candidate
    width = max(candidates.max(), 1) if n_query else 1
    n_chunks = min(n_chunks, n_query)
    for c in prange(n_chunks):
        scratch = np.empty(width, dtype=np.int64)
        for i in range(c * n_query // n_chunks, (c + 1) * n_query // n_chunks):
            exclude = i if self_exclude else -1
            found, _ = _search_one(i, xq, hq, x, h, sorted_keys, cell_start, order, lo,
                                   inv_cell, ncell, skin, exclude, scratch)
            start = offsets[i]
            for t in range(found):  # no slice views: their reference counts are shared
                indices[start + t] = scratch[t]
    return offsets, indices


def _fill_chunks():
    """Chunks of the list's fill pass: enough per thread to balance uneven work."""
    return 64 * numba.get_num_threads()


def _sorted_cells(x, n, cell_size, cover=None):
    """Cells of x[:n]: origin, 1/size, counts, sorted keys, start of each cell, order.

    The grid covers x[:n], or all points of ``cover`` (queries that are not in x must lie
    inside it). A dense array of cell starts is made when the grid has at most
    ``_DENSE_CELLS_PER_POINT`` cells per point; otherwise rows are found by binary search
    in the sorted keys and the start array is empty.
    """
    if cover is None:
        lo, ncell = _grid(x, n, cell_size)
    else:
        lo, ncell = _grid(cover, cover.shape[0], cell_size)
    inv = 1.0 / cell_size
    keys = _keys(x, 0, n, lo, inv, ncell)
    order = np.argsort(keys, kind="stable").astype(np.int64)
    skeys = keys[order]
    total = int(np.prod(ncell))
    if total <= _DENSE_CELLS_PER_POINT * n + 1024:
        start = np.zeros(total + 1, dtype=np.int64)
        np.cumsum(np.bincount(skeys, minlength=total), out=start[1:])
    else:
        start = np.zeros(0, dtype=np.int64)
    return lo, inv, ncell, skeys, start, order


def neighbour_pairs(x, h, *, n_query=None, skin=0.0, n_sources=None):
    """Gather-form neighbour lists of the first n_query points among the first n_sources.

    Args:
        x: (N, dim) positions.
        h: (N,) smoothing lengths.
        n_query: number of leading points that get a list (default all).
        skin: extra search distance, m.
        n_sources: number of leading points that may be neighbours (default all).

    Returns:
        (offsets, indices): neighbours of i are ``indices[offsets[i]:offsets[i+1]]``, all
        j != i with ``r_ij < SUPPORT (h_i + h_j)/2 + skin``.
    """
    n = x.shape[0] if n_sources is None else n_sources
    nq = x.shape[0] if n_query is None else n_query
    x = np.ascontiguousarray(x, dtype=np.float64)
    h = np.ascontiguousarray(h, dtype=np.float64)
    if n == 0 or nq == 0:
        return np.zeros(nq + 1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    cell = (SUPPORT * float(h[:n].max()) + skin) / _SUBCELLS
    lo, inv, ncell, skeys, start, order = _sorted_cells(x, n, cell)
    return _build_csr(x, h, nq, x, h, skeys, start, order, lo, inv, ncell, float(skin), True,
                      _fill_chunks())


def cross_pairs(xq, hq, xs, hs):
    """Neighbours among sources (xs, hs) of each query point (xq, hq), skin 0.

    Returns:
        (offsets, indices) in gather form over the query points; indices refer to sources.
    """
    nq = xq.shape[0]
    ns = xs.shape[0]
    if ns == 0 or nq == 0:
        return np.zeros(nq + 1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    xs = np.ascontiguousarray(xs, dtype=np.float64)
    hs = np.ascontiguousarray(hs, dtype=np.float64)
    cell = 0.5 * SUPPORT * (float(hs.max()) + float(hq.max())) / _SUBCELLS
    xq = np.ascontiguousarray(xq, dtype=np.float64)
    # the grid must cover the query points too, so that their cells are inside it
    lo, inv, ncell, skeys, start, order = _sorted_cells(xs, ns, cell,
                                                        cover=np.concatenate([xs, xq]))
    return _build_csr(xq, np.ascontiguousarray(hq, dtype=np.float64), nq, xs, hs, skeys,
                      start, order, lo, inv, ncell, 0.0, False, _fill_chunks())


def transpose_csr(offsets, indices, n_cols):
    """Transpose a CSR adjacency: for each column, the rows that list it (sorted)."""
    rows = np.repeat(np.arange(offsets.shape[0] - 1, dtype=np.int64), np.diff(offsets))
    order = np.argsort(indices, kind="stable")
    counts = np.bincount(indices, minlength=n_cols)
    t_off = np.zeros(n_cols + 1, dtype=np.int64)
    np.cumsum(counts, out=t_off[1:])
    return t_off, rows[order]


def cell_sort_order(x, h, n_owned, *, skin=0.0):
    """Permutation that sorts owned particles, then ghosts, by cell (for memory locality).

    Owned particles stay first and ghosts after them; within each group particles are
    ordered by the linear key of their search cell.
    """
    n = x.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    cell = SUPPORT * float(h.max()) + skin
    lo, ncell = _grid(x, n, cell)
    keys = _keys(np.ascontiguousarray(x), 0, n, lo, 1.0 / cell, ncell)
    own = np.argsort(keys[:n_owned], kind="stable")
    ghost = n_owned + np.argsort(keys[n_owned:], kind="stable")
    return np.concatenate([own, ghost]).astype(np.int64)


@njit(cache=True)
def _max_drift(x, x_ref, h, h_ref, n):
    """Largest displacement and largest h increase since the build (serial: memory bound)."""
    dim = x.shape[1]
    dmax = 0.0
    gmax = 0.0
    for i in range(n):
        d2 = 0.0
        for a in range(dim):
            d = x[i, a] - x_ref[i, a]
            d2 += d * d
        dmax = max(dmax, d2)
        gmax = max(gmax, h[i] - h_ref[i])
    return math.sqrt(dmax), gmax


class VerletList:
    """Verlet neighbour list with a skin, rebuilt only when particles moved too far.

    Args:
        skin_factor: skin as a fraction of the largest smoothing length at a build.

    Attributes:
        offsets, indices: the gather-form CSR list of the owned particles over owned and
            ghost particles (pairs within the kernel support plus the skin).
        half_offsets, half_indices: the same pairs once each (``j > i``, ghosts kept), for
            the scatter-form passes of :mod:`.half_pairs`.
        n_builds: number of builds so far.
    """

    def __init__(self, *, skin_factor=0.3):
        if skin_factor < 0.0:
            raise ValueError("VerletList: skin_factor must be >= 0 (e.g. 0.3)")
        self.skin_factor = float(skin_factor)
        self.skin = 0.0
        self.offsets = None
        self.indices = None
        self.half_offsets = None
        self.half_indices = None
        self.n_builds = 0
        self._x_ref = None
        self._h_ref = None
        self._n_query = -1
        self._n_total = -1

    def invalidate(self):
        """Force a rebuild at the next :meth:`update` (e.g. after ghosts changed)."""
        self.offsets = None

    def needs_rebuild(self, x, h, n_query):
        """True when the list may miss a pair (or the particle counts changed)."""
        if self.offsets is None or n_query != self._n_query or x.shape[0] != self._n_total:
            return True
        dmax, gmax = _max_drift(x, self._x_ref, h, self._h_ref, x.shape[0])
        return 2.0 * dmax + SUPPORT * gmax > self.skin

    def build(self, x, h, n_query):
        """Build the list of the first n_query points over all points of x."""
        self.skin = self.skin_factor * float(h.max()) if h.shape[0] else 0.0
        self.offsets, self.indices = neighbour_pairs(x, h, n_query=n_query, skin=self.skin)
        self.half_offsets, self.half_indices = upper_pairs(self.offsets, self.indices,
                                                           n_query)
        self._x_ref = x.copy()
        self._h_ref = h.copy()
        self._n_query = n_query
        self._n_total = x.shape[0]
        self.n_builds += 1

    def update(self, x, h, n_query):
        """Rebuild if needed; returns True when the list was rebuilt."""
        if self.needs_rebuild(x, h, n_query):
            self.build(x, h, n_query)
            return True
        return False
