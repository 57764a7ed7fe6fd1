"""SPH rate equations as numba kernels on plain arrays (gather form, race-free threads).

Every pass loops (``prange``) over *query* particles and, for each, over its neighbours in
a CSR list; it writes only to the query particle's own entries, so threads never race.
Each pair is therefore evaluated from both sides, with a pair term that is antisymmetric
in (i, j) by construction: ``x_i - x_j``, ``v_i - v_j`` change sign exactly, and every
pair average (``h_ij, c_ij, rho_ij, P_i + P_j, R_i + R_j``) is a commutative sum. The
force i receives from j is thus exactly the negative of the force j receives from i, and
total momentum is conserved to round-off.

Query and neighbour arrays are passed separately, so the same kernels serve pairs with
appended *source* particles (e.g. FE virtual particles; the force on a source is the
exact reaction of the forces it exerts) and with mirror images. The particles' pairs
among themselves run in :mod:`.half_pairs`, each pair once, with the same equations.

Equations (Monaghan, "Smoothed particle hydrodynamics", Rep. Prog. Phys. 68 (2005) 1703;
Libersky et al., J. Comput. Phys. 109 (1993) 67 for the solid form), with
``sigma = -p I + S``, ``P = sigma / rho^2``, ``grad_i W_ij = F_ij (x_i - x_j)``:

- continuity: ``drho_i/dt = sum_j m_j (v_i - v_j) . grad_i W_ij``;
- momentum: ``dv_i/dt = sum_j m_j (P_i + P_j - Pi_ij I + (R_i + R_j) f_ij^n) grad_i W_ij``;
- energy (volumetric and viscous part): ``de_i/dt = (p_i / rho_i^2) drho_i/dt
  + 1/2 sum_j m_j Pi_ij (v_i - v_j) . grad_i W_ij``; the deviatoric work is added by the
  material kernel from ``L``;
- velocity gradient: ``L_i = sum_j (m_j / rho_j) (v_j - v_i) (x) grad_i W_ij``;
- artificial viscosity (Monaghan & Gingold, J. Comput. Phys. 52 (1983) 374):
  ``Pi_ij = (-alpha c_ij mu_ij + beta mu_ij^2) / rho_ij`` for approaching pairs, with
  ``mu_ij = h_ij (v_ij . x_ij) / (r_ij^2 + 0.01 h_ij^2)``;
- artificial stress (Monaghan, J. Comput. Phys. 159 (2000) 290; Gray, Monaghan & Swift,
  Comput. Methods Appl. Mech. Eng. 190 (2001) 6641): ``f_ij = W(r_ij)/W(dp)``, ``R`` from
  :func:`stress_terms`;
- artificial conductivity (Price, J. Comput. Phys. 227 (2008) 10040):
  ``de_i/dt += sum_j m_j alpha_u v_sig (e_i - e_j) / rho_ij F_ij r_ij`` with
  ``v_sig = sqrt(|p_i - p_j| / rho_ij)`` (removes wall heating at contacts and shocks);
- XSPH (Monaghan, J. Comput. Phys. 82 (1989) 1): ``dx_i/dt = v_i + eps sum_j
  (m_j / rho_ij) (v_j - v_i) W_ij``.
"""

import functools
import math

import numpy as np
from numba import njit, prange

from .._jit import parallel_and_serial, specialisation
from .kernels import SUPPORT, build_tag, dshape_over_q, kernel_norm, shape

#: (r / h_ij)^2 at the edge of the support: pairs beyond it (the list's skin) are skipped.
_SUPPORT2 = SUPPORT * SUPPORT
#: Regularisation of mu_ij in the artificial viscosity: r^2 + ETA_AV h^2 (Monaghan 1992).
ETA_AV = 0.01
#: Floor of (r / h_ij)^2 in 1/r^2 (coincident particles: the spline's 1/q serves q >= 1).
_Q_FLOOR2 = 1e-4


def symmetric_size(dim):
    """Entries of a symmetric dim x dim tensor stored packed (:func:`pack_symmetric`)."""
    return dim * (dim + 1) // 2


def symmetric_entries(dim):
    """(rows, columns) of the packed entries of a symmetric dim x dim tensor: 00, 11, 22,
    01, 02, 12 (2-D: 00, 11, 01; 1-D: 00), the diagonal first."""
    rows = {1: (0,), 2: (0, 1, 0), 3: (0, 1, 2, 0, 0, 1)}[dim]
    cols = {1: (0,), 2: (0, 1, 1), 3: (0, 1, 2, 1, 2, 2)}[dim]
    return np.array(rows), np.array(cols)


def pack_symmetric(T):
    """(N, n_sym) packed entries (:func:`symmetric_entries`) of (N, dim, dim) symmetric T:
    how P = sigma / rho^2 and R reach the pair passes (a neighbour's P in 3-D is 48 bytes
    instead of 72: the force pass of the 1e4 to 1e6 blocks took 5-10 % less in an
    in-process A/B, docs/sph.md "Performance", 2026-12-25 evening)."""
    rows, cols = symmetric_entries(T.shape[-1])
    return np.ascontiguousarray(T[:, rows, cols])


def unpack_symmetric(T, dim):
    """(N, dim, dim) symmetric tensors of packed entries T (N, n_sym)."""
    rows, cols = symmetric_entries(dim)
    out = np.empty((T.shape[0], dim, dim))
    out[:, rows, cols] = T
    out[:, cols, rows] = T
    return out


@njit(inline="always")
def _upper(dim, T, k):
    """The entries 00, 11, 22, 01, 02, 12 of the packed symmetric T[k] (zero beyond dim)."""
    if dim == 3:
        return T[k, 0], T[k, 1], T[k, 2], T[k, 3], T[k, 4], T[k, 5]
    if dim == 2:
        return T[k, 0], T[k, 1], 0.0, T[k, 2], 0.0, 0.0
    return T[k, 0], 0.0, 0.0, 0.0, 0.0, 0.0


@njit(inline="always")
def _set_upper(dim, T, k, t00, t11, t22, t01, t02, t12):
    """Store the entries of dim of a symmetric tensor in the packed T[k]."""
    T[k, 0] = t00
    if dim == 2:
        T[k, 1] = t11
        T[k, 2] = t01
    if dim == 3:
        T[k, 1] = t11
        T[k, 2] = t22
        T[k, 3] = t01
        T[k, 4] = t02
        T[k, 5] = t12


@njit(inline="always")
def _contract(dim, T, k, a00, a11, a22, a01, a02, a12):
    """T[k] : A for the packed symmetric T[k] and A given by its diagonal and the sums
    a01 = A01 + A10, a02 = A02 + A20, a12 = A12 + A21."""
    t00, t11, t22, t01, t02, t12 = _upper(dim, T, k)
    return t00 * a00 + t11 * a11 + t22 * a22 + t01 * a01 + t02 * a02 + t12 * a12


@njit(inline="always")
def _stress_over_rho2_at(dim, i, p, S, rho, out):
    """out[i] = (-p_i I + S_i)[:dim, :dim] / rho_i^2, packed (S_i symmetric)."""
    inv = 1.0 / (rho[i] * rho[i])
    q = p[i] * inv
    _set_upper(dim, out, i, S[i, 0, 0] * inv - q,
               S[i, 1, 1] * inv - q if dim >= 2 else 0.0,
               S[i, 2, 2] * inv - q if dim == 3 else 0.0,
               S[i, 0, 1] * inv if dim >= 2 else 0.0,
               S[i, 0, 2] * inv if dim == 3 else 0.0,
               S[i, 1, 2] * inv if dim == 3 else 0.0)


@njit(inline="always")
def _tensile_part2(sxx, syy, sxy):
    """(t00, t11, t01) of the tensile part sum_k max(s_k, 0) e_k e_k^T of the symmetric
    2x2 matrix (sxx, sxy; sxy, syy), s_k and e_k its eigenvalues and unit eigenvectors.

    As P - mean I = rad (e1 e1^T - e2 e2^T), the part is (t1 + t2)/2 I + (t1 - t2)/2
    (P - mean I)/rad with t_k = max(s_k, 0): the principal frame without its angle (with
    atan2, cos and sin 73-94 ns a particle, now 17: benchmarks/stress_terms.py).
    """
    mean = 0.5 * (sxx + syy)
    half_diff = 0.5 * (sxx - syy)
    rad = math.sqrt(half_diff * half_diff + sxy * sxy)
    # (branch-free: tension and compression alternate at random along the particles)
    t1 = max(mean + rad, 0.0)
    t2 = max(mean - rad, 0.0)
    iso = 0.5 * (t1 + t2)
    dev = 0.5 * (t1 - t2) / rad if rad > 0.0 else 0.0
    return iso + dev * half_diff, iso - dev * half_diff, dev * sxy


@njit(inline="always")
def _symmetric_det3(a00, a11, a22, a01, a02, a12):
    """The determinant of the symmetric 3x3 matrix of upper triangle a00 ... a12."""
    return (a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02)
            + a02 * (a01 * a12 - a11 * a02))


@njit(inline="always")
def _separated_eigenvalue3(a00, a11, a22, a01, a02, a12):
    """The eigenvalue of a symmetric 3x3 matrix A farthest from the other two (at least
    sqrt(3) p from each, p = sqrt(tr((A - q I)^2) / 6), q = tr(A) / 3).

    The trigonometric solution of the characteristic cubic (Smith, Commun. ACM 4 (1961)
    168): the largest eigenvalue where the middle one lies below q, else the smallest. The
    one taken sits where the cosine is flat, so its error is round-off times |A| even
    where the other two coincide (theirs grows to the root of round-off there).
    """
    q = (a00 + a11 + a22) / 3.0
    b00 = a00 - q
    b11 = a11 - q
    b22 = a22 - q
    p2 = (b00 * b00 + b11 * b11 + b22 * b22
          + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0
    if p2 == 0.0:
        return q
    p = math.sqrt(p2)
    # det((A - q I) / p) / 2, in [-1, 1] up to round-off
    det = _symmetric_det3(b00, b11, b22, a01, a02, a12)
    half_det = min(max(0.5 * det / (p2 * p), -1.0), 1.0)
    phi = math.acos(half_det) / 3.0
    if half_det >= 0.0:
        return q + 2.0 * p * math.cos(phi)
    return q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)


@njit(inline="always")
def _null_direction(a00, a11, a22, a01, a02, a12, w):
    """A unit vector e with (A - w I) e = 0 for a simple eigenvalue w of the symmetric A:
    the largest cross product of two rows of A - w I (the best conditioned pair)."""
    r00 = a00 - w
    r11 = a11 - w
    r22 = a22 - w
    # rows (r00, a01, a02), (a01, r11, a12), (a02, a12, r22): 0 x 1, 0 x 2, 1 x 2
    x0, y0, z0 = a01 * a12 - a02 * r11, a02 * a01 - r00 * a12, r00 * r11 - a01 * a01
    x1, y1, z1 = a01 * r22 - a02 * a12, a02 * a02 - r00 * r22, r00 * a12 - a01 * a02
    x2, y2, z2 = r11 * r22 - a12 * a12, a12 * a02 - a01 * r22, a01 * a12 - r11 * a02
    n0 = x0 * x0 + y0 * y0 + z0 * z0
    n1 = x1 * x1 + y1 * y1 + z1 * z1
    n2 = x2 * x2 + y2 * y2 + z2 * z2
    if n1 > n0 and n1 >= n2:
        x0, y0, z0, n0 = x1, y1, z1, n1
    elif n2 > n0:
        x0, y0, z0, n0 = x2, y2, z2, n2
    if n0 == 0.0:  # A = w I: every direction
        return 1.0, 0.0, 0.0
    inv = 1.0 / math.sqrt(n0)
    return x0 * inv, y0 * inv, z0 * inv


@njit(inline="always")
def _complement(e0, e1, e2):
    """Unit vectors u, v with (e, u, v) orthonormal, for the unit vector e: u across the
    axis e leans least on."""
    if abs(e0) <= abs(e1) and abs(e0) <= abs(e2):
        u0, u1, u2 = 0.0, e2, -e1  # e x (1, 0, 0)
    elif abs(e1) <= abs(e2):
        u0, u1, u2 = -e2, 0.0, e0  # e x (0, 1, 0)
    else:
        u0, u1, u2 = e1, -e0, 0.0  # e x (0, 0, 1)
    inv = 1.0 / math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    u0 *= inv
    u1 *= inv
    u2 *= inv
    return u0, u1, u2, e1 * u2 - e2 * u1, e2 * u0 - e0 * u2, e0 * u1 - e1 * u0


@njit(inline="always")
def _spectral_entry(te, t00, t11, t01, ea, eb, ua, ub, va, vb):
    """Entry (a, b) of te e e^T + t00 u u^T + t11 v v^T + t01 (u v^T + v u^T)."""
    return te * ea * eb + t00 * ua * ub + t11 * va * vb + t01 * (ua * vb + va * ub)


@njit(inline="always")
def _artificial_stress_at(dim, i, epsilon, P, out):
    """Monaghan's artificial stress R_i from P_i = sigma_i / rho_i^2 (both packed).

    In the principal frame of sigma, ``R^kk = -epsilon sigma^kk / rho^2`` where
    ``sigma^kk > 0`` (tension) and 0 otherwise; rotated back to the lab frame.
    """
    a00, a11, a22, a01, a02, a12 = _upper(dim, P, i)
    if dim == 1:
        _set_upper(dim, out, i, -epsilon * max(a00, 0.0), 0.0, 0.0, 0.0, 0.0, 0.0)
    elif dim == 2:
        t00, t11, t01 = _tensile_part2(a00, a11, a01)
        _set_upper(dim, out, i, -epsilon * t00, -epsilon * t11, 0.0, -epsilon * t01, 0.0,
                   0.0)
    else:
        # a semidefinite P (its principal minors all of one sign: Sylvester's criterion)
        # needs no eigenvalues: all compressive (R = 0), or all tensile (R = -epsilon P)
        det = _symmetric_det3(a00, a11, a22, a01, a02, a12)
        minors = (a00 * a11 >= a01 * a01 and a00 * a22 >= a02 * a02
                  and a11 * a22 >= a12 * a12)
        if minors and a00 <= 0.0 and a11 <= 0.0 and a22 <= 0.0 and det <= 0.0:
            _set_upper(dim, out, i, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            return
        if minors and a00 >= 0.0 and a11 >= 0.0 and a22 >= 0.0 and det >= 0.0:
            _set_upper(dim, out, i, -epsilon * a00, -epsilon * a11, -epsilon * a22,
                       -epsilon * a01, -epsilon * a02, -epsilon * a12)
            return
        # else the eigenvalue w far from the other two, its eigenvector e (found across
        # that gap: error round-off times |P|), and the 2x2 rule in the plane (u, v)
        # normal to e. Cyclic Jacobi took 430-520 ns a particle on random states, this
        # 165-168 (20 where P is semidefinite: benchmarks/stress_terms.py).
        w = _separated_eigenvalue3(a00, a11, a22, a01, a02, a12)
        e0, e1, e2 = _null_direction(a00, a11, a22, a01, a02, a12, w)
        u0, u1, u2, v0, v1, v2 = _complement(e0, e1, e2)
        pu0, pu1, pu2 = _sym_matvec(a00, a11, a22, a01, a02, a12, u0, u1, u2)
        pv0, pv1, pv2 = _sym_matvec(a00, a11, a22, a01, a02, a12, v0, v1, v2)
        t00, t11, t01 = _tensile_part2(u0 * pu0 + u1 * pu1 + u2 * pu2,
                                       v0 * pv0 + v1 * pv1 + v2 * pv2,
                                       u0 * pv0 + u1 * pv1 + u2 * pv2)
        te = max(w, 0.0)
        _set_upper(dim, out, i,
                   -epsilon * _spectral_entry(te, t00, t11, t01, e0, e0, u0, u0, v0, v0),
                   -epsilon * _spectral_entry(te, t00, t11, t01, e1, e1, u1, u1, v1, v1),
                   -epsilon * _spectral_entry(te, t00, t11, t01, e2, e2, u2, u2, v2, v2),
                   -epsilon * _spectral_entry(te, t00, t11, t01, e0, e1, u0, u1, v0, v1),
                   -epsilon * _spectral_entry(te, t00, t11, t01, e0, e2, u0, u2, v0, v2),
                   -epsilon * _spectral_entry(te, t00, t11, t01, e1, e2, u1, u2, v1, v2))


@njit(parallel=True, cache=True)
def stress_terms(dim, n, p, S, rho, use_R, epsilon, P, R):
    """P_i = sigma_i / rho_i^2 and, with use_R, Monaghan's artificial stress R_i from it
    (:func:`_artificial_stress_at`), for i < n: one parallel region for both."""
    for i in prange(n):
        _stress_over_rho2_at(dim, i, p, S, rho, P)
        if use_R:
            _artificial_stress_at(dim, i, epsilon, P, R)


@njit(inline="always")
def _pair_terms(kind, dim, norm, r2, hij, viscous, alpha, beta, vr, cbar, rhom):
    """q = r/h_ij, F (grad_i W_ij = F (x_i - x_j)) and Monaghan's Pi_ij of a pair.

    Pi_ij = (-alpha cbar mu + beta mu^2) / rhom with mu = h_ij min(vr, 0) / (r^2 + ETA_AV
    h_ij^2) (zero for separating pairs, branch-free: approach and separation alternate at
    random along a list); 0 unless ``viscous``. vr = v_ij . x_ij, cbar and rhom the pair's
    mean sound speed and density.

    1/h_ij, 1/r^2 and the viscosity's quotient come from one reciprocal of their product
    (divisions and the square root share the divider: the passes of a 1e5-particle block
    took 2-5 % less than with a division each, benchmarks/sph_step.py). 1/r^2 only serves
    the spline's 1/q where q >= 1, so r^2 is floored at _Q_FLOOR2 h_ij^2 in it (coincident
    particles).
    """
    r = math.sqrt(r2)
    r2c = max(r2, _Q_FLOOR2 * hij * hij)
    den = r2 + ETA_AV * hij * hij
    dd = den * den * rhom if viscous else 1.0
    inv = 1.0 / (hij * r2c * dd)
    inv_h = inv * r2c * dd
    q = r * inv_h
    inv_hd = inv_h * inv_h * inv_h
    for _ in range(dim - 1):
        inv_hd *= inv_h
    # 1/q = h r / r^2, used only where q >= 1
    F = norm * inv_hd * dshape_over_q(kind, dim, q, hij * r * (inv * hij * dd))
    visc = 0.0
    if viscous:
        approach = hij * min(vr, 0.0)
        # mu (-alpha cbar + beta mu) / rhom over the common denominator den^2 rhom
        visc = approach * (beta * approach - alpha * cbar * den) * (inv * hij * r2c)
    return q, F, visc


@njit(inline="always")
def _pair_kernel(kind, dim, norm, r2, hij):
    """q = r/h_ij and F (grad_i W_ij = F (x_i - x_j)) of a pair, from r^2."""
    q, F, _ = _pair_terms(kind, dim, norm, r2, hij, False, 0.0, 0.0, 0.0, 0.0, 1.0)
    return q, F


@njit(inline="always")
def _matvec(dim, T, k, v0, v1, v2):
    """The first dim components of T[k] . v for the packed symmetric T[k] (zero beyond)."""
    t00, t11, t22, t01, t02, t12 = _upper(dim, T, k)
    return _sym_matvec(t00, t11, t22, t01, t02, t12, v0, v1, v2)


@njit(inline="always")
def _sym_matvec(s00, s11, s22, s01, s02, s12, v0, v1, v2):
    """T . v for the symmetric T of upper triangle (s00, s11, s22, s01, s02, s12)."""
    return (s00 * v0 + s01 * v1 + s02 * v2, s01 * v0 + s11 * v1 + s12 * v2,
            s02 * v0 + s12 * v1 + s22 * v2)


@njit(inline="always")
def _stress_factor(kind, dim, q, inv_wdp, n_exp):
    """f_ij^n = (W(r_ij) / W(dp))^n of the artificial stress."""
    f = shape(kind, dim, q) * inv_wdp
    fn = 1.0
    for _ in range(n_exp):
        fn *= f
    return fn


@functools.lru_cache(maxsize=None)
def specialised(kind, dim):
    """The pair passes compiled for one kernel and dimension.

    ``kind`` and ``dim`` are compile-time constants of the returned functions (closure
    variables), so the dimension branches are folded and the short loops unrolled. Each
    specialisation is named after them (:func:`dolfinx_sph._jit.specialisation`), so that
    numba caches and links it apart from the others.

    Returns:
        (force_pass, material_pass, density_sum) njit functions; their arguments are
        those of the module-level wrappers without ``kind, dim``.
    """
    jit = specialisation(build_tag(kind, dim), parallel=True)

    @jit
    def force_pass(nq, offsets, indices,
                   xq, vq, mq, rhoq, hq, cq, Pq, Rq, eq, pq,
                   xn, vn, mn, rhon, hn, cn, Pn, Rn, en, pn,
                   alpha, beta, use_R, n_exp, inv_wdp, xsph_eps, alpha_u,
                   acc, de, xsph, accumulate, as_force, query_scale, neighbour_scale):
        """Momentum, conductivity and XSPH sums of the first nq query particles.

        The query particle's own P_i and R_i are applied once to the sums of
        ``m_j F_ij x_ij`` (and ``m_j F_ij f_ij^n x_ij``) instead of in every pair.

        Args:
            nq: number of query particles.
            offsets, indices: CSR neighbour list of the query particles into the neighbour
                arrays.
            xq..pq: query arrays (position, velocity, mass, density, h, sound speed,
                P = sigma/rho^2 and artificial stress R (packed: pack_symmetric), specific
                energy, pressure).
            xn..pn: neighbour arrays, same meaning.
            alpha, beta: artificial viscosity coefficients.
            use_R: add the artificial stress term.
            n_exp: exponent n of f_ij^n (integer).
            inv_wdp: 1 / w(dp / h), the kernel shape at the initial spacing.
            xsph_eps: XSPH coefficient (0: not computed).
            alpha_u: artificial conductivity coefficient (0: not computed).
            acc: (nq, dim) out: acceleration, or force if as_force.
            de: (nq,) out: conductivity heating rate, J/(kg s) (if alpha_u > 0).
            xsph: (nq, dim) out: XSPH velocity correction (if xsph_eps > 0).
            accumulate: add to the outputs instead of overwriting them.
            as_force: multiply the accelerations by the query mass (force).
            query_scale, neighbour_scale: factors on the stress terms (P, R) of each query
                particle's sum and on each neighbour's mass in them (empty: 1); the
                viscosity, conduction and XSPH are not scaled (SPHSolver's consistency
                factors on the source pairs).
        """
        norm = kernel_norm(kind, dim)
        use_av = alpha > 0.0 or beta > 0.0
        use_xsph = xsph_eps > 0.0
        use_cond = alpha_u > 0.0
        scale_query = query_scale.shape[0] > 0
        scale_neighbour = neighbour_scale.shape[0] > 0
        # scaled stress terms: the viscosity summed apart, unscaled
        viscosity_apart = scale_query or scale_neighbour
        for i in prange(nq):
            if accumulate and offsets[i] == offsets[i + 1]:
                continue  # adds nothing (the source passes: most rows are empty)
            # the stress terms, and the viscosity's apart when they are scaled
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            v0 = 0.0
            v1 = 0.0
            v2 = 0.0
            # sum_j m_j F x_ij (for P_i) and sum_j m_j F f^n x_ij (for R_i)
            sp0 = 0.0
            sp1 = 0.0
            sp2 = 0.0
            sr0 = 0.0
            sr1 = 0.0
            sr2 = 0.0
            x0 = 0.0
            x1 = 0.0
            x2 = 0.0
            heat = 0.0
            for k in range(offsets[i], offsets[i + 1]):
                j = np.uint64(indices[np.uint64(k)])  # unsigned: no wrap-around test
                d0 = xq[i, 0] - xn[j, 0]
                d1 = xq[i, 1] - xn[j, 1] if dim >= 2 else 0.0
                d2 = xq[i, 2] - xn[j, 2] if dim == 3 else 0.0
                r2 = d0 * d0 + d1 * d1 + d2 * d2
                hij = 0.5 * (hq[i] + hn[j])
                if r2 >= _SUPPORT2 * hij * hij:  # the skin's pairs, outside the support
                    continue
                vd0 = vq[i, 0] - vn[j, 0]
                vd1 = vq[i, 1] - vn[j, 1] if dim >= 2 else 0.0
                vd2 = vq[i, 2] - vn[j, 2] if dim == 3 else 0.0
                q, F, visc = _pair_terms(kind, dim, norm, r2, hij, use_av, alpha, beta,
                                         vd0 * d0 + vd1 * d1 + vd2 * d2,
                                         0.5 * (cq[i] + cn[j]), 0.5 * (rhoq[i] + rhon[j]))
                mj = mn[j]
                mF = mj * F
                mS = mF * neighbour_scale[j] if scale_neighbour else mF
                sp0 += mS * d0
                sp1 += mS * d1
                sp2 += mS * d2
                # the neighbour's stress term P_j . x_ij
                t0, t1, t2 = _matvec(dim, Pn, j, d0, d1, d2)
                if use_R:
                    fn = _stress_factor(kind, dim, q, inv_wdp, n_exp)
                    s0, s1, s2 = _matvec(dim, Rn, j, d0, d1, d2)
                    t0 += fn * s0
                    t1 += fn * s1
                    t2 += fn * s2
                    mFf = mS * fn
                    sr0 += mFf * d0
                    sr1 += mFf * d1
                    sr2 += mFf * d2
                if use_av:
                    if viscosity_apart:
                        v0 -= mF * visc * d0
                        v1 -= mF * visc * d1
                        v2 -= mF * visc * d2
                    else:
                        t0 -= visc * d0
                        t1 -= visc * d1
                        t2 -= visc * d2
                if use_cond:
                    rhom = 0.5 * (rhoq[i] + rhon[j])
                    vsig = math.sqrt(abs(pq[i] - pn[j]) / rhom)
                    heat += mj * alpha_u * vsig * (eq[i] - en[j]) / rhom * F * math.sqrt(r2)
                a0 += mS * t0
                a1 += mS * t1
                a2 += mS * t2
                if use_xsph:
                    w = mj / (0.5 * (rhoq[i] + rhon[j])) * norm / (hij ** dim) * shape(
                        kind, dim, q)
                    x0 -= w * vd0
                    x1 -= w * vd1
                    x2 -= w * vd2
            # the query's own P_i (and R_i) on the summed m_j F x_ij
            p0, p1, p2 = _matvec(dim, Pq, i, sp0, sp1, sp2)
            a0 += p0
            a1 += p1
            a2 += p2
            if use_R:
                p0, p1, p2 = _matvec(dim, Rq, i, sr0, sr1, sr2)
                a0 += p0
                a1 += p1
                a2 += p2
            if scale_query:
                a0 *= query_scale[i]
                a1 *= query_scale[i]
                a2 *= query_scale[i]
            a0 += v0
            a1 += v1
            a2 += v2
            scale = mq[i] if as_force else 1.0
            if not accumulate:
                for a in range(dim):
                    acc[i, a] = 0.0
                if use_cond:
                    de[i] = 0.0
                if use_xsph:
                    for a in range(dim):
                        xsph[i, a] = 0.0
            acc[i, 0] += scale * a0
            if dim >= 2:
                acc[i, 1] += scale * a1
            if dim == 3:
                acc[i, 2] += scale * a2
            if use_cond:
                de[i] += heat
            if use_xsph:
                xsph[i, 0] += xsph_eps * x0
                if dim >= 2:
                    xsph[i, 1] += xsph_eps * x1
                if dim == 3:
                    xsph[i, 2] += xsph_eps * x2

    @jit
    def material_pass(nq, offsets, indices,
                      xq, vq, hq, voq, rhoq, cq, Pq, Rq, pq,
                      xn, vn, mn, rhon, hn, von, cn,
                      do_work, full_L, alpha, beta, use_R, n_exp, inv_wdp,
                      work, work_dev, L, drho, accumulate, volume_rate, query_scale,
                      neighbour_scale):
        """Pair work of the last force pass and the kinematic rates, at its positions.

        The positions ``x`` are those of the force pass; ``vo`` are its velocities
        (v_{n-1/2}) and ``v`` the velocities after the kick (v_{n+1/2}).

        *Work* (if do_work), the exact counterpart of :func:`force_pass`'s momentum sum with
        the mid-step velocity ``vbar = (vo + v)/2``::

            work_i = -sum_j m_j vbar_ij . (P_i + f_ij^n R_i - Pi_ij/2 I) grad_i W_ij

        summed over i with the masses it is minus the power of the pair forces over the
        kick, so ``kinetic(v) + sum m e`` changes by round-off only. ``work_dev`` is its
        deviatoric part ``-sum_j m_j vbar_ij . (S_i/rho_i^2) grad_i W_ij``. The viscosity
        Pi_ij is that of the force pass (velocities ``vo``).

        *Kinematics* with v_{n+1/2}: ``drho_i = sum_j m_j (v_i - v_j) . grad_i W_ij`` (with
        volume_rate: ``rho_i sum_j (m_j / rho_j) (v_i - v_j) . grad_i W_ij``) and, if
        full_L, ``L_i = sum_j (m_j / rho_j) (v_j - v_i) (x) grad_i W_ij``.

        Args:
            nq, offsets, indices: query count and CSR neighbour list.
            xq, vq, hq, voq: query position, velocity after and before the kick, h.
            rhoq, cq, Pq, Rq, pq: query density, sound speed, P = sigma/rho^2, artificial
                stress and pressure of the force pass.
            xn, vn, mn, rhon, hn, von, cn: neighbour arrays, same meaning.
            do_work, full_L: compute the work; the velocity gradient (else only drho).
            alpha, beta, use_R, n_exp, inv_wdp: as in :func:`force_pass`.
            work, work_dev: (nq,) out: specific work rates, W/kg.
            L: (nq, 3, 3) out: velocity gradient (entries beyond dim untouched).
            drho: (nq,) out: density rate, kg/(m^3 s).
            accumulate: add to the outputs instead of overwriting them.
            volume_rate: the density rate weighted by the neighbours' volumes and scaled by
                rho_i (a rate the particle's own density bounds, for large density ratios).
            query_scale, neighbour_scale: as in :func:`force_pass`: the stress work and
                the kinematic rates scaled, the viscous work not.
        """
        norm = kernel_norm(kind, dim)
        use_av = alpha > 0.0 or beta > 0.0
        viscous_work = use_av and do_work
        scale_query = query_scale.shape[0] > 0
        scale_neighbour = neighbour_scale.shape[0] > 0
        for i in prange(nq):
            if accumulate and offsets[i] == offsets[i + 1]:
                continue  # adds nothing (as in force_pass)
            # T = sum_j m_j F (vbar_j - vbar_i) (x) x_ij, U the same weighted by f^n,
            # G = sum_j (m_j/rho_j) F (v_j - v_i) (x) x_ij
            T00 = T01 = T02 = T10 = T11 = T12 = T20 = T21 = T22 = 0.0
            U00 = U01 = U02 = U10 = U11 = U12 = U20 = U21 = U22 = 0.0
            g00 = g01 = g02 = g10 = g11 = g12 = g20 = g21 = g22 = 0.0
            wv = 0.0
            dr = 0.0
            for k in range(offsets[i], offsets[i + 1]):
                j = np.uint64(indices[np.uint64(k)])  # unsigned: no wrap-around test
                d0 = xq[i, 0] - xn[j, 0]
                d1 = xq[i, 1] - xn[j, 1] if dim >= 2 else 0.0
                d2 = xq[i, 2] - xn[j, 2] if dim == 3 else 0.0
                r2 = d0 * d0 + d1 * d1 + d2 * d2
                hij = 0.5 * (hq[i] + hn[j])
                if r2 >= _SUPPORT2 * hij * hij:
                    continue
                # the force pass's relative velocity (the pair work's other half)
                o0 = voq[i, 0] - von[j, 0] if do_work else 0.0
                o1 = voq[i, 1] - von[j, 1] if do_work and dim >= 2 else 0.0
                o2 = voq[i, 2] - von[j, 2] if do_work and dim == 3 else 0.0
                # the viscosity with the force pass's velocities (its work)
                q, F, visc = _pair_terms(kind, dim, norm, r2, hij, viscous_work, alpha, beta,
                                         o0 * d0 + o1 * d1 + o2 * d2, 0.5 * (cq[i] + cn[j]),
                                         0.5 * (rhoq[i] + rhon[j]))
                mF = mn[j] * F
                mS = mF * neighbour_scale[j] if scale_neighbour else mF  # in the stress terms
                u0 = vn[j, 0] - vq[i, 0]
                u1 = vn[j, 1] - vq[i, 1] if dim >= 2 else 0.0
                u2 = vn[j, 2] - vq[i, 2] if dim == 3 else 0.0
                dr -= (mS / rhon[j] if volume_rate else mS) * (u0 * d0 + u1 * d1 + u2 * d2)
                if full_L:
                    vF = mS / rhon[j]
                    g00 += vF * u0 * d0
                    g01 += vF * u0 * d1
                    g02 += vF * u0 * d2
                    g10 += vF * u1 * d0
                    g11 += vF * u1 * d1
                    g12 += vF * u1 * d2
                    g20 += vF * u2 * d0
                    g21 += vF * u2 * d1
                    g22 += vF * u2 * d2
                if do_work:
                    # vbar_j - vbar_i
                    w0 = 0.5 * (u0 - o0)
                    w1 = 0.5 * (u1 - o1)
                    w2 = 0.5 * (u2 - o2)
                    T00 += mS * w0 * d0
                    T01 += mS * w0 * d1
                    T02 += mS * w0 * d2
                    T10 += mS * w1 * d0
                    T11 += mS * w1 * d1
                    T12 += mS * w1 * d2
                    T20 += mS * w2 * d0
                    T21 += mS * w2 * d1
                    T22 += mS * w2 * d2
                    if use_R:
                        fn = mS * _stress_factor(kind, dim, q, inv_wdp, n_exp)
                        U00 += fn * w0 * d0
                        U01 += fn * w0 * d1
                        U02 += fn * w0 * d2
                        U10 += fn * w1 * d0
                        U11 += fn * w1 * d1
                        U12 += fn * w1 * d2
                        U20 += fn * w2 * d0
                        U21 += fn * w2 * d1
                        U22 += fn * w2 * d2
                    if use_av:
                        wv -= 0.5 * visc * mF * (w0 * d0 + w1 * d1 + w2 * d2)
            if not accumulate:
                drho[i] = 0.0
                if do_work:
                    work[i] = 0.0
                    work_dev[i] = 0.0
                if full_L:
                    for a in range(3):
                        for b in range(3):
                            L[i, a, b] = 0.0
            f = query_scale[i] if scale_query else 1.0
            drho[i] += f * (rhoq[i] * dr if volume_rate else dr)
            if full_L:
                L[i, 0, 0] += f * g00
                if dim >= 2:
                    L[i, 0, 1] += f * g01
                    L[i, 1, 0] += f * g10
                    L[i, 1, 1] += f * g11
                if dim == 3:
                    L[i, 0, 2] += f * g02
                    L[i, 1, 2] += f * g12
                    L[i, 2, 0] += f * g20
                    L[i, 2, 1] += f * g21
                    L[i, 2, 2] += f * g22
            if do_work:
                wp = _contract(dim, Pq, i, T00, T11, T22, T01 + T10, T02 + T20, T12 + T21)
                tr = T00 + T11 + T22
                wr = 0.0
                if use_R:
                    wr = _contract(dim, Rq, i, U00, U11, U22, U01 + U10, U02 + U20,
                                   U12 + U21)
                work[i] += f * (wp + wr) + wv
                # P = -p/rho^2 I + S/rho^2: the deviatoric part adds back the pressure term
                work_dev[i] += f * (wp + pq[i] / (rhoq[i] * rhoq[i]) * tr)

    @jit
    def density_sum(nq, offsets, indices, xq, hq, xn, mn, hn, out):
        """out[i] += sum_j m_j W_ij over the listed neighbours j (no self term), i < nq."""
        norm = kernel_norm(kind, dim)
        for i in prange(nq):
            s = 0.0
            for k in range(offsets[i], offsets[i + 1]):
                j = indices[k]
                r2 = 0.0
                for a in range(dim):
                    r2 += (xq[i, a] - xn[j, a]) ** 2
                hij = 0.5 * (hq[i] + hn[j])
                s += mn[j] * norm / hij**dim * shape(kind, dim, math.sqrt(r2) / hij)
            out[i] += s

    return force_pass, material_pass, density_sum


#: The factors of a pass without scaled stress terms.
_UNSCALED = np.zeros(0)


def force_pass(kind, dim, *args, query_scale=None, neighbour_scale=None):
    """Momentum, conductivity and XSPH sums; see ``specialised(kind, dim)[0]``."""
    specialised(kind, dim)[0](*args, _UNSCALED if query_scale is None else query_scale,
                              _UNSCALED if neighbour_scale is None else neighbour_scale)


def material_pass(kind, dim, *args, query_scale=None, neighbour_scale=None):
    """Pair work and kinematic rates; see ``specialised(kind, dim)[1]``."""
    specialised(kind, dim)[1](*args, _UNSCALED if query_scale is None else query_scale,
                              _UNSCALED if neighbour_scale is None else neighbour_scale)


def density_sum(kind, dim, *args):
    """out[i] += sum_j m_j W_ij over listed neighbours; see ``specialised(kind, dim)[2]``."""
    specialised(kind, dim)[2](*args)


@njit(parallel=True, cache=True)
def moment_matrix(kind, dim, n, offsets, indices, x, m, rho, h, out):
    """out[i] = sum_j (m_j/rho_j) (x_j - x_i) (x) grad_i W_ij (the identity if consistent)."""
    norm = kernel_norm(kind, dim)
    for i in prange(n):
        for a in range(dim):
            for b in range(dim):
                out[i, a, b] = 0.0
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            r2 = 0.0
            for a in range(dim):
                r2 += (x[i, a] - x[j, a]) ** 2
            hij = 0.5 * (h[i] + h[j])
            _, F = _pair_kernel(kind, dim, norm, r2, hij)
            vol = m[j] / rho[j]
            for a in range(dim):
                for b in range(dim):
                    out[i, a, b] += vol * (x[j, a] - x[i, a]) * F * (x[i, b] - x[j, b])


@njit(inline="always")
def _gradient_sum(kind, dim, norm, i, offsets, indices, xq, hq, xn, mn, rhon, hn):
    """sum_j (m_j/rho_j) grad_i W_ij of query i over its listed neighbours j (the kernel's
    zeroth-order consistency: zero inside a body), as (g0, g1, g2)."""
    g0 = 0.0
    g1 = 0.0
    g2 = 0.0
    for k in range(offsets[i], offsets[i + 1]):
        j = indices[k]
        d0 = xq[i, 0] - xn[j, 0]
        d1 = xq[i, 1] - xn[j, 1] if dim >= 2 else 0.0
        d2 = xq[i, 2] - xn[j, 2] if dim == 3 else 0.0
        hij = 0.5 * (hq[i] + hn[j])
        _, F = _pair_kernel(kind, dim, norm, d0 * d0 + d1 * d1 + d2 * d2, hij)
        vF = mn[j] / rhon[j] * F
        g0 += vF * d0
        g1 += vF * d1
        g2 += vF * d2
    return g0, g1, g2


def _consistency_scale_form(kind, dim, off, ind, nb_off, nb_ind, x, h, m, rho, xs, ms, rhos,
                            hs, source_normal, lo, hi, scale):
    """scale[i] = -(g_real . n) / (g_src . n) within [lo, hi] for each particle i with
    source pairs (off, ind), from its kernel-gradient sums over its particle neighbours
    (g_real; list nb_off, nb_ind) and over its sources (g_src), n the sum of its sources'
    normals: along n the sources stand in for the body (across it, e.g. at a free lateral
    face, the particles' own sums are short of neighbours as any free surface is, which
    is not the sources' to mend). A particle whose sources pull along the surface only
    (level with it) keeps its scale."""
    norm = kernel_norm(kind, dim)
    for i in prange(off.shape[0] - 1):
        if off[i] == off[i + 1]:
            continue
        r0, r1, r2 = _gradient_sum(kind, dim, norm, i, nb_off, nb_ind, x, h, x, m, rho, h)
        s0, s1, s2 = _gradient_sum(kind, dim, norm, i, off, ind, x, h, xs, ms, rhos, hs)
        n0 = 0.0
        n1 = 0.0
        n2 = 0.0
        for k in range(off[i], off[i + 1]):
            n0 += source_normal[ind[k], 0]
            n1 += source_normal[ind[k], 1] if dim >= 2 else 0.0
            n2 += source_normal[ind[k], 2] if dim == 3 else 0.0
        real_n = r0 * n0 + r1 * n1 + r2 * n2
        src_n = s0 * n0 + s1 * n1 + s2 * n2
        src2 = s0 * s0 + s1 * s1 + s2 * s2
        normal2 = n0 * n0 + n1 * n1 + n2 * n2
        if abs(src_n) > 1e-6 * math.sqrt(src2 * normal2):
            scale[i] = min(hi, max(lo, -real_n / src_n))


_consistency_scale, _consistency_scale_serial = parallel_and_serial(_consistency_scale_form)
#: Below this many source pairs the factors are computed on one thread (a coupling
#: surface's few thousand pairs take less time than waking the threads).
_SERIAL_PAIRS = 4096


def consistency_scale(kind, dim, off, ind, nb_off, nb_ind, x, h, m, rho, xs, ms, rhos, hs,
                      source_normal, bounds):
    """The consistency factors of particles (x, h, m, rho; neighbour list nb_off, nb_ind)
    with sources (xs, ms, rhos, hs, source_normal) over their pairs (off, ind); see
    ``_consistency_scale_form``.

    Returns:
        (len(off) - 1,) factors, 1 for particles without source pairs.
    """
    scale = np.ones(off.shape[0] - 1)
    compute = _consistency_scale_serial if len(ind) < _SERIAL_PAIRS else _consistency_scale
    compute(kind, dim, off, ind, nb_off, nb_ind, x, h, m, rho, xs, ms, rhos, hs,
            source_normal, *bounds, scale)
    return scale


def summation_density(kind, dim, n, offsets, indices, x, m, h, out):
    """out[i] = sum_j m_j W_ij including the self term, for i < n."""
    out[:n] = m[:n] * kernel_norm(kind, dim) / h[:n] ** dim * shape(kind, dim, 0.0)
    density_sum(kind, dim, n, offsets, indices, x, h, x, m, h, out)

