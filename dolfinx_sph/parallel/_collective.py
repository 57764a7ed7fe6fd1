"""Small collective helpers: agreed errors and input checks that every rank takes part in.

An error found on one rank must be raised on every rank, otherwise the others wait forever in
the next collective call.  The helpers here reduce a local verdict first and raise the same
one-line ``ValueError`` everywhere.
"""

import numba
import numpy as np
from mpi4py import MPI


def ranks_where(comm, flag):
    """Ranks on which ``flag`` is true (collective).

    Args:
        comm: MPI communicator.
        flag: local boolean.

    Returns:
        Sorted list of the ranks whose ``flag`` was true; the same list on every rank.
    """
    flags = np.zeros(comm.size, dtype=np.int32)
    comm.Allgather(np.array([1 if flag else 0], dtype=np.int32), flags)
    return [int(r) for r in np.flatnonzero(flags)]


@numba.njit(cache=True)
def point_bounds(x):
    """Bounding box of the finite rows of ``x`` and the number of rows with a NaN or inf.

    Args:
        x: (N, dim) float64 points.

    Returns:
        ``(lo, hi, n_bad)``; ``lo = +inf`` and ``hi = -inf`` when no row is finite.
    """
    n, dim = x.shape
    lo = np.full(dim, np.inf)
    hi = np.full(dim, -np.inf)
    n_bad = 0
    for i in range(n):
        finite = True
        for a in range(dim):
            if not np.isfinite(x[i, a]):
                finite = False
        if not finite:
            n_bad += 1
            continue
        for a in range(dim):
            lo[a] = min(lo[a], x[i, a])
            hi[a] = max(hi[a], x[i, a])
    return lo, hi, n_bad


def check_positions(comm, x, where):
    """Raise the same ``ValueError`` on every rank if any rank holds a non-finite position.

    Args:
        comm: MPI communicator.
        x: (N, dim) local positions.
        where: name of the calling function, used as the message prefix.

    Returns:
        ``(x, lo, hi)``: the positions as a C-contiguous float64 array and their local
        bounding box (``+inf``/``-inf`` when there are none).

    Raises:
        ValueError: some position is NaN or infinite, or ``x`` is not two-dimensional.
    """
    x = np.asarray(x)
    bad_shape = ranks_where(comm, x.ndim != 2)
    if bad_shape:
        raise ValueError(
            f"{where}: positions must be an (N, dim) array; not so on rank(s) {bad_shape}")
    x = np.ascontiguousarray(x, dtype=np.float64)
    lo, hi, n_bad = point_bounds(x)
    total = comm.allreduce(n_bad, op=MPI.SUM)
    if total:
        ranks = ranks_where(comm, n_bad > 0)
        raise ValueError(
            f"{where}: {total} particle position(s) are NaN or infinite, on rank(s) {ranks}")
    return x, lo, hi


def check_layout(comm, fields, n, where):
    """Check that every rank holds the same field names, dtypes and per-particle shapes.

    Args:
        comm: MPI communicator.
        fields: dict name -> array whose first axis has at least ``n`` entries.
        n: number of leading entries that take part.
        where: name of the calling function, used as the message prefix.

    Raises:
        ValueError: an array is shorter than ``n``, or the layouts differ between ranks.
    """
    short = sorted(name for name, a in fields.items() if np.ndim(a) == 0 or len(a) < n)
    bad = ranks_where(comm, bool(short))
    if bad:
        detail = f" (here: {short})" if short else ""
        raise ValueError(
            f"{where}: field arrays shorter than the particle count on rank(s) {bad}{detail}")
    layout = sorted((name, np.dtype(a.dtype).str, a.shape[1:]) for name, a in fields.items())
    layouts = comm.allgather(layout)
    differing = [r for r, other in enumerate(layouts) if other != layouts[0]]
    if differing:
        raise ValueError(f"{where}: field names, dtypes or shapes differ from rank 0's on "
                         f"rank(s) {differing}")
