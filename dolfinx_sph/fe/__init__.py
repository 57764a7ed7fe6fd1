"""Explicit finite-element solid mechanics on DOLFINx meshes."""

from dolfinx_sph.fe.meshing import tag_boundary_facets
from dolfinx_sph.fe.solid import ExplicitSolid, VelocityBC

__all__ = ["ExplicitSolid", "VelocityBC", "tag_boundary_facets"]
