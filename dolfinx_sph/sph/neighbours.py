"""Neighbour search: cell-linked lists on sorted cell keys and a Verlet list with a skin.

Pair criterion (symmetric, variable h): particles i and j are neighbours when

    r_ij < SUPPORT * (h_i + h_j) / 2,

i.e. the support of the kernel evaluated with the pair's mean smoothing length
``h_ij = (h_i + h_j) / 2`` (the equations use the same ``h_ij``, so every pair inside the
support is found and no pair outside is kept). The Verlet list holds the pairs within
that radius plus a skin; it stays valid while no pair's distance changed by more than the
skin less the support's growth, ``min(2 max|u|, diag(box of u)) + SUPPORT max(h -
h_build) <= skin`` (u = x - x_build: each particle moved less than skin/2, or all moved
alike: a translating body, or the two bodies of an impact, each half as far against the
box's centre), and is rebuilt otherwise. The pair passes run over its pairs once each
(:func:`upper_pairs`) filtered to a smaller skin of their own (:func:`pairs_within`,
:class:`VerletList`).

Cells have half the size of the largest search radius (``_SUBCELLS``), so a query scans
5 rows of 5 cells (5 x 5 in 2-D, 25 rows in 3-D). Instead of a dense grid, particles are
sorted by their linear cell key and a row of consecutive cells (consecutive keys) is found
with one binary search, or from a dense array of cell starts when the grid is not much
larger than the cloud: memory is O(N) whatever the extent of the cloud (fragments flying
apart do not blow up a grid). The lists are in gather form (CSR, every particle holds all
its neighbours, itself excluded), built in parallel passes so that threads never write to
the same memory; the distance test has no jump. A first pass counts each query's
candidates (the points of the cells it scans, no distance test); when they fit in
``_ONE_PASS_SLOTS``, one distance pass writes each query's neighbours into its candidate
slots and a last pass packs them, else the distances are computed twice (count, fill).
"""

import math

import numba
import numpy as np
from numba import njit, prange

from .._jit import chunk_range, claim, parallel_and_serial, run_claimed
from .kernels import SUPPORT

#: Largest number of cells along all axes together for which int64 cell keys are used.
_MAX_KEY = 2**62
#: A dense array of cell starts is used up to this many cells per particle.
_DENSE_CELLS_PER_POINT = 8
#: The error of a grid that would need more than _MAX_KEY cells.
_TOO_MANY_CELLS = ("neighbour search: the particle cloud spans too many cells; remove "
                   "particles that flew far away or increase the smoothing length")
#: Search cells per search radius along each axis: with cells of half the radius a query
#: scans 5^d cells, (5/2)^d radii^d instead of 3^d, i.e. 1.7x fewer candidates in 3-D.
#: The grid is padded by this many layers, so a query's cells are always inside it.
_SUBCELLS = 2


@njit(inline="always")
def _coordinates(x, i, dim):
    """(x0, x1, x2) of point i, zeros past dim."""
    return (x[i, 0], x[i, 1] if dim >= 2 else 0.0, x[i, 2] if dim == 3 else 0.0)


@njit(inline="always")
def components(v, dim):
    """(v0, v1, v2) of a vector, zeros past dim."""
    return (v[0], v[1] if dim >= 2 else 0.0, v[2] if dim == 3 else 0.0)


@njit(inline="always")
def set_components(v, dim, v0, v1, v2):
    """v[:dim] = (v0, v1, v2)[:dim]."""
    v[0] = v0
    if dim >= 2:
        v[1] = v1
    if dim == 3:
        v[2] = v2


@njit(inline="always")
def widen(x, i, dim, lo0, lo1, lo2, hi0, hi1, hi2):
    """The box (lo0, lo1, lo2), (hi0, hi1, hi2) widened to hold point i of x, as the six
    bounds. Box passes keep their bounds in locals: written to arrays at every point,
    which the compiler must assume alias x, a pass took 3 ns a point."""
    p0, p1, p2 = _coordinates(x, i, dim)
    return widen_to(dim, p0, p1, p2, lo0, lo1, lo2, hi0, hi1, hi2)


@njit(inline="always")
def widen_to(dim, p0, p1, p2, lo0, lo1, lo2, hi0, hi1, hi2):
    """:func:`widen` for the point (p0, p1, p2)."""
    lo0 = min(lo0, p0)
    hi0 = max(hi0, p0)
    if dim >= 2:
        lo1 = min(lo1, p1)
        hi1 = max(hi1, p1)
    if dim == 3:
        lo2 = min(lo2, p2)
        hi2 = max(hi2, p2)
    return lo0, lo1, lo2, hi0, hi1, hi2


@njit(cache=True)
def _extend_bounds(x, n, lo, hi):
    """Widen the box [lo, hi] to hold x[:n] (in place; one pass: numpy's min and max over
    an axis cost tens of microseconds each on the small sets of a coupling surface)."""
    dim = x.shape[1]
    lo0, lo1, lo2 = components(lo, dim)
    hi0, hi1, hi2 = components(hi, dim)
    for i in range(n):
        lo0, lo1, lo2, hi0, hi1, hi2 = widen(x, i, dim, lo0, lo1, lo2, hi0, hi1, hi2)
    set_components(lo, dim, lo0, lo1, lo2)
    set_components(hi, dim, hi0, hi1, hi2)


@njit(cache=True)
def _box(x, n, extra):
    """(lo, hi) of the box of x[:n] and of the points of extra; zeros when both are empty."""
    dim = x.shape[1]
    lo, hi = np.full(dim, np.inf), np.full(dim, -np.inf)
    _extend_bounds(x, n, lo, hi)
    _extend_bounds(extra, extra.shape[0], lo, hi)
    if lo[0] > hi[0]:
        return np.zeros(dim), np.zeros(dim)
    return lo, hi


@njit(cache=True)
def _grid_of_box(lo, hi, cell_size):
    """Origin (3,), padded cell counts (3,) and their product (float: it may pass int64)
    of a grid of cells covering the box [lo, hi]."""
    lo3 = np.zeros(3)
    ncell = np.ones(3, dtype=np.int64)
    total = 1.0
    for a in range(lo.shape[0]):
        lo3[a] = lo[a]
        ncell[a] = int(math.floor((hi[a] - lo[a]) / cell_size)) + 1 + 2 * _SUBCELLS
        total *= ncell[a]
    return lo3, ncell, total


def _grid(x, n, cell_size):
    """Origin and padded cell counts of a grid of cells covering x[:n]."""
    lo3, ncell, total = _grid_of_box(*_box(x, n, x[:0]), cell_size)
    if total > _MAX_KEY:
        raise ValueError(_TOO_MANY_CELLS)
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
def _query_cells(i, xq, lo, inv_cell, ncell):
    """Cell coordinates (cx, cy, cz) of query point i, kept inside the padded grid."""
    dim = xq.shape[1]
    cx = _cell_coord(xq[i, 0], lo[0], inv_cell, ncell[0])
    cy = _cell_coord(xq[i, 1], lo[1], inv_cell, ncell[1]) if dim >= 2 else 0
    cz = _cell_coord(xq[i, 2], lo[2], inv_cell, ncell[2]) if dim == 3 else 0
    return cx, cy, cz


@njit(cache=True)
def _row(dz, dy, cx, cy, cz, sorted_keys, cell_start, ncell):
    """(start, stop) in the sorted points of the row of 2 _SUBCELLS + 1 cells centred on
    cell (cx, cy + dy, cz + dz)."""
    base = (cz + dz) * ncell[0] * ncell[1] + (cy + dy) * ncell[0] + cx
    if cell_start.shape[0] > 0:
        return cell_start[base - _SUBCELLS], cell_start[base + _SUBCELLS + 1]
    return (_lower_bound(sorted_keys, base - _SUBCELLS),
            _lower_bound(sorted_keys, base + _SUBCELLS + 1))


@njit(cache=True)
def _candidates(i, xq, sorted_keys, cell_start, lo, inv_cell, ncell):
    """Number of points in the cells that query point i scans (no distance test)."""
    dim = xq.shape[1]
    cx, cy, cz = _query_cells(i, xq, lo, inv_cell, ncell)
    zr = _SUBCELLS if dim == 3 else 0
    yr = _SUBCELLS if dim >= 2 else 0
    count = 0
    for dz in range(-zr, zr + 1):
        for dy in range(-yr, yr + 1):
            s, e = _row(dz, dy, cx, cy, cz, sorted_keys, cell_start, ncell)
            count += e - s
    return count


@njit(inline="always")
def _distance2(dim, q0, q1, q2, x, j):
    """|q - x_j|^2 written out per dimension: a loop over a run-time dim keeps LLVM from
    unrolling it, and the distance pass then ran 2.3 times slower."""
    d0 = q0 - x[j, 0]
    if dim == 1:
        return d0 * d0
    d1 = q1 - x[j, 1]
    if dim == 2:
        return d0 * d0 + d1 * d1
    d2 = q2 - x[j, 2]
    return d0 * d0 + d1 * d1 + d2 * d2


@njit(cache=True)
def _search_one(i, xq, hq, x, h, sorted_keys, cell_start, order, lo, inv_cell, ncell, skin,
                exclude, out, base):
    """Neighbours of query point i: their number, stored in out[base:base + count].
    Branch-free on the distance test (a third of the candidates are neighbours, in no
    order: a jump per candidate would be mispredicted often), so out needs one slot per
    candidate from base on; every candidate is written (a test whether to write cost a
    quarter of the pass)."""
    dim = x.shape[1]
    cx, cy, cz = _query_cells(i, xq, lo, inv_cell, ncell)
    q0, q1, q2 = _coordinates(xq, i, dim)
    hi = hq[i]
    count = 0
    zr = _SUBCELLS if dim == 3 else 0
    yr = _SUBCELLS if dim >= 2 else 0
    for dz in range(-zr, zr + 1):
        for dy in range(-yr, yr + 1):
            s, e = _row(dz, dy, cx, cy, cz, sorted_keys, cell_start, ncell)
            for t in range(s, e):
                j = order[t]
                rc = 0.5 * SUPPORT * (hi + h[j]) + skin
                inside = (_distance2(dim, q0, q1, q2, x, j) < rc * rc) & (j != exclude)
                out[base + count] = j
                count += inside
    return count


#: Most candidate slots (int64: 256 MiB) of the one-pass build; above it the list is built
#: in two distance passes (count, then fill) in the memory of the list itself.
_ONE_PASS_SLOTS = 2**25


def _build_csr_form(xq, hq, n_query, x, h, sorted_keys, cell_start, order, lo, inv_cell,
                    ncell, skin, self_exclude, n_chunks, max_slots):
    """The CSR list of the query points (see :func:`neighbour_pairs`), in parallel passes
    (``_build_csr``) or on one thread (``_build_csr_serial``: a few hundred queries, as a
    coupling surface's, take less time than waking the threads three times)."""
    bound = np.zeros(n_query + 1, dtype=np.int64)
    for i in prange(n_query):
        bound[i + 1] = _candidates(i, xq, sorted_keys, cell_start, lo, inv_cell, ncell)
    width = max(bound.max(), 1)
    bound = np.cumsum(bound)
    counts = np.zeros(n_query + 1, dtype=np.int64)
    if bound[n_query] <= max_slots:
        # one distance pass into each query's candidate slots, then packed
        slots = np.empty(max(bound[n_query], 1), dtype=np.int64)
        for i in prange(n_query):
            exclude = i if self_exclude else -1
            counts[i + 1] = _search_one(i, xq, hq, x, h, sorted_keys, cell_start, order, lo,
                                        inv_cell, ncell, skin, exclude, slots, bound[i])
        offsets = np.cumsum(counts)
        indices = np.empty(offsets[n_query], dtype=np.int64)
        for i in prange(n_query):
            for t in range(counts[i + 1]):
                indices[offsets[i] + t] = slots[bound[i] + t]
        return offsets, indices
    # two distance passes in chunks, each with a scratch row of one slot per candidate:
    # the first counts, the second fills
    n_chunks = min(n_chunks, n_query)
    for c in prange(n_chunks):
        scratch = np.empty(width, dtype=np.int64)
        for i in range(c * n_query // n_chunks, (c + 1) * n_query // n_chunks):
            exclude = i if self_exclude else -1
            counts[i + 1] = _search_one(i, xq, hq, x, h, sorted_keys, cell_start, order, lo,
                                        inv_cell, ncell, skin, exclude, scratch, 0)
    offsets = np.cumsum(counts)
    indices = np.empty(offsets[n_query], dtype=np.int64)
    for c in prange(n_chunks):
        scratch = np.empty(width, dtype=np.int64)
        for i in range(c * n_query // n_chunks, (c + 1) * n_query // n_chunks):
            exclude = i if self_exclude else -1
            found = _search_one(i, xq, hq, x, h, sorted_keys, cell_start, order, lo,
                                inv_cell, ncell, skin, exclude, scratch, 0)
            start = offsets[i]
            for t in range(found):  # no slice views: their reference counts are shared
                indices[start + t] = scratch[t]
    return offsets, indices


_build_csr, _build_csr_serial = parallel_and_serial(_build_csr_form)
#: Below this many query points the list is built on one thread.
_SERIAL_QUERIES = 512


def _build(xq, hq, n_query, *grid_and_options):
    build = _build_csr_serial if n_query < _SERIAL_QUERIES else _build_csr
    return build(xq, hq, n_query, *grid_and_options, _ONE_PASS_SLOTS)


def _fill_chunks():
    """Chunks of the list's fill pass: enough per thread to balance uneven work."""
    return 64 * numba.get_num_threads()


def _sorted_cells(x, n, cell_size):
    """Cells of x[:n]: origin, 1/size, counts, sorted keys, start of each cell, order.

    A dense array of cell starts is made when the grid has at most
    ``_DENSE_CELLS_PER_POINT`` cells per point; otherwise rows are found by binary search
    in the sorted keys and the start array is empty.
    """
    lo, ncell = _grid(x, n, cell_size)
    inv = 1.0 / cell_size
    keys = _keys(x, 0, n, lo, inv, ncell)
    # numpy's stable sort, not numba's: it takes the runs of keys that stay sorted between
    # builds (the solver keeps its particles in cell order), 0.02 ms against 0.6 for 17 600
    order = np.argsort(keys, kind="stable")
    skeys, start = _cell_starts(keys, order, ncell, _DENSE_CELLS_PER_POINT * n + 1024)
    return lo, inv, ncell, skeys, start, order


@njit(cache=True)
def _cell_starts(keys, order, ncell, dense_limit):
    """(sorted keys, start of each cell in them): the starts are dense when the grid has
    at most dense_limit cells, else empty (rows are then found by binary search). Compiled:
    numpy's gather, bincount and cumsum cost tens of microseconds each on the few hundred
    points of a coupling search."""
    skeys = keys[order]
    total = ncell[0] * ncell[1] * ncell[2]
    if total > dense_limit:
        return skeys, np.zeros(0, dtype=np.int64)
    return skeys, _key_starts(keys, total)


@njit(cache=True)
def _key_starts(keys, n_keys):
    """Start of each key of [0, n_keys) in the sorted keys (n_keys + 1 entries)."""
    start = np.zeros(n_keys + 1, dtype=np.int64)
    for k in range(keys.shape[0]):
        start[keys[k] + 1] += 1
    for c in range(n_keys):
        start[c + 1] += start[c]
    return start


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
    return _build(x, h, nq, x, h, skeys, start, order, lo, inv, ncell, float(skin), True,
                  _fill_chunks())


@njit(cache=True)
def _near_box(x, h, h_other, lo, hi):
    """Indices of the points of x whose support, with any point of smoothing length up to
    h_other, can reach the box [lo, hi] (the box widened by SUPPORT (h_i + h_other) / 2)."""
    dim = x.shape[1]
    lo0, lo1, lo2 = components(lo, dim)
    hi0, hi1, hi2 = components(hi, dim)
    keep = np.empty(x.shape[0], dtype=np.int64)
    count = 0
    for i in range(x.shape[0]):
        r = 0.5 * SUPPORT * (h[i] + h_other)
        inside = (x[i, 0] >= lo0 - r) & (x[i, 0] <= hi0 + r)
        if dim >= 2:
            inside &= (x[i, 1] >= lo1 - r) & (x[i, 1] <= hi1 + r)
        if dim == 3:
            inside &= (x[i, 2] >= lo2 - r) & (x[i, 2] <= hi2 + r)
        keep[count] = i
        count += inside
    return keep[:count]


def cross_pairs(xq, hq, xs, hs):
    """Neighbours among sources (xs, hs) of each query point (xq, hq), skin 0.

    Only the query points that can reach the box of the sources are searched, among the
    sources that can reach the box of those: a coupling's virtual particles under one
    side of a body would otherwise make every particle of the body scan 5^d empty cells,
    and a far facet's reach would set the cell size.

    Returns:
        (offsets, indices) in gather form over the query points; indices refer to sources.
    """
    return _cross_search(np.ascontiguousarray(xq, dtype=np.float64),
                         np.ascontiguousarray(hq, dtype=np.float64),
                         np.ascontiguousarray(xs, dtype=np.float64),
                         np.ascontiguousarray(hs, dtype=np.float64), _fill_chunks())


@njit(cache=True)
def _cross_search(xq, hq, xs, hs, n_chunks):
    """:func:`cross_pairs` in one compiled call: it runs every step on the few hundred
    points of a coupling surface, where a dozen numpy and numba calls from Python took
    0.1 ms (a 2-D bar's 4800 particles against 288 virtual particles: 111 us)."""
    nq = xq.shape[0]
    ns = xs.shape[0]
    offsets = np.zeros(nq + 1, dtype=np.int64)
    if ns == 0 or nq == 0:
        return offsets, np.zeros(0, dtype=np.int64)
    lo, hi = _box(xs, ns, xs[:0])
    queries = _near_box(xq, hq, hs.max(), lo, hi)
    n_near = queries.shape[0]
    if n_near == 0:
        return offsets, np.zeros(0, dtype=np.int64)
    xq_near, hq_near = _subset(xq, hq, queries)
    hq_max = hq_near.max()
    lo, hi = _box(xq_near, n_near, xq_near[:0])
    sources = _near_box(xs, hs, hq_max, lo, hi)
    if sources.shape[0] == 0:
        return offsets, np.zeros(0, dtype=np.int64)
    xs_near, hs_near = _subset(xs, hs, sources)
    cell = 0.5 * SUPPORT * (hs_near.max() + hq_max) / _SUBCELLS
    # the grid must cover the query points too, so that their cells are inside it
    lo, hi = _box(xs_near, sources.shape[0], xq_near)
    lo3, ncell, total = _grid_of_box(lo, hi, cell)
    if total > _MAX_KEY:
        raise ValueError(_TOO_MANY_CELLS)
    inv = 1.0 / cell
    keys = _keys(xs_near, 0, sources.shape[0], lo3, inv, ncell)
    dense_limit = _DENSE_CELLS_PER_POINT * sources.shape[0] + 1024
    if total <= dense_limit:
        order, skeys, start = _counting_sort(keys, int(total))
    else:
        order = np.argsort(keys, kind="mergesort")  # stable: reproducible pair order
        skeys, start = _cell_starts(keys, order, ncell, dense_limit)
    if n_near < _SERIAL_QUERIES:
        near_offsets, near_indices = _build_csr_serial(
            xq_near, hq_near, n_near, xs_near, hs_near, skeys, start, order, lo3, inv, ncell,
            0.0, False, n_chunks, _ONE_PASS_SLOTS)
    else:
        near_offsets, near_indices = _build_csr(
            xq_near, hq_near, n_near, xs_near, hs_near, skeys, start, order, lo3, inv, ncell,
            0.0, False, n_chunks, _ONE_PASS_SLOTS)
    indices = np.empty(near_indices.shape[0], dtype=np.int64)
    for k in range(indices.shape[0]):
        indices[k] = sources[near_indices[k]]
    for r in range(n_near):
        offsets[queries[r] + 1] = near_offsets[r + 1] - near_offsets[r]
    for i in range(nq):
        offsets[i + 1] += offsets[i]
    return offsets, indices


@njit(cache=True)
def _counting_sort(keys, n_keys):
    """(order, sorted keys, start of each key in them) of keys in [0, n_keys): a stable
    counting sort, O(len + n_keys) (numba's merge sort of 200 keys took 9 us)."""
    start = _key_starts(keys, n_keys)
    order = np.empty(keys.shape[0], dtype=np.int64)
    skeys = np.empty(keys.shape[0], dtype=np.int64)
    slot = start[:-1].copy()
    for k in range(keys.shape[0]):
        key = keys[k]
        order[slot[key]] = k
        skeys[slot[key]] = key
        slot[key] += 1
    return order, skeys, start


@njit(cache=True)
def _subset(x, h, keep):
    """(x[keep], h[keep]), or x and h themselves when keep is every point."""
    if keep.shape[0] == x.shape[0]:
        return x, h
    return x[keep], h[keep]


@njit(cache=True)
def restrict_columns(offsets, indices, new_index):
    """The CSR list with each column c renamed new_index[c] and the entries of columns
    with new_index < 0 dropped (rows and the order within them kept).

    Returns:
        (offsets, indices) of the restricted list.
    """
    n_rows = offsets.shape[0] - 1
    out_offsets = np.zeros(n_rows + 1, dtype=np.int64)
    out_indices = np.empty(indices.shape[0], dtype=np.int64)
    count = 0
    for i in range(n_rows):
        for k in range(offsets[i], offsets[i + 1]):
            c = new_index[indices[k]]
            if c >= 0:
                out_indices[count] = c
                count += 1
        out_offsets[i + 1] = count
    return out_offsets, out_indices[:count].copy()


@njit(cache=True)
def transpose_csr(offsets, indices, n_cols):
    """Transpose a CSR adjacency: for each column, the rows that list it (sorted).

    A counting sort of the entries by column (compiled: numpy's repeat, argsort, bincount
    and cumsum took 48 us on a coupling surface's few thousand pairs)."""
    t_off = _key_starts(indices, n_cols)
    slot = t_off[:-1].copy()
    rows = np.empty(indices.shape[0], dtype=np.int64)
    for i in range(offsets.shape[0] - 1):
        for k in range(offsets[i], offsets[i + 1]):
            c = indices[k]
            rows[slot[c]] = i
            slot[c] += 1
    return t_off, rows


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


@njit(parallel=True, cache=True)
def _count_upper(offsets, indices, n_query, counts):
    for i in prange(n_query):
        c = 0
        for k in range(offsets[i], offsets[i + 1]):
            c += indices[k] > i
        counts[i] = c


@njit(parallel=True, cache=True)
def _fill_upper(offsets, indices, n_query, half_offsets, half_indices):
    for i in prange(n_query):
        slot = half_offsets[i]
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            if j > i:
                half_indices[slot] = j
                slot += 1


#: Type of the neighbours of the half lists (:func:`upper_pairs`, and :func:`pairs_within`
#: of them) and of the pair record: the pair passes stream them every step, where the
#: full list is read at its filters only.
PAIR_INDEX = np.int32


def check_pair_index(n_points, owner):
    """Raise ValueError (naming ``owner``) when n_points exceed what PAIR_INDEX holds."""
    if n_points > np.iinfo(PAIR_INDEX).max:
        raise ValueError(f"{owner}: {n_points} particles on one rank is more than "
                         f"{np.iinfo(PAIR_INDEX).max}; run on more MPI ranks")


def upper_pairs(offsets, indices, n_query):
    """The pairs (i, j > i) of a CSR list of the first n_query points over all points.

    Ghost points (``j >= n_query``) are kept for every query: no query lists them.

    Returns:
        (offsets, indices) of the half list, the neighbours in their original order and
        of type :data:`PAIR_INDEX` (the points must number fewer than its largest value).
    """
    counts = np.empty(n_query, dtype=np.int64)
    _count_upper(offsets, indices, n_query, counts)
    half_offsets = np.zeros(n_query + 1, dtype=np.int64)
    np.cumsum(counts, out=half_offsets[1:])
    half_indices = np.empty(half_offsets[-1], dtype=PAIR_INDEX)
    _fill_upper(offsets, indices, n_query, half_offsets, half_indices)
    return half_offsets, half_indices


@njit(parallel=True, cache=True)
def _within(offsets, indices, n_query, x, h, skin, kept_offsets, kept):
    """Count (kept empty) or fill the entries of a CSR list within SUPPORT h_ij + skin.
    Branch-free as the search (the tests' outcomes come in no order): every entry is
    written, over the last kept one, and into the spare last slot of kept once the row
    is full."""
    dim = x.shape[1]
    fill = kept.shape[0] > 0
    spare = kept.shape[0] - 1
    for i in prange(n_query):
        q0, q1, q2 = _coordinates(x, i, dim)
        hi = h[i]
        slot = kept_offsets[i] if fill else 0  # (counting: entry i is i - 1's count)
        stop = kept_offsets[i + 1] if fill else 0
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            reach = 0.5 * SUPPORT * (hi + h[j]) + skin
            if fill:
                kept[slot if slot < stop else spare] = j
            slot += _distance2(dim, q0, q1, q2, x, j) < reach * reach
        if not fill:
            kept_offsets[i + 1] = slot


def pairs_within(offsets, indices, n_query, x, h, *, skin):
    """The entries of a CSR list of the first n_query points over all points of x that
    lie within ``SUPPORT (h_i + h_j) / 2 + skin`` (a list filtered to a smaller skin).

    Returns:
        (offsets, indices) of the kept entries, in their original order.
    """
    kept_offsets = np.zeros(n_query + 1, dtype=np.int64)
    none = np.zeros(0, dtype=indices.dtype)
    _within(offsets, indices, n_query, x, h, float(skin), kept_offsets, none)
    np.cumsum(kept_offsets, out=kept_offsets)  # counts (from 0) -> offsets
    kept = np.empty(kept_offsets[-1] + 1, dtype=indices.dtype)  # and a spare slot
    _within(offsets, indices, n_query, x, h, float(skin), kept_offsets, kept)
    return kept_offsets, kept[:-1]


def _drift_bound_form(threads, n_chunks, x, x_ref, h, h_ref, n):
    """A bound on how much any pair's distance changed since the reference positions,
    and the largest h increase, over the first n points (memory bound: in n_chunks
    claimed chunks, exact whichever thread takes which, as maxima and minima are).

    A pair's distance changes by at most |u_i - u_j|, u the displacements. Two bounds of
    that hold for every pair: 2 max|u|, and the diagonal of the box around all u
    (|u_i - u_j| <= 2 max|u - u_c| for any common u_c, here the box's centre). The second
    ignores a common motion: a translating body, or the two halves of an impact (each
    moving half as far against the box's centre); the smaller of the two is returned.
    """
    dim = x.shape[1]
    # per chunk: max |u|^2, max h growth, the box's lower corner (2-4), its upper one (5-7)
    partial = np.empty((n_chunks, 8))
    claimed = np.zeros(1, dtype=np.int64)
    for _thread in prange(min(threads, n_chunks)):
        while True:
            chunk = claim(claimed, 0)
            if chunk >= n_chunks:
                break
            dmax = 0.0
            gmax = 0.0
            lo0 = lo1 = lo2 = np.inf
            hi0 = hi1 = hi2 = -np.inf
            start, stop = chunk_range(chunk, n, n_chunks)
            for i in range(start, stop):
                d0 = x[i, 0] - x_ref[i, 0]
                d1 = x[i, 1] - x_ref[i, 1] if dim >= 2 else 0.0
                d2 = x[i, 2] - x_ref[i, 2] if dim == 3 else 0.0
                dmax = max(dmax, d0 * d0 + d1 * d1 + d2 * d2)
                gmax = max(gmax, h[i] - h_ref[i])
                lo0, lo1, lo2, hi0, hi1, hi2 = widen_to(dim, d0, d1, d2, lo0, lo1, lo2, hi0,
                                                        hi1, hi2)
            partial[chunk, 0] = dmax
            partial[chunk, 1] = gmax
            for a, bound in enumerate((lo0, lo1, lo2, hi0, hi1, hi2)):
                partial[chunk, 2 + a] = bound
    dmax = 0.0
    gmax = 0.0
    diagonal = 0.0  # (inf with no points; the first bound is then 0)
    for a in range(dim):
        low = np.inf
        high = -np.inf
        for chunk in range(n_chunks):
            low = min(low, partial[chunk, 2 + a])
            high = max(high, partial[chunk, 5 + a])
        diagonal += (high - low) ** 2
    for chunk in range(n_chunks):
        dmax = max(dmax, partial[chunk, 0])
        gmax = max(gmax, partial[chunk, 1])
    return min(2.0 * math.sqrt(dmax), math.sqrt(diagonal)), gmax


_drift_bound_threads, _drift_bound_serial = parallel_and_serial(_drift_bound_form)


#: The half list gets the skin that the particles' drift uses up in about this many steps
#: (checks of :meth:`VerletList.action`: the solver's one a step, two with an evolving h).
#: On the 3-D block of benchmarks/sph_step.py a filter costs 130 ns per particle (0.15 of
#: a step) and the skin's pairs 113 f ns per particle-step (9.5 of 37.5 pairs at 12 ns
#: each for the whole skin, f = 1), f the half skin over the skin; with K steps to drift
#: across the whole skin the sum 113 f + 130 / (f K) is least at f K = sqrt(1.15 K): 10
#: steps for the block's K = 88, within 3 % of it from 7 to 14. Where the half skin would
#: be more than half the skin (the particles cross the whole skin in 16 steps or fewer:
#: the rubber rings take 10) it is the whole skin: it would not be filtered before the
#: full list's rebuild, which would only come sooner.
STEPS_PER_FILTER = 8

#: Smallest half skin, as a fraction of the skin: for particles (nearly) at rest.
MIN_HALF_SKIN = 0.05

#: Checks after a filter before a half skin much larger than the drift needs is cut
#: down by an early filter (the drift per step is measured over them).
PROBE_CHECKS = 3

#: Actions of :meth:`VerletList.action`: rebuild the full list, or filter the half list
#: again from it.
BUILD = "build"
FILTER = "filter"


class VerletList:
    """Verlet neighbour lists with a skin, rebuilt only when particles moved too far.

    Two lists: the full gather-form list (pairs within the support plus the skin), and
    the half list that the pair passes run over, with a skin of its own, filtered again
    from the full list when the particles have used it up. The passes evaluate every pair
    they are given (a skin pair at full cost, with F = 0: cheaper than a branch once the
    pair loop is vectorised), so a small half skin spares them most of the skin's pairs
    (a quarter of the pairs of the 3-D block with skin 0.3 h). The half skin follows the
    particles' drift: what it uses up in :data:`STEPS_PER_FILTER` checks (at least
    :data:`MIN_HALF_SKIN` of the skin; the whole skin until the drift is known, and where
    that would be more than half of it). Each filter needs the pairs within the support
    plus the new half skin, so the full list is rebuilt when it has less than that left.

    Args:
        skin_factor: skin of the full list as a fraction of the largest smoothing length
            at a build.
        steps_per_filter: steps (checks) a half skin should last; 0 keeps the whole skin
            and never filters on its own.

    Attributes:
        offsets, indices: the gather-form CSR list of the owned particles over owned and
            ghost particles (pairs within the kernel support plus :attr:`skin`).
        upper_offsets, upper_indices: its pairs once each (``j > i``, ghosts kept).
        half_offsets, half_indices: those within the support plus :attr:`half_skin`, for
            the scatter-form passes of :mod:`.half_pairs` (the upper list itself while
            the half skin is the whole skin).
        n_builds, n_filters: builds of the full list and filters of the half list so far
            (a build filters too).
    """

    def __init__(self, *, skin_factor=0.3, steps_per_filter=STEPS_PER_FILTER):
        if skin_factor < 0.0:
            raise ValueError("VerletList: skin_factor must be >= 0 (e.g. 0.3)")
        if steps_per_filter < 0:
            raise ValueError("VerletList: steps_per_filter must be >= 0 (0: no filter of "
                             f"the half list on its own), got {steps_per_filter}")
        self.skin_factor = float(skin_factor)
        self.steps_per_filter = steps_per_filter
        self.skin = 0.0
        self.half_skin = 0.0
        self.offsets = None
        self.indices = None
        self.upper_offsets = self.upper_indices = None
        self.half_offsets = self.half_indices = None
        self.n_builds = 0
        self.n_filters = 0
        self._x_ref = self._h_ref = None  # at the build
        self._x_half = self._h_half = None  # at the filter
        self._checks = 0  # since the filter
        self._drift_per_check = None  # m, over the last filter's checks
        self._n_query = -1
        self._n_total = -1

    def invalidate(self):
        """Force a rebuild at the next :meth:`update` (e.g. after ghosts changed)."""
        self.offsets = None

    def action(self, x, h, n_query):
        """What keeps the lists holding every pair at x, h: None (they do), :data:`FILTER`
        (the half list again from the full one: its skin is used up, or a much smaller
        one would do) or :data:`BUILD` (the full list too; also when the particle counts
        changed). Each call counts as a step of the drift rate.

        While the half list holds every pair, so does the full one: at its filter the
        full list had the half skin to spare, and since then no pair moved more than that.
        """
        if self.offsets is None or n_query != self._n_query or x.shape[0] != self._n_total:
            return BUILD
        self._checks += 1
        moved = _drift(x, self._x_half, h, self._h_half)
        self._drift_per_check = moved / self._checks
        wanted = self._wanted_half_skin()
        if moved <= self.half_skin:
            early = self._checks == PROBE_CHECKS and wanted < 0.5 * self.half_skin
            return FILTER if early and self.drift(x, h) + wanted <= self.skin else None
        return FILTER if self.drift(x, h) + wanted <= self.skin else BUILD

    def _wanted_half_skin(self):
        """The half skin for the drift rate measured (the whole skin while unknown)."""
        if self._drift_per_check is None or self.steps_per_filter == 0:
            return self.skin
        lasting = self.steps_per_filter * self._drift_per_check
        if lasting > 0.5 * self.skin:
            return self.skin
        return max(MIN_HALF_SKIN * self.skin, lasting)

    def drift(self, x, h):
        """How far the full list is into its skin (m): a bound on any pair's change of
        distance since the build (:func:`_drift_bound_form`) plus the support's growth with h.
        The list holds every pair while this is at most :attr:`skin`."""
        return _drift(x, self._x_ref, h, self._h_ref)

    def build(self, x, h, n_query):
        """Build the lists of the first n_query points over all points of x.

        Raises:
            ValueError: more points than the half lists' indices hold.
        """
        check_pair_index(x.shape[0], "VerletList")
        self.skin = self.skin_factor * float(h.max()) if h.shape[0] else 0.0
        self.offsets, self.indices = neighbour_pairs(x, h, n_query=n_query, skin=self.skin)
        self.upper_offsets, self.upper_indices = upper_pairs(self.offsets, self.indices,
                                                             n_query)
        self._x_ref = x.copy()
        self._h_ref = h.copy()
        self._n_query = n_query
        self._n_total = x.shape[0]
        self.n_builds += 1
        self.filter_half(x, h)

    def filter_half(self, x, h):
        """The half list again from the full one at x, h, with the half skin that the
        drift rate asks for (:meth:`action` says when)."""
        self.half_skin = self._wanted_half_skin()
        if self.half_skin < self.skin:
            self.half_offsets, self.half_indices = pairs_within(
                self.upper_offsets, self.upper_indices, self._n_query, x, h,
                skin=self.half_skin)
        else:
            self.half_offsets, self.half_indices = self.upper_offsets, self.upper_indices
        self._x_half = x.copy()
        self._h_half = h.copy()
        self._checks = 0
        self.n_filters += 1

    def update(self, x, h, n_query):
        """Rebuild or filter if needed; returns True when the full list was rebuilt."""
        action = self.action(x, h, n_query)
        if action == BUILD:
            self.build(x, h, n_query)
        elif action == FILTER:
            self.filter_half(x, h)
        return action == BUILD


def _drift(x, x_ref, h, h_ref):
    """:func:`_drift_bound_form` against a reference, with the support's growth (m)."""
    n = x.shape[0]
    moved, grown = run_claimed((_drift_bound_threads, _drift_bound_serial), n, x.shape[1],
                               x, x_ref, h, h_ref, n)
    return moved + SUPPORT * grown
