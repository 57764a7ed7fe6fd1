"""dolfinx_sph: explicit impact and explosive dynamics with DOLFINx finite elements and SPH.

The finite-element region is a DOLFINx mesh with explicit, lumped-mass solid mechanics
(:class:`ExplicitSolid`); material points of every kind share one constitutive library
(:mod:`dolfinx_sph.materials`); :class:`Simulation` drives the common time step.
:mod:`dolfinx_sph.detonation` holds the programmed burn of explosives.
"""

import logging

from mpi4py import MPI

from dolfinx_sph._threads import share_cores
from dolfinx_sph.fe import ExplicitSolid, tag_boundary_facets
from dolfinx_sph.simulation import Simulation

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())
share_cores(MPI.COMM_WORLD)

__all__ = ["ExplicitSolid", "Simulation", "tag_boundary_facets", "__version__"]
