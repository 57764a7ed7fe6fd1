"""Migration (particles to the rank whose box holds them) and the load-balance test."""

import logging

import numpy as np
from mpi4py import MPI

from dolfinx_sph.parallel._collective import check_layout, check_positions
from dolfinx_sph.parallel.exchange import forward, route_from_csr

logger = logging.getLogger(__name__)


def migrate(comm, decomposition, fields, *, n_owned=None, position="x"):
    """Send every owned particle to the rank whose box contains it (collective).

    Particles that stay keep their order and come first, followed by the arrivals ordered by
    source rank; ghosts (entries after ``n_owned``) are dropped.

    Args:
        comm: MPI communicator.
        decomposition: the :class:`~dolfinx_sph.parallel.rcb.RCBDecomposition`.
        fields: dict name -> array, owned particles first.
        n_owned: number of owned particles (default: all of ``fields[position]``).
        position: name of the (N, dim) position field.

    Returns:
        New dict name -> array of the particles this rank now owns.

    Raises:
        ValueError: positions are NaN or infinite, or the fields differ between ranks.
    """
    n_owned = len(fields[position]) if n_owned is None else int(n_owned)
    x, _, _ = check_positions(comm, fields[position][:n_owned], "migrate")
    names = sorted(fields)
    check_layout(comm, fields, n_owned, "migrate")
    owner = decomposition.owner_of(x)
    stay = owner == comm.rank
    leave = np.flatnonzero(~stay)
    offsets = np.zeros(n_owned + 1, dtype=np.int64)
    offsets[leave + 1] = 1
    route = route_from_csr(comm, np.cumsum(offsets), owner[leave])
    arrived = forward(route, fields, names)
    moved = comm.allreduce(len(leave), op=MPI.SUM)
    if comm.rank == 0 and moved:
        logger.debug("migrate: %d particle(s) changed rank", moved)
    return {name: np.concatenate((fields[name][:n_owned][stay], arrived[name]))
            for name in names}


def load_imbalance(comm, load):
    """Largest local load over the mean load (collective).

    Args:
        comm: MPI communicator.
        load: local work, e.g. the number of owned particles.

    Returns:
        ``max / mean`` over the ranks (1.0 is perfect balance; 1.0 as well when all are zero).
    """
    loads = np.empty(comm.size)
    comm.Allgather(np.array([float(load)]), loads)
    mean = loads.sum() / comm.size
    return float(loads.max() / mean) if mean > 0 else 1.0


def needs_rebalance(comm, n_owned, *, threshold=1.2):
    """Whether the load has drifted past ``threshold`` (collective; same answer on all ranks).

    Args:
        comm: MPI communicator.
        n_owned: local load (owned particle count, or any work measure).
        threshold: largest acceptable ``max / mean`` load, at least 1.

    Returns:
        True when :func:`load_imbalance` exceeds ``threshold``.

    Raises:
        ValueError: ``threshold`` is below 1 or not finite.
    """
    if not (np.isfinite(threshold) and threshold >= 1.0):
        raise ValueError(
            f"needs_rebalance: threshold must be a finite number >= 1, got {threshold}")
    return load_imbalance(comm, n_owned) > threshold
