"""numba kernels of the explicit FE solid on plain arrays (one quadrature point per cell).

Cell kernels take the nodal coordinates ``x`` (num_nodes, gdim) and the cell-to-node table
``cells`` (num_cells, nodes_per_cell). They are built per cell type by :func:`cell_kernels`
with the dimension, the vertex count, the reference gradients and the hourglass vectors as
compile-time constants, so that the small loops unroll and the zero entries of the reference
gradients fold away (about three times faster than one generic kernel). Only simplices (P1)
and tensor-product cells (Q1) are supported; their reference vertex order is DOLFINx's
(lexicographic for quads/hexes).
"""

import functools
import types

import numba
import numpy as np

from dolfinx_sph._jit import specialisation
from dolfinx_sph.materials import (eos_pressure_sound_speed, longitudinal_wave_speed,
                                   update_point)
from dolfinx_sph.materials.layout import FAILURE_NONE, KIND_FAILURE, P_G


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


def vertex_signs(tdim):
    """(2^tdim, tdim): the +-1 reference coordinates of the vertices of a quadrilateral or
    hexahedron in DOLFINx's order (vertex a at the reference point given by the bits of a)."""
    return np.array([[2.0 * ((a >> d) & 1) - 1.0 for d in range(tdim)]
                     for a in range(2**tdim)])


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
    signs = vertex_signs(tdim)
    if tdim == 2:
        return (signs[:, 0] * signs[:, 1])[None, :].copy()
    return np.array([signs[:, 0] * signs[:, 1], signs[:, 1] * signs[:, 2],
                     signs[:, 0] * signs[:, 2], signs[:, 0] * signs[:, 1] * signs[:, 2]])


@numba.njit(cache=True)
def determinant(J, dim):
    """Determinant of the leading dim x dim block of J (dim 2 or 3)."""
    if dim == 2:
        return J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
    return (J[0, 0] * (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])
            - J[0, 1] * (J[1, 0] * J[2, 2] - J[1, 2] * J[2, 0])
            + J[0, 2] * (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]))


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
            det = determinant(J, tdim)
            if det == 0.0 or (sign != 0.0 and det * sign < 0.0):
                ok[c] = False
            sign = det
    return ok


@numba.njit(cache=True)
def stable_step(length, c_long, trace, bulk_quad, bulk_lin):
    """Stable step of a cell with bulk viscosity: l / (Q + sqrt(Q^2 + c^2)),
    Q = C_l c + C_q l max(-tr D, 0) (the damped element-eigenvalue bound)."""
    damp = bulk_lin * c_long + bulk_quad * length * max(-trace, 0.0)
    return length / (damp + np.sqrt(damp * damp + c_long * c_long))


@functools.lru_cache(maxsize=None)
def cell_kernels(cell_name):
    """The njit cell kernels of one cell type, compiled on first use.

    Returns:
        A namespace with ``signed_volumes``, ``stable_time_step``,
        ``hourglass_coefficients``, ``internal_force`` and ``cell_pass`` (see their
        docstrings).
    """
    kernel = specialisation(cell_name)
    DN = reference_gradients(cell_name)
    WEIGHT = reference_volume(cell_name)
    BASE = hourglass_base_vectors(cell_name)
    GDIM = DN.shape[1]
    NV = DN.shape[0]
    NMODE = BASE.shape[0] if BASE.size else 0
    EXPONENT = (GDIM - 1.0) / GDIM
    HOURGLASS_SCALE = 1.0 / 2.0 ** (GDIM - 1)

    @kernel
    def jacobian(x, nodes, J, Jinv):
        """Fill J and its inverse Jinv at the cell centre; return det J."""
        for i in range(GDIM):
            for k in range(GDIM):
                J[i, k] = 0.0
        for a in range(NV):
            for i in range(GDIM):
                xi = x[nodes[a], i]
                for k in range(GDIM):
                    J[i, k] += xi * DN[a, k]
        if GDIM == 2:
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

    @kernel
    def gradients(Jinv, b):
        """b[a, i] = dN_a/dx_i = sum_k dN_a/dxi_k Jinv[k, i]."""
        for a in range(NV):
            for i in range(GDIM):
                s = 0.0
                for k in range(GDIM):
                    s += DN[a, k] * Jinv[k, i]
                b[a, i] = s

    @kernel
    def add_stress_divergence(nodes, b, vol, S, c, pressure, f):
        """f[a, i] += V sum_j (S_ij - pressure delta_ij) dN_a/dx_j for the nodes of cell c."""
        for a in range(NV):
            for i in range(GDIM):
                s = -pressure * b[a, i]
                for j in range(GDIM):
                    s += S[c, i, j] * b[a, j]
                f[nodes[a], i] += vol * s

    @kernel
    def add_hourglass(x, x_old, v, nodes, b, coefficient, stiffness, state, cell, f, f_hg,
                      gamma, hx, local_force):
        """Flanagan-Belytschko hourglass force of one cell, added to f (and its viscous part
        to f_hg); returns the energy the stiffness part stored over the step.

        The hourglass shape vectors gamma = h - (h . x_j) b_j are orthogonal to every
        linear velocity field, so rigid motion and uniform strain feel no hourglass force.
        Per mode and direction the viscous generalised force is coefficient q' (q' =
        gamma . v), whose work the drift accounts from f_hg. Where ``state`` has rows the
        cell's stored stiffness force of direction i first takes the step's hourglass
        displacement d = gamma . (x_i - x_old_i): state += stiffness[i] d, storing
        (state_old + stiffness[i] d / 2) d (zero stiffness only reads it). The displacement,
        not dt v, keeps the stored force and energy those of the geometry when a contact
        moves nodes or velocities after the drift. The force has the sign convention of the
        internal force (a = (f_ext - f) / m).
        """
        stiff = state.shape[0] > 0
        stored = 0.0
        for a in range(NV):
            for i in range(GDIM):
                local_force[a, i] = 0.0
        for m in range(NMODE):
            for j in range(GDIM):
                hx[j] = 0.0
            for a in range(NV):
                for j in range(GDIM):
                    hx[j] += BASE[m, a] * x[nodes[a], j]
            for a in range(NV):
                g = BASE[m, a]
                for j in range(GDIM):
                    g -= hx[j] * b[a, j]
                gamma[a] = g
            for i in range(GDIM):
                rate = 0.0
                for a in range(NV):
                    rate += gamma[a] * v[nodes[a], i]
                qh = coefficient * rate
                for a in range(NV):
                    local_force[a, i] += qh * gamma[a]
                if stiff:
                    if stiffness[i] > 0.0:
                        moved = 0.0
                        for a in range(NV):
                            moved += gamma[a] * (x[nodes[a], i] - x_old[nodes[a], i])
                        stored += (state[cell, m, i] + 0.5 * stiffness[i] * moved) * moved
                        state[cell, m, i] += stiffness[i] * moved
                    held = state[cell, m, i]
                    for a in range(NV):
                        f[nodes[a], i] += held * gamma[a]
        for a in range(NV):
            for i in range(GDIM):
                f[nodes[a], i] += local_force[a, i]
                f_hg[nodes[a], i] += local_force[a, i]
        return stored

    @kernel
    def force_scratch():
        """Per-cell work arrays of the force kernels, allocated once per call."""
        return (np.empty((GDIM, GDIM)), np.empty((GDIM, GDIM)), np.empty((NV, GDIM)),
                np.empty(NV), np.empty(GDIM), np.empty((NV, GDIM)), np.zeros(GDIM))

    @kernel
    def signed_volumes(x, cells):
        """One-point (centre) volume of every cell, signed by its vertex orientation."""
        out = np.empty(cells.shape[0])
        J = np.empty((GDIM, GDIM))
        Jinv = np.empty((GDIM, GDIM))
        for c in range(cells.shape[0]):
            out[c] = WEIGHT * jacobian(x, cells[c], J, Jinv)
        return out

    @kernel
    def critical_length(b):
        """Element-eigenvalue length of a cell from its gradients: dt_crit = length / c.

        For a one-point cell with lumped nodal masses rho V / n the largest eigenvalue is
        bounded by c^2 n sum_a |grad N_a|^2, so 2 / sqrt(n sum_a |grad N_a|^2) gives a stable
        step for every shape (exact for a 1-D element, a / sqrt(2) for a square, a / sqrt(3)
        for a cube).
        """
        s = 0.0
        for a in range(NV):
            for i in range(GDIM):
                s += b[a, i] * b[a, i]
        return 2.0 / np.sqrt(NV * s)

    @kernel
    def hourglass_coefficient(hourglass, rho, c_long, vol):
        """Viscous hourglass coefficient of one cell, kg/s (Q_hg rho c V^((d-1)/d) / 2^(d-1))."""
        return hourglass * HOURGLASS_SCALE * rho * c_long * vol ** EXPONENT

    @kernel
    def hourglass_stiffness(factor, elastic, shear_modulus, rho, c_bulk, c_long, vol, b, k):
        """Hourglass stiffness of one cell per direction, k[i] in N/m (2-D: per unit
        thickness).

        ``elastic``: k_i = M V sum_a (dN_a/dx_i)^2 / (3 n_v), M the beam modulus of the
        cell's elastic moduli (E in 3-D, E / (1 - nu^2) in plane strain). A rectangular
        cell's mode u_i = q h (h = +-1 at its vertices) then stores M / 2 int eps_ii^2 dV,
        the energy of the linear normal strain it carries in pure bending, so a beam one or
        two cells thick bends with its Euler-Bernoulli stiffness; the mode's parasitic shear
        (what locks a fully integrated cell) stays out. Otherwise k_i = Q_s rho c^2 V
        sum_a |grad N_a|^2 / n_v for every i with Q_s = ``factor``: a free cube of side l
        gets 3 Q_s rho c^2 l / 16, and its modes oscillate at omega = sqrt(12 Q_s) c / l
        (a square: sqrt(8 Q_s) c / l).
        """
        total = 0.0
        for i in range(GDIM):
            k[i] = 0.0
            for a in range(NV):
                k[i] += b[a, i] * b[a, i]
            total += k[i]
        if elastic:
            bulk, g = rho * c_bulk * c_bulk, shear_modulus
            if g <= 0.0:
                modulus = 0.0
            elif GDIM == 3:
                modulus = 9.0 * bulk * g / (3.0 * bulk + g)
            else:
                modulus = 4.0 * g * (bulk + g / 3.0) / (bulk + 4.0 * g / 3.0)
            for i in range(GDIM):
                k[i] *= modulus * vol / (3.0 * NV)
        else:
            for i in range(GDIM):
                k[i] = factor * rho * c_long * c_long * vol * total / NV

    @kernel
    def hourglass_coefficients(hourglass, params, kinds, mat, rho, c, volume):
        """:func:`hourglass_coefficient` of every cell."""
        out = np.empty(mat.shape[0])
        for cell in range(mat.shape[0]):
            c_long = longitudinal_wave_speed(params, kinds, mat[cell], rho[cell], c[cell])
            out[cell] = hourglass_coefficient(hourglass, rho[cell], c_long, volume[cell])
        return out

    @kernel
    def stable_time_step(x, cells, params, kinds, mat, rho, c, L, eroded, bulk_quad,
                         bulk_lin):
        """Smallest stable step of the cells that are not eroded, s (before any CFL)."""
        J = np.empty((GDIM, GDIM))
        Jinv = np.empty((GDIM, GDIM))
        b = np.empty((NV, GDIM))
        dt = np.inf
        for cell in range(cells.shape[0]):
            if eroded[cell]:
                continue
            jacobian(x, cells[cell], J, Jinv)
            gradients(Jinv, b)
            c_long = longitudinal_wave_speed(params, kinds, mat[cell], rho[cell], c[cell])
            trace = L[cell, 0, 0] + L[cell, 1, 1] + L[cell, 2, 2]
            dt = min(dt, stable_step(critical_length(b), c_long, trace, bulk_quad, bulk_lin))
        return dt

    @kernel
    def internal_force(x, v, cells, S, pressure, hourglass_coefficient, hourglass_state, f,
                       f_hg):
        """Internal force of every cell at the current geometry, added to f.

        Args:
            x: Nodal coordinates of the current geometry.
            v: Nodal velocities (read by the hourglass control only).
            cells: Cell-to-node table.
            S: Deviatoric stress per cell (num_cells, 3, 3).
            pressure: Pressure plus bulk viscosity per cell; NaN marks an eroded cell.
            hourglass_coefficient: Per-cell viscous hourglass coefficient, kg/s; empty
                switches the viscous hourglass control off.
            hourglass_state: Per-cell stored hourglass stiffness forces (num_cells, modes,
                gdim), read (not advanced); no rows: no stiffness control.
            f: Nodal force (num_nodes, gdim), added to.
            f_hg: Nodal hourglass force, added to (its work is accounted separately).
        """
        J, Jinv, b, gamma, hx, local_force, stiffness = force_scratch()
        viscous = hourglass_coefficient.shape[0] > 0
        hourglass = NMODE > 0 and (viscous or hourglass_state.shape[0] > 0)
        for c in range(cells.shape[0]):
            if np.isnan(pressure[c]):
                continue
            nodes = cells[c]
            vol = abs(WEIGHT * jacobian(x, nodes, J, Jinv))
            gradients(Jinv, b)
            add_stress_divergence(nodes, b, vol, S, c, pressure[c], f)
            if hourglass:
                add_hourglass(x, x, v, nodes, b, hourglass_coefficient[c] if viscous else 0.0,
                              stiffness, hourglass_state, c, f, f_hg, gamma, hx, local_force)

    @kernel
    def cell_pass(x_old, x, v, cells, orientation, volume, cell_mass, params, kinds, mat, rho,
                  e, S, p, c, eps_p, T, damage, burn, q, L, eroded, bulk_quad, bulk_lin,
                  hourglass, hourglass_stiffness_factor, hourglass_elastic, hourglass_state,
                  dt, energy_dependent_eos, compute_force, f, f_hg):
        """One fused pass over the cells: kinematics, constitutive update, next force.

        Per cell: the velocity gradient at the mid-step geometry (x_old + x) / 2, the volume
        at the new geometry, density, bulk viscosity, trapezoidal pressure work, the shared
        material update, erosion of failed cells, the cell's stable step, then (if
        ``compute_force``) the internal and hourglass forces at the new state, which the
        next step uses. ``hourglass_state`` (rows: the stiffness control is on, with
        :func:`hourglass_stiffness` factor ``hourglass_stiffness_factor``, or from the
        elastic moduli where ``hourglass_elastic``) advances by the step's hourglass
        displacement.

        Returns:
            (num_inverted, first_inverted, internal_energy_before, eroded_energy,
             num_eroded, dt_stable, hourglass_stored), dt_stable before any CFL factor,
            hourglass_stored the energy the stiffness hourglass control stored this step.
        """
        J, Jinv, b, gamma, hx, local_force, stiffness = force_scratch()
        Q = np.empty((3, 3))
        Dd = np.empty((3, 3))
        St = np.empty((3, 3))
        x_mid = np.empty((NV, GDIM))
        local = np.arange(NV)
        inverted = 0
        first_inverted = -1
        internal_before = 0.0
        eroded_energy = 0.0
        num_eroded = 0
        dt_stable = np.inf
        hourglass_stored = 0.0
        stiff = hourglass_state.shape[0] > 0
        with_hourglass = (hourglass > 0.0 or stiff) and NMODE > 0
        for cell in range(cells.shape[0]):
            if eroded[cell]:
                continue
            nodes = cells[cell]
            mass = cell_mass[cell]
            internal_before += mass * e[cell]
            for a in range(NV):
                for i in range(GDIM):
                    x_mid[a, i] = 0.5 * (x_old[nodes[a], i] + x[nodes[a], i])
            jacobian(x_mid, local, J, Jinv)
            gradients(Jinv, b)
            for i in range(3):
                for j in range(3):
                    L[cell, i, j] = 0.0
            for a in range(NV):
                for i in range(GDIM):
                    va = v[nodes[a], i]
                    for j in range(GDIM):
                        L[cell, i, j] += va * b[a, j]
            vol = WEIGHT * jacobian(x, nodes, J, Jinv) * orientation[cell]
            if not vol > 0.0:
                inverted += 1
                if first_inverted < 0:
                    first_inverted = cell
                continue
            dV = vol - volume[cell]
            volume[cell] = vol
            rho[cell] = mass / vol
            trace = L[cell, 0, 0] + L[cell, 1, 1] + L[cell, 2, 2]
            length = vol ** (1.0 / GDIM)
            qc = 0.0
            if trace < 0.0:
                qc = rho[cell] * length * (bulk_quad * length * trace * trace
                                           - bulk_lin * c[cell] * trace)
            q[cell] = qc
            p_old = p[cell]
            e[cell] -= (p_old + qc) * dV / mass
            update_point(params, kinds, cell, L, dt, rho, e, S, p, c, eps_p, T, damage, burn,
                         mat, Q, Dd, St)
            # Trapezoidal pressure work: correct the predictor with the new pressure.
            e[cell] -= 0.5 * (p[cell] - p_old) * dV / mass
            m = mat[cell]
            failed = kinds[m, KIND_FAILURE] != FAILURE_NONE and damage[cell] >= 1.0
            if energy_dependent_eos:
                p[cell], c[cell] = eos_pressure_sound_speed(params, kinds, m, rho[cell],
                                                            e[cell], burn[cell])
                if failed and p[cell] < 0.0:
                    p[cell] = 0.0
            if failed:
                eroded[cell] = True
                eroded_energy += mass * e[cell]
                num_eroded += 1
                continue
            gradients(Jinv, b)
            c_long = longitudinal_wave_speed(params, kinds, m, rho[cell], c[cell])
            dt_stable = min(dt_stable, stable_step(critical_length(b), c_long, trace,
                                                   bulk_quad, bulk_lin))
            if compute_force:
                add_stress_divergence(nodes, b, vol, S, cell, p[cell] + qc, f)
                if with_hourglass:
                    if stiff:
                        hourglass_stiffness(hourglass_stiffness_factor, hourglass_elastic,
                                            params[m, P_G], rho[cell], c[cell], c_long, vol,
                                            b, stiffness)
                    hourglass_stored += add_hourglass(
                        x, x_old, v, nodes, b,
                        hourglass_coefficient(hourglass, rho[cell], c_long, vol), stiffness,
                        hourglass_state, cell, f, f_hg, gamma, hx, local_force)
        return (inverted, first_inverted, internal_before, eroded_energy, num_eroded,
                dt_stable, hourglass_stored)

    return types.SimpleNamespace(signed_volumes=signed_volumes,
                                 stable_time_step=stable_time_step,
                                 hourglass_coefficients=hourglass_coefficients,
                                 internal_force=internal_force, cell_pass=cell_pass)


@numba.njit(cache=True)
def kick(v, v_old, f_int, f_ext, inv_mass, dt_kick, num_owned):
    """v_old <- v (all local nodes); v += dt_kick (f_ext - f_int) / m on owned nodes.

    ``f_ext`` with zero rows means no external force.
    """
    gdim = v.shape[1]
    has_external = f_ext.shape[0] > 0
    for n in range(v.shape[0]):
        for i in range(gdim):
            v_old[n, i] = v[n, i]
    for n in range(num_owned):
        for i in range(gdim):
            net = -f_int[n, i]
            if has_external:
                net += f_ext[n, i]
            v[n, i] += dt_kick * net * inv_mass[n]


@numba.njit(cache=True)
def drift(x, x_old, v, v_old, mass, f_hg, f_ext, num_owned, dt):
    """x_old <- x; x += dt v (all local nodes), and the step's energy terms.

    Returns:
        (kinetic energy of the owned nodes at the mid-velocity, hourglass power of the
        local partial forces (each cell counted once), external power on owned nodes).
    """
    gdim = v.shape[1]
    has_hourglass = f_hg.shape[0] > 0
    has_external = f_ext.shape[0] > 0
    kinetic = 0.0
    p_hourglass = 0.0
    p_external = 0.0
    for n in range(x.shape[0]):
        for i in range(gdim):
            x_old[n, i] = x[n, i]
            x[n, i] += dt * v[n, i]
            vm = 0.5 * (v[n, i] + v_old[n, i])
            if has_hourglass:
                p_hourglass += f_hg[n, i] * vm
            if n < num_owned:
                kinetic += 0.5 * mass[n] * vm * vm
                if has_external:
                    p_external += f_ext[n, i] * vm
    return kinetic, p_hourglass, p_external
