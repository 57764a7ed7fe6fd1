"""MPI layer for particles: RCB decomposition, migration, ghosts, load balance, exchange.

Everything works on plain dicts ``name -> numpy array`` (first axis = particle, owned
particles first, ghosts after ``n_owned``), so it does not depend on the SPH solver's classes.
The distributed SPH step is :class:`dolfinx_sph.parallel.sph_step.DistributedSPH` (not
imported here, so the layer itself does not import the SPH solver).  See ``docs/parallel.md``.
"""

from dolfinx_sph.parallel.distributed import DistributedParticles
from dolfinx_sph.parallel.exchange import Route, return_to_owner, route_from_csr, send_to_ranks
from dolfinx_sph.parallel.ghosts import (GhostPlan, attach_ghosts, ghost_exchange,
                                         owned_bounding_boxes, send_to_boxes, update_ghosts)
from dolfinx_sph.parallel.migration import load_imbalance, migrate, needs_rebalance
from dolfinx_sph.parallel.rcb import (RCBDecomposition, ranks_near_boxes, rcb_decompose,
                                      rcb_owner)

__all__ = [
    "DistributedParticles",
    "GhostPlan",
    "RCBDecomposition",
    "Route",
    "attach_ghosts",
    "ghost_exchange",
    "load_imbalance",
    "migrate",
    "needs_rebalance",
    "owned_bounding_boxes",
    "ranks_near_boxes",
    "rcb_decompose",
    "rcb_owner",
    "return_to_owner",
    "route_from_csr",
    "send_to_boxes",
    "send_to_ranks",
]
