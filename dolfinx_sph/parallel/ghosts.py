"""Ghost particles: copies of other ranks' particles within one kernel support of a rank.

A rank's region for ghosts is the bounding box of the particles it owns (gathered from all
ranks when the plan is made).  An owned particle ``i`` is sent to every other rank whose box
is within ``radius[i]`` of it.  That is enough for the rank to see all neighbours: if owned
particle ``j`` of rank B is within ``radius[i]`` of ``i``, then so is B's box.  With a
symmetric pair support ``s(i, j)`` the radius must bound it for all partners, e.g.
``2 * h_max`` for ``s = 2 * max(h_i, h_j)`` or ``s = h_i + h_j``.

A :class:`GhostPlan` is made once per neighbour-list rebuild; :func:`attach_ghosts` appends
the ghosts to all fields, and :func:`update_ghosts` re-sends chosen fields along the same plan
(for example velocity, density and stress after a kick) without any new search.
"""

import numpy as np
from dolfinx_sph.parallel._collective import check_layout, check_positions, ranks_where
from dolfinx_sph.parallel.exchange import forward, forward_into, route_from_csr, send_to_ranks
from dolfinx_sph.parallel.rcb import _per_point, ranks_near_boxes


class GhostPlan:
    """Which owned particles are ghosts where, and where the received ghosts go (thin record).

    Attributes:
        route: the :class:`~dolfinx_sph.parallel.exchange.Route` of the owned particles.
        n_owned: number of owned particles on this rank (ghost slots start here).
        n_ghost: number of ghosts this rank receives.
    """

    def __init__(self, route, n_owned):
        self.route = route
        self.n_owned = n_owned
        self.n_ghost = route.n_recv

    @property
    def n_total(self):
        """Owned plus ghost particles on this rank."""
        return self.n_owned + self.n_ghost

    @property
    def ghost_source(self):
        """(n_ghost,) int64 owner rank of each ghost."""
        return self.route.recv_source


def owned_bounding_boxes(comm, x):
    """Bounding box of each rank's positions (collective).

    Args:
        comm: MPI communicator.
        x: (N, dim) local positions.

    Returns:
        ``(lo, hi)``: (comm.size, dim) float64 corners; a rank without particles has
        ``lo = +inf`` and ``hi = -inf``.

    Raises:
        ValueError: some position is NaN or infinite.
    """
    _, lo, hi = check_positions(comm, x, "owned_bounding_boxes")
    return _gather_boxes(comm, lo, hi)


def _gather_boxes(comm, lo, hi):
    """(comm.size, dim) lower and upper corners from each rank's local corners."""
    dim = len(lo)
    boxes = np.empty((comm.size, 2 * dim))
    comm.Allgather(np.concatenate((lo, hi)), boxes)
    return np.ascontiguousarray(boxes[:, :dim]), np.ascontiguousarray(boxes[:, dim:])


def send_to_boxes(comm, fields, radius, box_lo, box_hi, *, position="x", names=None,
                  check=True):
    """Send each local item to every rank whose box lies within ``radius`` of it (collective).

    The rank itself is among the destinations when its own box is near; items near no box
    are not sent.  The FE/SPH coupling hands its virtual particles on this way (boxes of the
    owned particles, radius = the pair support), and :func:`return_to_owner` brings per-copy
    results back along the returned route.

    Args:
        comm: MPI communicator.
        fields: dict name -> array with first axis = local item; ``fields[position]`` is
            the (N, dim) position of each item.
        radius: scalar or (N,) reach of each item.
        box_lo, box_hi: (comm.size, dim) box corners of every rank (e.g. from
            :func:`owned_bounding_boxes`; an empty box, lo > hi, is never reached).
        position: name of the position field.
        names: fields to send (default: all).
        check: validate the radius and the fields' layout across ranks first (3
            collectives more); per-step traffic whose layout is fixed by the caller passes
            False: then it is one route (``Alltoall``) and one ``Alltoallv``.

    Returns:
        ``(received, route)`` as :func:`~dolfinx_sph.parallel.exchange.send_to_ranks`.

    Raises:
        ValueError: on every rank, when a radius is negative, not finite or of the wrong
            length somewhere.
    """
    x = np.ascontiguousarray(fields[position], dtype=np.float64)
    if check:
        malformed = None
        try:
            r = _per_point(radius, len(x))
        except ValueError as err:
            malformed, r = f"send_to_boxes: {err}", np.zeros(len(x))
        if malformed is None and not (np.isfinite(r).all() and (r >= 0).all()):
            malformed = "send_to_boxes: radius must be finite and non-negative"
        bad = ranks_where(comm, malformed is not None)
        if bad:
            raise ValueError(malformed or f"send_to_boxes: bad radius on rank(s) {bad}")
    else:
        r = _per_point(radius, len(x))
    lo = np.ascontiguousarray(box_lo, dtype=np.float64)
    hi = np.ascontiguousarray(box_hi, dtype=np.float64)
    offsets, ranks = ranks_near_boxes(lo, hi, x, r, np.full(len(x), -1, dtype=np.int64))
    if check:
        return send_to_ranks(comm, ranks, fields, offsets=offsets, names=names)
    names = sorted(fields) if names is None else list(names)
    route = route_from_csr(comm, offsets, ranks)
    return forward(route, fields, names), route


def ghost_exchange(comm, fields, radius, *, n_owned=None, position="x"):
    """Plan the ghost exchange of the owned particles (collective).

    Args:
        comm: MPI communicator.
        fields: dict name -> array, owned particles first; only ``fields[position]`` is read.
        radius: scalar or (n_owned,) reach of each owned particle (one kernel support).
        n_owned: number of owned particles (default: all of ``fields[position]``).
        position: name of the (N, dim) position field.

    Returns:
        The :class:`GhostPlan`; no field data has moved yet (see :func:`attach_ghosts`).

    Raises:
        ValueError: positions are NaN or infinite, or a radius is negative or not finite.
    """
    x = fields[position]
    n_owned = len(x) if n_owned is None else int(n_owned)
    x, lo, hi = check_positions(comm, x[:n_owned], "ghost_exchange")
    malformed = None
    try:
        r = _per_point(radius, n_owned)
    except ValueError as err:
        malformed, r = f"ghost_exchange: {err}", np.zeros(n_owned)
    if malformed is None and not (np.isfinite(r).all() and (r >= 0).all()):
        malformed = "ghost_exchange: radius must be finite and non-negative"
    bad = ranks_where(comm, malformed is not None)
    if bad:
        raise ValueError(malformed or f"ghost_exchange: bad radius on rank(s) {bad}")
    lo, hi = _gather_boxes(comm, lo, hi)
    offsets, ranks = ranks_near_boxes(lo, hi, x, r, np.full(n_owned, comm.rank, dtype=np.int64))
    return GhostPlan(route_from_csr(comm, offsets, ranks), n_owned)


def attach_ghosts(plan, fields):
    """All fields with the ghosts appended after the owned particles (collective).

    Args:
        plan: the :class:`GhostPlan`.
        fields: dict name -> array whose first ``plan.n_owned`` entries are the owned
            particles (anything after them, e.g. old ghosts, is dropped).

    Returns:
        New dict name -> (plan.n_total, ...) array.
    """
    names = sorted(fields)
    check_layout(plan.route.comm, fields, plan.n_owned, "attach_ghosts")
    ghosts = forward(plan.route, fields, names)
    return {name: np.concatenate((fields[name][: plan.n_owned], ghosts[name]))
            for name in names}


def update_ghosts(plan, fields, names):
    """Overwrite the ghost entries of the named fields with their owners' values (collective).

    One ``Alltoallv`` for all the named fields together; the plan is reused as it is.

    Args:
        plan: the :class:`GhostPlan` the ghosts were attached with.
        fields: dict name -> (plan.n_total, ...) array; changed in place.
        names: fields to refresh, the same on every rank.
    """
    names = list(names)
    forward_into(plan.route, fields, names, fields, plan.n_owned)
