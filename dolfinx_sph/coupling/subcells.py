"""Equal sub-cells of the reference cell and the P1/Q1 shape functions at their centroids.

A cell split with degree eps has eps^d sub-cells: a tensor split for quadrilaterals and
hexahedra, and for triangles and tetrahedra the Freudenthal (Kuhn) split of the scaled
simplex, whose eps^d sub-simplices all have the same volume. Only the reference centroids
matter here (one virtual particle per sub-cell); they depend on the cell type and eps only,
so they are computed once per eps and cached.
"""

import functools
import itertools

import numpy as np

_TDIM = {"triangle": 2, "quadrilateral": 2, "tetrahedron": 3, "hexahedron": 3}


def is_simplex(cell_name):
    """True for triangles and tetrahedra."""
    return cell_name in ("triangle", "tetrahedron")


def _tensor_centroids(tdim, eps):
    ticks = (np.arange(eps) + 0.5) / eps
    grids = np.meshgrid(*([ticks] * tdim), indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)


def _simplex_centroids(tdim, eps):
    """Centroids of the Kuhn sub-simplices of the reference simplex scaled by eps.

    The reference simplex {xi >= 0, sum xi <= 1} maps to the ordered simplex
    {1 >= y_1 >= ... >= y_d >= 0} by y_k = xi_k + ... + xi_d (unit determinant). The unit
    cubes of the eps-grid split into d! Kuhn simplices (one per axis order); those inside the
    scaled ordered simplex are exactly the ones whose centroid is, and there are eps^d.
    """
    centroids = []
    for base in itertools.product(range(eps), repeat=tdim):
        for order in itertools.permutations(range(tdim)):
            vertex = np.array(base, dtype=np.float64)
            total = vertex.copy()
            for axis in order:
                vertex[axis] += 1.0
                total += vertex
            y = total / (tdim + 1)
            if y[0] < eps and all(y[k] > y[k + 1] for k in range(tdim - 1)) and y[-1] > 0:
                centroids.append(y / eps)
    y = np.array(centroids)
    xi = y.copy()
    xi[:, :-1] -= y[:, 1:]
    return xi


def shape_functions(cell_name, xi):
    """P1/Q1 shape functions N (n, nv) and reference gradients dN (n, nv, tdim) at xi (n, tdim).

    Vertex order is DOLFINx's: simplices (origin, e_1, ..., e_d); quadrilaterals and
    hexahedra have vertex a at the reference point given by the bits of a.
    """
    n, tdim = xi.shape
    if is_simplex(cell_name):
        N = np.concatenate([1.0 - xi.sum(axis=1, keepdims=True), xi], axis=1)
        dN = np.broadcast_to(np.vstack([-np.ones(tdim), np.eye(tdim)]), (n, tdim + 1, tdim))
        return N, np.ascontiguousarray(dN)
    nv = 2**tdim
    N = np.ones((n, nv))
    dN = np.ones((n, nv, tdim))
    for a in range(nv):
        for d in range(tdim):
            bit = (a >> d) & 1
            factor = xi[:, d] if bit else 1.0 - xi[:, d]
            N[:, a] *= factor
            for e in range(tdim):
                dN[:, a, e] *= (1.0 if bit else -1.0) if e == d else factor
    return N, dN


@functools.lru_cache(maxsize=None)
def subcell_table(cell_name, eps):
    """(N, dN) at the centroids of the eps^d sub-cells, read-only arrays (cached per eps)."""
    tdim = _TDIM[cell_name]
    if is_simplex(cell_name):
        xi = _simplex_centroids(tdim, eps)
    else:
        xi = _tensor_centroids(tdim, eps)
    N, dN = shape_functions(cell_name, xi)
    N.setflags(write=False)
    dN.setflags(write=False)
    return N, dN
