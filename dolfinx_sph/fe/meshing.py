"""Small mesh utilities: boundary facet tags from geometric markers."""

import numpy as np

import dolfinx.mesh


def tag_boundary_facets(mesh, markers):
    """Facet meshtags of exterior facets selected by geometric markers.

    Args:
        mesh: DOLFINx mesh.
        markers: Mapping tag value -> callable x (3, N) -> bool (N,), evaluated at facet
            vertices (a facet is tagged when all its vertices satisfy the marker). Later
            entries win where markers overlap.

    Returns:
        Facet meshtags (dimension tdim - 1).
    """
    fdim = mesh.topology.dim - 1
    mesh.topology.create_connectivity(fdim, mesh.topology.dim)
    indices, values = [], []
    for tag, marker in markers.items():
        facets = dolfinx.mesh.locate_entities_boundary(mesh, fdim, marker)
        indices.append(facets)
        values.append(np.full(len(facets), tag, dtype=np.int32))
    indices = np.concatenate(indices) if indices else np.zeros(0, dtype=np.int32)
    values = np.concatenate(values) if values else np.zeros(0, dtype=np.int32)
    # Keep the last marker's tag for facets matched twice.
    order = np.argsort(indices, kind="stable")
    indices, values = indices[order], values[order]
    last = np.r_[indices[1:] != indices[:-1], True] if len(indices) else np.zeros(0, bool)
    return dolfinx.mesh.meshtags(mesh, fdim, indices[last].astype(np.int32), values[last])
