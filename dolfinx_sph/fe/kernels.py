"""numba kernels of the explicit FE solid on plain arrays (one quadrature point per cell).

All kernels take the nodal coordinates ``x`` (num_nodes, gdim), the cell-to-node table
``cells`` (num_cells, nodes_per_cell) and the reference shape-function gradients at the cell
centre ``dN`` (nodes_per_cell, tdim). Only simplices (P1) and tensor-product cells (Q1) are
supported; their reference vertex order is DOLFINx's (lexicographic for quads/hexes).
"""

import numba
import numpy as np


def reference_gradients(cell_name):
    """Shape-function gradients at the reference cell's centre, shape (num_vertices, tdim).

    Args:
        cell_name: "triangle", "quadrilateral", "tetrahedron" or "hexahedron".
    """
    if cell_name == "triangle":
        return np.array([[-1.0, -1.0], [1.0, 0.0], [0.0, 1.0]])
    if cell_name == "tetrahedron":
        return np.array([[-1.0, -1.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    if cell_name in ("quadrilateral", "hexahedron"):
        tdim = 2 if cell_name == "quadrilateral" else 3
        # Vertex a has reference coordinates given by the bits of a (DOLFINx ordering);
        # at the centre dN_a/dxi_d = (2 bit_d - 1) / 2^(tdim-1).
        grads = np.empty((2**tdim, tdim))
        for a in range(2**tdim):
            for d in range(tdim):
                grads[a, d] = (2.0 * ((a >> d) & 1) - 1.0) / 2.0 ** (tdim - 1)
        return grads
    raise ValueError(f"cell type '{cell_name}' is not supported: use triangles, quadrilaterals, "
                     "tetrahedra or hexahedra")


def reference_volume(cell_name):
    """Volume of the reference cell (the one-point quadrature weight)."""
    return {"triangle": 0.5, "tetrahedron": 1.0 / 6.0,
            "quadrilateral": 1.0, "hexahedron": 1.0}[cell_name]


def hourglass_base_vectors(cell_name):
    """Flanagan-Belytschko hourglass base vectors, shape (num_modes, num_vertices).

    The modes are the products of two or more of the +-1 reference coordinates at the
    vertices: one mode for a quadrilateral, four for a hexahedron. Simplices have none.
    """
    if cell_name == "quadrilateral":
        tdim = 2
    elif cell_name == "hexahedron":
        tdim = 3
    else:
        return np.zeros((0, 0))
    signs = np.array([[2.0 * ((a >> d) & 1) - 1.0 for d in range(tdim)] for a in range(2**tdim)])
    if tdim == 2:
        return (signs[:, 0] * signs[:, 1])[None, :].copy()
    return np.array([signs[:, 0] * signs[:, 1], signs[:, 1] * signs[:, 2],
                     signs[:, 0] * signs[:, 2], signs[:, 0] * signs[:, 1] * signs[:, 2]])


@numba.njit(cache=True, inline="always")
def _jacobian_inverse(x, nodes, dN, Jinv):
    """Fill Jinv with the inverse Jacobian at the centre; return det J."""
    gdim = dN.shape[1]
    J = np.zeros((3, 3))
    for a in range(nodes.shape[0]):
        for i in range(gdim):
            xi = x[nodes[a], i]
            for k in range(gdim):
                J[i, k] += xi * dN[a, k]
    if gdim == 2:
        det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
        inv = 1.0 / det
        Jinv[0, 0] = J[1, 1] * inv
        Jinv[0, 1] = -J[0, 1] * inv
        Jinv[1, 0] = -J[1, 0] * inv
        Jinv[1, 1] = J[0, 0] * inv
        return det
    c00 = J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1]
    c01 = J[1, 2] * J[2, 0] - J[1, 0] * J[2, 2]
    c02 = J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]
    det = J[0, 0] * c00 + J[0, 1] * c01 + J[0, 2] * c02
    inv = 1.0 / det
    Jinv[0, 0] = c00 * inv
    Jinv[1, 0] = c01 * inv
    Jinv[2, 0] = c02 * inv
    Jinv[0, 1] = (J[0, 2] * J[2, 1] - J[0, 1] * J[2, 2]) * inv
    Jinv[1, 1] = (J[0, 0] * J[2, 2] - J[0, 2] * J[2, 0]) * inv
    Jinv[2, 1] = (J[0, 1] * J[2, 0] - J[0, 0] * J[2, 1]) * inv
    Jinv[0, 2] = (J[0, 1] * J[1, 2] - J[0, 2] * J[1, 1]) * inv
    Jinv[1, 2] = (J[0, 2] * J[1, 0] - J[0, 0] * J[1, 2]) * inv
    Jinv[2, 2] = (J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]) * inv
    return det


@numba.njit(cache=True, inline="always")
def _spatial_gradients(dN, Jinv, b):
    """b[a, i] = dN_a/dx_i = sum_k dN_a/dxi_k Jinv[k, i]."""
    gdim = dN.shape[1]
    for a in range(dN.shape[0]):
        for i in range(gdim):
            s = 0.0
            for k in range(gdim):
                s += dN[a, k] * Jinv[k, i]
            b[a, i] = s


@numba.njit(cache=True)
def signed_volumes(x, cells, dN, weight):
    """One-point (centre) volume of every cell, signed by the orientation of its vertices."""
    out = np.empty(cells.shape[0])
    Jinv = np.zeros((3, 3))
    for c in range(cells.shape[0]):
        out[c] = weight * _jacobian_inverse(x, cells[c], dN, Jinv)
    return out


@numba.njit(cache=True)
def corner_jacobian_signs_agree(x, cells):
    """For quads/hexes: True per cell where det J has one sign at every vertex.

    A bilinear/trilinear cell whose corner Jacobians change sign is inverted or folded.
    """
    nv = cells.shape[1]
    tdim = 2 if nv == 4 else 3
    ok = np.ones(cells.shape[0], dtype=np.bool_)
    J = np.zeros((3, 3))
    for c in range(cells.shape[0]):
        sign = 0.0
        for a in range(nv):
            # Edges from vertex a along each reference direction (flip when a has the bit).
            for k in range(tdim):
                nb = a ^ (1 << k)
                s = 1.0 if (a >> k) & 1 == 0 else -1.0
                for i in range(tdim):
                    J[i, k] = s * (x[cells[c, nb], i] - x[cells[c, a], i])
            if tdim == 2:
                det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
            else:
                det = (J[0, 0] * (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])
                       - J[0, 1] * (J[1, 0] * J[2, 2] - J[1, 2] * J[2, 0])
                       + J[0, 2] * (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]))
            if det == 0.0 or (sign != 0.0 and det * sign < 0.0):
                ok[c] = False
            sign = det
    return ok


@numba.njit(cache=True, parallel=True)
def velocity_gradient(x_mid, x_new, v, cells, dN, weight, L, volume):
    """Velocity gradient at the mid-step geometry and the cell volume at the new geometry.

    Args:
        x_mid: Nodal coordinates at t_{n+1/2}.
        x_new: Nodal coordinates at t_{n+1}.
        v: Nodal velocities at t_{n+1/2}, shape (num_nodes, gdim).
        cells: Cell-to-node table.
        dN: Reference gradients at the centre.
        weight: Reference cell volume.
        L: Output (num_cells, 3, 3); rows/columns beyond gdim stay zero (plane strain).
        volume: Output signed volume at x_new.
    """
    gdim = dN.shape[1]
    nv = cells.shape[1]
    for c in numba.prange(cells.shape[0]):
        Jinv = np.zeros((3, 3))
        b = np.empty((nv, gdim))
        nodes = cells[c]
        _jacobian_inverse(x_mid, nodes, dN, Jinv)
        _spatial_gradients(dN, Jinv, b)
        for i in range(3):
            for j in range(3):
                L[c, i, j] = 0.0
        for a in range(nv):
            for i in range(gdim):
                va = v[nodes[a], i]
                for j in range(gdim):
                    L[c, i, j] += va * b[a, j]
        volume[c] = weight * _jacobian_inverse(x_new, nodes, dN, Jinv)


@numba.njit(cache=True)
def internal_force(x, cells, dN, weight, sigma, f):
    """Add f_int[a, i] = V sum_j sigma_ij dN_a/dx_j of every cell to the nodal array f.

    Args:
        x: Nodal coordinates of the current geometry.
        cells: Cell-to-node table.
        dN: Reference gradients at the centre.
        weight: Reference cell volume.
        sigma: Cauchy stress per cell (num_cells, 3, 3), bulk viscosity included.
        f: Nodal force (num_nodes, gdim), added to.
    """
    gdim = dN.shape[1]
    nv = cells.shape[1]
    Jinv = np.zeros((3, 3))
    b = np.empty((nv, gdim))
    for c in range(cells.shape[0]):
        nodes = cells[c]
        vol = abs(weight * _jacobian_inverse(x, nodes, dN, Jinv))
        _spatial_gradients(dN, Jinv, b)
        for a in range(nv):
            for i in range(gdim):
                s = 0.0
                for j in range(gdim):
                    s += sigma[c, i, j] * b[a, j]
                f[nodes[a], i] += vol * s


@numba.njit(cache=True)
def hourglass_force(x, v, cells, dN, base, coefficient, f):
    """Flanagan-Belytschko viscous hourglass control; adds to f and returns its power.

    The hourglass shape vectors gamma = h - (h . x_j) b_j are orthogonal to every linear
    velocity field, so rigid motion and uniform strain feel no hourglass force.

    Args:
        x: Nodal coordinates.
        v: Nodal velocities.
        cells: Cell-to-node table.
        dN: Reference gradients at the centre.
        base: Hourglass base vectors (num_modes, nodes_per_cell).
        coefficient: Per-cell viscous coefficient, force per hourglass velocity (kg/s).
        f: Nodal internal-force array (num_nodes, gdim), added to with the same sign
            convention as the stress divergence (acceleration = (f_ext - f) / m).

    Returns:
        Power of the hourglass forces acting on the nodes (<= 0, dissipated).
    """
    gdim = dN.shape[1]
    nv = cells.shape[1]
    nmode = base.shape[0]
    Jinv = np.zeros((3, 3))
    b = np.empty((nv, gdim))
    gamma = np.empty(nv)
    power = 0.0
    for c in range(cells.shape[0]):
        nodes = cells[c]
        _jacobian_inverse(x, nodes, dN, Jinv)
        _spatial_gradients(dN, Jinv, b)
        for m in range(nmode):
            hx = np.zeros(3)
            for a in range(nv):
                for j in range(gdim):
                    hx[j] += base[m, a] * x[nodes[a], j]
            for a in range(nv):
                g = base[m, a]
                for j in range(gdim):
                    g -= hx[j] * b[a, j]
                gamma[a] = g
            for i in range(gdim):
                q = 0.0
                for a in range(nv):
                    q += gamma[a] * v[nodes[a], i]
                for a in range(nv):
                    fa = coefficient[c] * q * gamma[a]
                    f[nodes[a], i] += fa
                    power -= fa * v[nodes[a], i]
    return power


@numba.njit(cache=True)
def critical_lengths(x, cells, dN):
    """Element-eigenvalue length per cell: dt_crit = length / c for lumped-mass P1/Q1.

    For a one-point cell with lumped nodal masses rho V / n the largest eigenvalue is bounded
    by c^2 n sum_a |grad N_a|^2, so the length 2 / sqrt(n sum_a |grad N_a|^2) gives a stable
    step for every shape (exact for a 1-D element, a / sqrt(2) for a square, a / sqrt(3) for
    a cube).
    """
    gdim = dN.shape[1]
    nv = cells.shape[1]
    Jinv = np.zeros((3, 3))
    b = np.empty((nv, gdim))
    out = np.empty(cells.shape[0])
    for c in range(cells.shape[0]):
        _jacobian_inverse(x, cells[c], dN, Jinv)
        _spatial_gradients(dN, Jinv, b)
        s = 0.0
        for a in range(nv):
            for i in range(gdim):
                s += b[a, i] * b[a, i]
        out[c] = 2.0 / np.sqrt(nv * s)
    return out
