"""FE-SPH coupling: matching-degree virtual particles, baselines and FE-FE contact.

See docs/coupling.md for the method, the choices made and the measured figures.
"""

from dolfinx_sph.coupling.matching import (MatchingDegreeCoupling, PlainHybridCoupling,
                                           count_inside, inside_cells)
from dolfinx_sph.coupling.slave import FacetContact, MasterSlaveCoupling, PenaltyFacetContact
from dolfinx_sph.coupling.surface import CouplingSurface

__all__ = ["CouplingSurface", "FacetContact", "MasterSlaveCoupling", "MatchingDegreeCoupling",
           "PenaltyFacetContact",
           "PlainHybridCoupling", "count_inside", "inside_cells"]
