"""Equal sub-cells of the reference cell and the interpolation weights at their centroids.

A cell split with degree eps has eps^d sub-cells: a tensor split for quadrilaterals and
hexahedra, and for triangles and tetrahedra the Freudenthal (Kuhn) split of the scaled
simplex, whose eps^d sub-simplices all have the same volume. Only the reference centroids
matter here (one virtual particle per sub-cell); they depend on the cell type and eps only,
so they are computed once per eps and cached.

The weights that move a virtual particle with its cell's nodes (and take its reaction back
to them) are the P1 shape functions on simplices and, on quadrilaterals and hexahedra, the
linear part of the Q1 ones (:func:`linear_weights`): the one-point integrated cell carries
only its linear velocity field, and a load with a part in its hourglass modes feeds only
the hourglass control (docs/coupling.md, "Choices": interpolation weights).
"""

import functools
import itertools

import numpy as np

from dolfinx_sph.fe.kernels import vertex_signs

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


def linear_weights(xi):
    """The linear part of the Q1 shape functions at xi (n, tdim) in [0, 1]^tdim, (n, 2^tdim).

    N_a = prod_d (1/2 + s_ad (xi_d - 1/2)) with the signs s_ad = +-1 of vertex a expands
    into 1/nv + (2/nv) sum_d s_ad (xi_d - 1/2) plus products of two or more (xi_d - 1/2),
    which are the hourglass patterns (s_ad s_ae, ...): the weights keep the first two
    terms. They sum to one and reproduce every affine motion of the nodes (the point
    sum_a phi_a x_a and its velocity sum_a phi_a v_a follow it exactly, also in distorted
    cells), and their transpose gives a nodal load orthogonal to the hourglass base
    vectors, so the cell's hourglass control does not take it. They may be negative
    towards the corners (down to 1/nv - tdim/nv), like any linear interpolation.
    """
    nv = 2 ** xi.shape[1]
    return 1.0 / nv + (2.0 / nv) * (xi - 0.5) @ vertex_signs(xi.shape[1]).T


@functools.lru_cache(maxsize=None)
def subcell_table(cell_name, eps):
    """(N, dN) at the centroids of the eps^d sub-cells, read-only arrays (cached per eps):
    N (ns, nv) the interpolation weights (P1 on simplices, :func:`linear_weights` on
    quadrilaterals and hexahedra) and dN (ns, nv, tdim) the P1/Q1 reference gradients
    (the sub-cells' volume shares |det J| use the cell's true geometry)."""
    tdim = _TDIM[cell_name]
    if is_simplex(cell_name):
        xi = _simplex_centroids(tdim, eps)
    else:
        xi = _tensor_centroids(tdim, eps)
    N, dN = shape_functions(cell_name, xi)
    if not is_simplex(cell_name):
        N = linear_weights(xi)
    N.setflags(write=False)
    dN.setflags(write=False)
    return N, dN
