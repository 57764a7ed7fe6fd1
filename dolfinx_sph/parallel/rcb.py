"""Recursive coordinate bisection (RCB) of particle positions over the ranks of a communicator.

The ranks ``[r0, r1)`` of a tree node are split into ``n_left = (r1 - r0) // 2`` and the rest;
the node's particles are cut by a plane normal to the longest side of their bounding box, at
the weighted quantile ``n_left / (r1 - r0)``.  The cut is found by a collective multisection
search (``_N_PROBES`` probe planes per round, one ``Allreduce`` per round), then moved to the
middle of the gap between the two particles next to it, so a particle never sits on a plane.

The tree covers all of space: the outer boxes extend to infinity, so every point, also one
that has left the particles' initial bounding box, has exactly one owner.  A point on the
left of a plane is one with ``x[axis] < cut``.
"""

import logging

import numba
import numpy as np
from mpi4py import MPI

from dolfinx_sph.parallel._collective import check_positions, point_bounds, ranks_where

logger = logging.getLogger(__name__)

_N_PROBES = 16
_MAX_ROUNDS = 64


@numba.njit(cache=True)
def rcb_owner(axis, cut, child, x):
    """Owner rank of each point (numba kernel on the arrays of an :class:`RCBDecomposition`).

    Args:
        axis: (M,) int64 cut axis of each internal node.
        cut: (M,) float64 cut coordinate of each internal node.
        child: (M, 2) int64 children (left, right): ``c >= 0`` is an internal node, ``c < 0``
            the leaf of rank ``-c - 1``.
        x: (N, dim) float64 points.

    Returns:
        (N,) int64 owner ranks; all zero when the tree has no internal node (one rank).
    """
    n = x.shape[0]
    owner = np.zeros(n, dtype=np.int64)
    if axis.shape[0] == 0:
        return owner
    for i in range(n):
        node = 0
        while node >= 0:
            side = 0 if x[i, axis[node]] < cut[node] else 1
            node = child[node, side]
        owner[i] = -node - 1
    return owner


@numba.njit(cache=True)
def ranks_near_boxes(box_lo, box_hi, x, radius, exclude):
    """Ranks whose box lies within ``radius`` of each point, as a CSR list.

    A box is reached when the Euclidean distance from the point to the box is at most the
    point's radius (points inside the box are at distance zero).

    Args:
        box_lo: (P, dim) float64 lower corners (``-inf`` allowed).
        box_hi: (P, dim) float64 upper corners (``+inf`` allowed; an empty box has lo > hi
            and is never reached).
        x: (N, dim) float64 points.
        radius: (N,) float64 radius of each point.
        exclude: (N,) int64 rank to leave out for each point (e.g. its owner), or -1.

    Returns:
        ``(offsets, ranks)``: (N + 1,) int64 and (offsets[-1],) int64; the ranks of point ``i``
        are ``ranks[offsets[i]:offsets[i + 1]]``, ascending.
    """
    n, dim = x.shape
    n_ranks = box_lo.shape[0]
    offsets = np.zeros(n + 1, dtype=np.int64)
    for sweep in range(2):
        if sweep == 1:
            ranks = np.empty(offsets[n], dtype=np.int64)
        for i in range(n):
            r2 = radius[i] * radius[i]
            k = offsets[i]
            for r in range(n_ranks):
                if r == exclude[i] or box_lo[r, 0] > box_hi[r, 0]:
                    continue
                d2 = 0.0
                for a in range(dim):
                    if x[i, a] < box_lo[r, a]:
                        d2 += (box_lo[r, a] - x[i, a]) ** 2
                    elif x[i, a] > box_hi[r, a]:
                        d2 += (x[i, a] - box_hi[r, a]) ** 2
                if d2 <= r2:
                    if sweep == 1:
                        ranks[k] = r
                    k += 1
            if sweep == 0:
                offsets[i + 1] = k - offsets[i]
        if sweep == 0:
            for i in range(n):
                offsets[i + 1] += offsets[i]
    return offsets, ranks


class RCBDecomposition:
    """The cut-plane tree of an RCB decomposition and the box of every rank.

    Attributes:
        axis: (M,) int64 cut axis of each internal node (``M = n_ranks - 1``; node 0 is
            the root).
        cut: (M,) float64 cut coordinate of each internal node.
        child: (M, 2) int64 children, encoded as in :func:`rcb_owner`.
        box_lo: (n_ranks, dim) float64 lower corners of the rank boxes (``-inf`` outside).
        box_hi: (n_ranks, dim) float64 upper corners of the rank boxes (``+inf`` outside).
        bounds_lo: (dim,) float64 lower corner of all particles when the tree was built.
        bounds_hi: (dim,) float64 upper corner of all particles when the tree was built.
    """

    def __init__(self, axis, cut, child, box_lo, box_hi, bounds_lo, bounds_hi):
        self.axis = axis
        self.cut = cut
        self.child = child
        self.box_lo = box_lo
        self.box_hi = box_hi
        self.bounds_lo = bounds_lo
        self.bounds_hi = bounds_hi

    @property
    def n_ranks(self):
        """Number of ranks (leaves)."""
        return self.box_lo.shape[0]

    @property
    def dim(self):
        """Geometric dimension of the positions."""
        return self.box_lo.shape[1]

    def owner_of(self, x):
        """Owner rank of each point.

        Args:
            x: (N, dim) points (any N, including points outside the initial bounds).

        Returns:
            (N,) int64 ranks.
        """
        return rcb_owner(self.axis, self.cut, self.child, _as_points(x, self.dim))

    def ranks_near(self, x, radius, *, exclude=None):
        """Ranks whose box, widened by ``radius``, contains each point.

        Args:
            x: (N, dim) points.
            radius: scalar or (N,) widening of the boxes for each point.
            exclude: optional (N,) int rank to leave out per point (e.g. the point's owner).

        Returns:
            ``(offsets, ranks)`` CSR arrays as in :func:`ranks_near_boxes`.
        """
        x = _as_points(x, self.dim)
        return ranks_near_boxes(self.box_lo, self.box_hi, x, _per_point(radius, len(x)),
                                _per_point_rank(exclude, len(x)))


def rcb_decompose(comm, x, *, weights=None):
    """Build an RCB decomposition of the particles held by all ranks (collective).

    The particles may be distributed in any way when this is called (all on rank 0 is fine);
    :func:`dolfinx_sph.parallel.migrate` then sends each one to its owner.

    Args:
        comm: MPI communicator; the decomposition has ``comm.size`` boxes.
        x: (N, dim) local positions.
        weights: optional (N,) non-negative work per particle (default: 1 each, so the
            decomposition balances counts).

    Returns:
        The :class:`RCBDecomposition`, identical on every rank.

    Raises:
        ValueError: positions are NaN or infinite, weights are negative or not finite, or a
            rank's region would hold no particle (fewer particles than ranks, or particles at
            coincident positions that cannot be split).
    """
    x, _, _ = check_positions(comm, x, "rcb_decompose")
    n, dim = x.shape
    dims = comm.allgather(dim)
    if any(d != dims[0] for d in dims):
        raise ValueError(f"rcb_decompose: position dimension differs between ranks: {dims}")
    if weights is None:
        w = np.ones(n)
    else:
        w = np.ascontiguousarray(weights, dtype=np.float64)
    bad = ranks_where(comm, w.shape != (n,) or not (np.isfinite(w).all() and (w >= 0).all()))
    if bad:
        raise ValueError("rcb_decompose: weights must be (N,) finite and non-negative; not so "
                         f"on rank(s) {bad}")
    n_total = comm.allreduce(n, op=MPI.SUM)
    if n_total < comm.size:
        raise ValueError(f"rcb_decompose: {n_total} particle(s) cannot give each of the "
                         f"{comm.size} ranks a non-empty region")

    builder = _TreeBuilder(comm, dim)
    bounds_lo, bounds_hi = _global_bounds(comm, x)
    box_lo = np.full(dim, -np.inf)
    box_hi = np.full(dim, np.inf)
    builder.split(0, comm.size, x, w, box_lo, box_hi)
    decomposition = builder.finish(bounds_lo, bounds_hi)
    if comm.rank == 0:
        logger.info("rcb_decompose: %d particles over %d ranks", n_total, comm.size)
    return decomposition


class _TreeBuilder:
    """Collects the nodes of the tree while the ranks split it together, depth first."""

    def __init__(self, comm, dim):
        self.comm = comm
        self.axis = []
        self.cut = []
        self.child = []
        self.box_lo = np.empty((comm.size, dim))
        self.box_hi = np.empty((comm.size, dim))

    def split(self, r0, r1, x, w, lo, hi):
        """Split ranks [r0, r1) over the local particles ``x``; return the child code."""
        if r1 - r0 == 1:
            self.box_lo[r0] = lo
            self.box_hi[r0] = hi
            return -r0 - 1
        n_left = (r1 - r0) // 2
        node_lo, node_hi = _global_bounds(self.comm, x)
        axis = int(np.argmax(node_hi - node_lo))
        total = self.comm.allreduce(float(w.sum()), op=MPI.SUM)
        cut = _weighted_cut(self.comm, x[:, axis], w, total * n_left / (r1 - r0),
                            node_lo[axis], node_hi[axis])
        left = x[:, axis] < cut
        counts = np.array([np.count_nonzero(left), np.count_nonzero(~left)], dtype=np.int64)
        self.comm.Allreduce(MPI.IN_PLACE, counts, op=MPI.SUM)
        if counts[0] < n_left or counts[1] < r1 - r0 - n_left:
            raise ValueError(f"rcb_decompose: the {counts.sum()} particles of ranks "
                             f"[{r0}, {r1}) cannot be cut into non-empty regions (coincident "
                             "positions?)")
        node = len(self.axis)
        self.axis.append(axis)
        self.cut.append(cut)
        self.child.append([0, 0])
        hi_left = hi.copy()
        hi_left[axis] = cut
        lo_right = lo.copy()
        lo_right[axis] = cut
        self.child[node][0] = self.split(r0, r0 + n_left, x[left], w[left], lo, hi_left)
        self.child[node][1] = self.split(r0 + n_left, r1, x[~left], w[~left], lo_right, hi)
        return node

    def finish(self, bounds_lo, bounds_hi):
        """The decomposition made of the collected nodes."""
        return RCBDecomposition(
            np.array(self.axis, dtype=np.int64),
            np.array(self.cut, dtype=np.float64),
            np.array(self.child, dtype=np.int64).reshape(-1, 2),
            self.box_lo,
            self.box_hi,
            bounds_lo,
            bounds_hi,
        )


def _global_bounds(comm, x):
    """Bounding box of the positions on all ranks (+inf/-inf where there are none)."""
    lo, hi, _ = point_bounds(x)
    ends = np.concatenate((lo, -hi))
    comm.Allreduce(MPI.IN_PLACE, ends, op=MPI.MIN)
    return ends[: len(lo)], -ends[len(lo) :]


def _weighted_cut(comm, c, w, target, c_min, c_max):
    """Cut coordinate whose left side (``c < cut``) holds the weight closest to ``target``.

    Collective multisection: the interval ``[a, b)`` with ``W(<a) <= target < W(<b)`` shrinks
    by a factor ``_N_PROBES`` each round until it holds at most one particle (or no plane fits
    between its ends); then the whole interval goes to the side that is closer to the target.
    """
    order = np.argsort(c, kind="stable")
    cs = c[order]
    cum_w = np.concatenate(([0.0], np.cumsum(w[order])))
    totals = np.array([cum_w[-1], len(cs)], dtype=np.float64)
    comm.Allreduce(MPI.IN_PLACE, totals, op=MPI.SUM)
    a, w_a, n_a = c_min, 0.0, 0.0
    b, w_b, n_b = np.nextafter(c_max, np.inf), totals[0], totals[1]
    fractions = np.arange(1, _N_PROBES) / _N_PROBES
    for _ in range(_MAX_ROUNDS):
        if n_b - n_a <= 1 or w_a == target or w_b == target:
            break
        probes = a + (b - a) * fractions
        if probes[0] <= a or probes[-1] >= b:
            break
        pos = np.searchsorted(cs, probes, side="left")
        below = np.concatenate((cum_w[pos], pos.astype(np.float64)))
        comm.Allreduce(MPI.IN_PLACE, below, op=MPI.SUM)
        w_below, n_below = below[: _N_PROBES - 1], below[_N_PROBES - 1 :]
        k = int(np.searchsorted(w_below, target, side="right"))
        if k > 0:
            a, w_a, n_a = probes[k - 1], w_below[k - 1], n_below[k - 1]
        if k < _N_PROBES - 1:
            b, w_b, n_b = probes[k], w_below[k], n_below[k]
    plane = b if abs(w_b - target) < abs(w_a - target) else a
    return _gap_middle(comm, cs, plane)


def _gap_middle(comm, cs, plane):
    """Middle of the gap between the largest coordinate below ``plane`` and the next one."""
    pos = int(np.searchsorted(cs, plane, side="left"))
    ends = np.array([cs[pos - 1] if pos > 0 else -np.inf,
                     -cs[pos] if pos < len(cs) else -np.inf])
    comm.Allreduce(MPI.IN_PLACE, ends, op=MPI.MAX)
    below, above = ends[0], -ends[1]
    if not np.isfinite(below) or not np.isfinite(above):
        return plane
    middle = 0.5 * (below + above)
    return middle if middle > below else above


def _as_points(x, dim):
    """``x`` as a C-contiguous (N, dim) float64 array."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != dim:
        raise ValueError(f"points must be an (N, {dim}) array, got shape {x.shape}")
    return x


def _per_point(value, n):
    """A scalar or (n,) value as an (n,) float64 array."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"radius must be a scalar or an ({n},) array, got shape {arr.shape}")
    return np.ascontiguousarray(arr)


def _per_point_rank(value, n):
    """None or an (n,) rank array as an (n,) int64 array (-1: exclude nothing)."""
    if value is None:
        return np.full(n, -1, dtype=np.int64)
    arr = np.ascontiguousarray(value, dtype=np.int64)
    if arr.shape != (n,):
        raise ValueError(f"exclude must be an ({n},) array, got shape {arr.shape}")
    return arr
