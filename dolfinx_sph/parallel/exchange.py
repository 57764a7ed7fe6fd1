"""Sending particle records to other ranks, and values back to their owners.

A :class:`Route` says which local items go to which rank.  Every exchange along a route packs
the selected fields of each item into one byte row (all fields side by side, any dtype and
per-item shape) and moves all rows with a single ``Alltoallv`` on contiguous numpy buffers.
Received items are ordered by source rank, then by the order the source sent them in, so the
result of an exchange does not depend on timing.
"""

import math

import numba
import numpy as np
from mpi4py import MPI

from dolfinx_sph.parallel._collective import check_layout, ranks_where

_INT_MAX = 2**31 - 1


class Route:
    """Which local items are sent to which rank (thin record; see :func:`route_from_csr`).

    Attributes:
        comm: MPI communicator.
        send_index: (n_send,) int64 local item of each sent copy, grouped by destination rank.
        send_counts: (comm.size,) int64 copies sent to each rank.
        recv_counts: (comm.size,) int64 copies received from each rank.
        n_items: number of local items the route was made for.
        max_copies: largest number of copies any rank sends or receives (same on all ranks).
    """

    def __init__(self, comm, send_index, send_counts, recv_counts, n_items, max_copies):
        self.comm = comm
        self.send_index = send_index
        self.send_counts = send_counts
        self.recv_counts = recv_counts
        self.n_items = n_items
        self.max_copies = max_copies

    @property
    def n_recv(self):
        """Number of items this rank receives."""
        return int(self.recv_counts.sum())

    @property
    def recv_source(self):
        """(n_recv,) int64 source rank of each received item."""
        return np.repeat(np.arange(self.comm.size, dtype=np.int64), self.recv_counts)


def route_from_csr(comm, offsets, ranks):
    """Route sending local item ``i`` to each rank of ``ranks[offsets[i]:offsets[i + 1]]``.

    Collective: the ranks exchange their send counts.

    Args:
        comm: MPI communicator.
        offsets: (N + 1,) non-decreasing int offsets, ``offsets[0] == 0``.
        ranks: (offsets[-1],) int destination ranks (a rank may be the sender itself).

    Returns:
        The :class:`Route`.

    Raises:
        ValueError: a destination is outside ``[0, comm.size)`` or the offsets are malformed.
    """
    offsets = np.asarray(offsets, dtype=np.int64)
    ranks = np.asarray(ranks, dtype=np.int64)
    malformed = (
        offsets.ndim != 1
        or len(offsets) == 0
        or offsets[0] != 0
        or bool(np.any(np.diff(offsets) < 0))
        or ranks.shape != (offsets[-1],)
        or bool(np.any((ranks < 0) | (ranks >= comm.size)))
    )
    bad = ranks_where(comm, malformed)
    if bad:
        raise ValueError(f"route: destinations must be ranks in [0, {comm.size}) in valid CSR "
                         f"lists; not so on rank(s) {bad}")
    n_items = len(offsets) - 1
    item = np.repeat(np.arange(n_items, dtype=np.int64), np.diff(offsets))
    order = np.argsort(ranks, kind="stable")
    send_counts = np.bincount(ranks, minlength=comm.size).astype(np.int64)
    recv_counts = np.empty(comm.size, dtype=np.int64)
    comm.Alltoall(send_counts, recv_counts)
    max_copies = comm.allreduce(int(max(send_counts.sum(), recv_counts.sum())), op=MPI.MAX)
    return Route(comm, item[order], send_counts, recv_counts, n_items, max_copies)


def as_csr(dest_ranks, n_items, *, offsets=None):
    """Destinations in CSR form.

    Args:
        dest_ranks: (N,) int array with one destination per item (-1: not sent), or a
            sequence of N sequences of ranks, or (with ``offsets``) the flat CSR rank array.
        n_items: N, the number of local items.
        offsets: optional (N + 1,) CSR offsets into ``dest_ranks``.

    Returns:
        ``(offsets, ranks)`` int64 arrays.

    Raises:
        ValueError: the number of entries is not ``n_items``.
    """
    if offsets is not None:
        offsets = np.asarray(offsets, dtype=np.int64)
        if offsets.shape != (n_items + 1,):
            raise ValueError(
                f"send_to_ranks: {len(offsets)} offsets for {n_items} items (need N + 1)")
        return offsets, np.asarray(dest_ranks, dtype=np.int64)
    if isinstance(dest_ranks, np.ndarray) and dest_ranks.ndim == 1:
        if len(dest_ranks) != n_items:
            raise ValueError(
                f"send_to_ranks: {len(dest_ranks)} destinations for {n_items} items")
        keep = dest_ranks >= 0
        offsets = np.concatenate(([0], np.cumsum(keep))).astype(np.int64)
        return offsets, dest_ranks[keep].astype(np.int64)
    if len(dest_ranks) != n_items:
        raise ValueError(
            f"send_to_ranks: {len(dest_ranks)} destination lists for {n_items} items")
    lengths = np.fromiter((len(d) for d in dest_ranks), dtype=np.int64, count=n_items)
    csr_offsets = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)
    ranks = np.fromiter((r for d in dest_ranks for r in d), dtype=np.int64,
                        count=int(csr_offsets[-1]))
    return csr_offsets, ranks


def send_to_ranks(comm, dest_ranks, fields, *, offsets=None, names=None):
    """Send copies of local items to the listed ranks (collective).

    Migration and ghosts move along routes the same way; the FE/SPH coupling uses this to hand
    virtual particles to every rank they reach, and :func:`return_to_owner` to send per-copy
    results (forces) back along the same route.

    Args:
        comm: MPI communicator.
        dest_ranks: destinations of each item, in any form :func:`as_csr` accepts: one rank
            per item, a list of rank lists, or a flat CSR rank array with ``offsets``.
        fields: dict name -> array with first axis = item (N items on this rank).
        offsets: optional (N + 1,) CSR offsets into ``dest_ranks``.
        names: fields to send (default: all).

    Returns:
        ``(received, route)``: dict name -> array of the received copies (ordered by source
        rank, then source order) and the :class:`Route` for later exchanges.
    """
    names = sorted(fields) if names is None else list(names)
    n_items = _common_length(comm, fields, names, "send_to_ranks")
    malformed = None
    try:
        csr = as_csr(dest_ranks, n_items, offsets=offsets)
    except ValueError as err:
        malformed, csr = str(err), (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64))
    bad = ranks_where(comm, malformed is not None)
    if bad:
        raise ValueError(malformed or f"send_to_ranks: malformed destinations on rank(s) {bad}")
    route = route_from_csr(comm, *csr)
    return forward(route, fields, names), route


def forward(route, fields, names):
    """Send the named fields of the route's items; return the received arrays (collective).

    Args:
        route: the :class:`Route`.
        fields: dict name -> array whose first ``route.n_items`` entries are the local items.
        names: fields to send.

    Returns:
        dict name -> (route.n_recv, ...) array.
    """
    layout = _layout(fields, names)
    send = _pack(fields, layout, route.send_index)
    recv = _alltoallv_rows(route, send, route.send_counts, route.recv_counts)
    return _unpack(recv, layout)


def forward_into(route, fields, names, out, start):
    """Like :func:`forward`, but write the received items into ``out[name][start:]``."""
    layout = _layout(fields, names)
    send = _pack(fields, layout, route.send_index)
    recv = _alltoallv_rows(route, send, route.send_counts, route.recv_counts)
    for name, arr in _unpack(recv, layout).items():
        out[name][start : start + len(arr)] = arr


def return_to_owner(route, values, *, names=None, check=True):
    """Send per-copy values back to the items they were copied from, summed (collective).

    Args:
        route: the :class:`Route` the copies came along (from :func:`send_to_ranks`).
        values: dict name -> (route.n_recv, ...) array, one row per received copy (numeric).
        names: fields to return (default: all).
        check: first verify on every rank that each value has one row per received copy
            (one collective more); per-step returns whose rows the caller made from the
            route's own copies pass False.

    Returns:
        dict name -> (route.n_items, ...) array; items not sent anywhere get zeros.

    Raises:
        ValueError: on every rank (with ``check``), when a value's rows do not match the
            received copies somewhere.
    """
    names = sorted(values) if names is None else list(names)
    if check:
        short = [n for n in names if len(values[n]) != route.n_recv]
        bad = ranks_where(route.comm, bool(short))
        if bad:
            raise ValueError("return_to_owner: values must have one row per received copy; "
                             f"not so on rank(s) {bad}: pass route.n_recv rows")
    layout = _layout(values, names)
    send = _pack(values, layout, np.arange(route.n_recv, dtype=np.int64))
    back = _unpack(_alltoallv_rows(route, send, route.recv_counts, route.send_counts), layout)
    out = {}
    for name, dtype, shape in layout:
        width = math.prod(shape)
        total = np.zeros((route.n_items, width), dtype=dtype)
        _scatter_add(total, route.send_index, back[name].reshape(len(back[name]), width))
        out[name] = total.reshape((route.n_items,) + shape)
    return out


@numba.njit(cache=True)
def _scatter_add(total, index, rows):
    """total[index[k]] += rows[k], in the order of k."""
    for k in range(rows.shape[0]):
        for j in range(rows.shape[1]):
            total[index[k], j] += rows[k, j]


def _common_length(comm, fields, names, where):
    """Common first-axis length of the named local fields, after a cross-rank layout check."""
    lengths = {len(fields[n]) for n in names}
    bad = ranks_where(comm, len(lengths) > 1)
    if bad:
        raise ValueError(f"{where}: fields have different lengths on rank(s) {bad}")
    n_items = lengths.pop() if lengths else 0
    check_layout(comm, {n: fields[n] for n in names}, n_items, where)
    return n_items


def _layout(fields, names):
    """(name, dtype, item_shape) of each named field, in the given order."""
    return [(n, fields[n].dtype, tuple(fields[n].shape[1:])) for n in names]


def _row_bytes(dtype, shape):
    # math.prod: np.prod on a shape tuple costs about 15 us, and this runs per field and call
    return dtype.itemsize * math.prod(shape)


def _pack(fields, layout, index):
    """(len(index), row_bytes) uint8 buffer: the fields of the indexed items side by side."""
    n = len(index)
    widths = [_row_bytes(d, s) for _, d, s in layout]
    buf = np.empty((n, sum(widths)), dtype=np.uint8)
    offset = 0
    for (name, _, _), width in zip(layout, widths):
        if width and n:
            rows = np.ascontiguousarray(fields[name][index]).reshape(n, -1)
            buf[:, offset : offset + width] = rows.view(np.uint8)
        offset += width
    return buf


def _unpack(buf, layout):
    """Inverse of :func:`_pack`: dict name -> (len(buf), *item_shape) arrays (new memory)."""
    n = buf.shape[0]
    out = {}
    offset = 0
    for name, dtype, shape in layout:
        width = _row_bytes(dtype, shape)
        arr = np.empty((n,) + shape, dtype=dtype)
        if width and n:
            arr.reshape(n, -1).view(np.uint8)[:] = buf[:, offset : offset + width]
        out[name] = arr
        offset += width
    return out


def _alltoallv_rows(route, send, send_counts, recv_counts):
    """Exchange rows of a 2-D uint8 buffer: ``send_counts[r]`` rows to rank r, in order."""
    row = send.shape[1]
    recv = np.empty((int(recv_counts.sum()), row), dtype=np.uint8)
    if row == 0:
        return recv
    if route.max_copies * row > _INT_MAX:
        raise OverflowError(f"exchange: {route.max_copies} rows of {row} bytes exceed one "
                            "Alltoallv (2 GiB); exchange fewer fields at a time")
    s_counts = (send_counts * row).astype(np.int32)
    r_counts = (recv_counts * row).astype(np.int32)
    s_displs = np.concatenate(([0], np.cumsum(s_counts)[:-1])).astype(np.int32)
    r_displs = np.concatenate(([0], np.cumsum(r_counts)[:-1])).astype(np.int32)
    route.comm.Alltoallv([send, (s_counts, s_displs), MPI.BYTE],
                         [recv, (r_counts, r_displs), MPI.BYTE])
    return recv
