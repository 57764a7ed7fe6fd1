"""The one constitutive update shared by FE quadrature points and SPH particles.

See docs/architecture.md, "The material-point contract". The caller has already advanced
``rho`` and the volumetric part of ``e``; :func:`update_points` does the rest.
"""

import numpy as np
from numba import njit, prange

from .._jit import claim
from .eos import eos_pressure_sound_speed
from .failure import jc_failure_strain
from .layout import (FAILURE_JOHNSON_COOK, FAILURE_NONE, J2_H, J2_Y0, JC_A, JC_B, JC_C,
                     JC_CHI, JC_CP, JC_EPSDOT0, JC_M, JC_N, JC_TMELT, JC_TROOM,
                     KIND_FAILURE, KIND_STRENGTH, P_G, STRENGTH_J2, STRENGTH_JOHNSON_COOK,
                     STRENGTH_NONE)
from .strength import (homologous_temperature, j2_return, jaumann_trial,
                       johnson_cook_return, von_mises)

#: Points per parallel chunk: the 3x3 scratch arrays are allocated once per chunk, so the
#: point loop itself never allocates.
CHUNK = 256


@njit(inline="always")
def update_point(params, kinds, i, L, dt, rho, e, S, p, c, eps_p, T, damage, burn, mat,
                 Q, Dd, St):
    """Advance point ``i`` by one step (see :func:`update_points`).

    The batch arrays are indexed in place, without per-point views or slice assignments,
    which measurably slowed the loop. Inlined into its callers' loops (numba IR): called
    from inside a parallel loop, the call with its 18 arrays cost more than the update of
    an elastic point (benchmarks/sph_step.py, docs/sph.md "Performance").
    """
    m = mat[i]
    ks = kinds[m, KIND_STRENGTH]
    kf = kinds[m, KIND_FAILURE]
    failed = kf != FAILURE_NONE and damage[i] >= 1.0
    if failed:
        for r in range(3):
            for s in range(3):
                S[i, r, s] = 0.0
    elif ks != STRENGTH_NONE:
        G = params[m, P_G]
        work_old = jaumann_trial(L, S, i, dt, G, Q, Dd, St)
        deps = 0.0
        t_star = 0.0
        if ks == STRENGTH_J2:
            deps = j2_return(St, G, params[m, J2_Y0], params[m, J2_H], eps_p[i])
        elif ks == STRENGTH_JOHNSON_COOK:
            # temperature held at its start-of-step value during the return
            t_star = homologous_temperature(T[i], params[m, JC_TROOM], params[m, JC_TMELT])
            thermal = 1.0 - t_star ** params[m, JC_M]
            deps, sy = johnson_cook_return(St, G, params[m, JC_A], params[m, JC_B],
                                           params[m, JC_N], params[m, JC_C], eps_p[i],
                                           1.0 / (dt * params[m, JC_EPSDOT0]), thermal)
            T[i] += params[m, JC_CHI] * sy * deps / (rho[i] * params[m, JC_CP])
        work_new = 0.0
        for r in range(3):
            for s in range(3):
                work_new += St[r, s] * Dd[r, s]
        # deviatoric work with the mid-step stress 0.5 (Q S Q^T + S_new) : D'
        e[i] += 0.5 * (work_old + work_new) * dt / rho[i]
        keep = 1.0
        if deps > 0.0:
            eps_p[i] += deps
            if kf == FAILURE_JOHNSON_COOK:
                seq = von_mises(St)
                triax = -p[i] / seq if seq > 0.0 else 0.0
                damage[i] += deps / jc_failure_strain(params, m, triax, deps, dt, t_star)
                if damage[i] >= 1.0:
                    damage[i] = 1.0
                    failed = True
                    keep = 0.0
        for r in range(3):
            for s in range(3):
                S[i, r, s] = keep * St[r, s]
    p[i], c[i] = eos_pressure_sound_speed(params, kinds, m, rho[i], e[i], burn[i])
    if failed and p[i] < 0.0:
        p[i] = 0.0


def _update_points(params, kinds, mat, L, dt, rho, e, S, p, c, eps_p, T, damage, burn):
    """Advance a batch of material points by one explicit step, in place.

    Per point: objective (Hughes-Winget) Jaumann update of ``S`` with D = sym L and
    W = skew L, plastic return if the material has plasticity, deviatoric work
    ``S_mid : D' dt / rho`` into ``e``, plastic heating into ``T`` (Johnson-Cook), damage
    growth and failure (S = 0, p >= 0 from then on), then ``p`` and ``c`` from the EOS at
    the new (rho, e), the JWL pressure scaled by ``burn``. Each point reads only its own
    material's kinds, so an elastic point never enters a plastic return and a point
    without failure never touches ``damage``. The damage triaxiality uses the incoming
    ``p`` (the pressure at the start of the step).

    Args:
        params: (nmat, NPARAM) float64 from MaterialTable.
        kinds: (nmat, 3) int64 from MaterialTable.
        mat: (N,) int32 material index per point.
        L: (N, 3, 3) velocity gradient at mid-step, 1/s (2-D: third row/column zero).
        dt: time step, s (> 0).
        rho: (N,) density already advanced to the end of the step, kg/m^3 (read only).
        e: (N,) specific internal energy, J/kg, with the volumetric work already added.
        S: (N, 3, 3) deviatoric Cauchy stress, Pa.
        p: (N,) pressure, Pa; in: start of step, out: end of step.
        c: (N,) bulk sound speed, m/s (out).
        eps_p: (N,) equivalent plastic strain.
        T: (N,) temperature, K.
        damage: (N,) Johnson-Cook damage in [0, 1].
        burn: (N,) burn fraction in [0, 1] (read only).

    ``update_points`` runs the chunks on numba threads; ``update_points_serial`` is the
    same code on one thread, for small batches (the thread launch costs tens of
    microseconds) and for callers already inside a parallel region.
    """
    n = mat.shape[0]
    nchunk = (n + CHUNK - 1) // CHUNK
    # the threads claim the chunks in turn (the first iteration each thread runs takes
    # them until none is left): the plastic points near an impact cost more than the
    # elastic ones, and a static split would give them all to one thread
    claimed = np.zeros(1, dtype=np.int64)
    for _ in prange(nchunk):
        ch = claim(claimed, 0)
        if ch < nchunk:
            Q, Dd, St = _scratch()
            while ch < nchunk:
                _update_range(ch * CHUNK, min(n, (ch + 1) * CHUNK), params, kinds, mat, L, dt,
                              rho, e, S, p, c, eps_p, T, damage, burn, Q, Dd, St)
                ch = claim(claimed, 0)


@njit(cache=True)
def update_points_serial(params, kinds, mat, L, dt, rho, e, S, p, c, eps_p, T, damage, burn):
    """:func:`update_points` on the calling thread (same arguments, same bits)."""
    Q, Dd, St = _scratch()
    _update_range(0, mat.shape[0], params, kinds, mat, L, dt, rho, e, S, p, c, eps_p, T,
                  damage, burn, Q, Dd, St)


@njit(inline="always")
def _scratch():
    """The 3x3 work arrays of :func:`update_point`: rotation, D', trial stress."""
    return np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))


@njit(cache=True)
def _update_range(start, stop, params, kinds, mat, L, dt, rho, e, S, p, c, eps_p, T, damage,
                  burn, Q, Dd, St):
    """:func:`update_point` for the points start <= i < stop.

    A function of its own, with the work arrays passed in: the same loop compiled in a
    function that allocated them itself ran 4x slower (3.0-3.9 ms for the rings' 17 600
    elastic points against 0.75-0.9 ms, one thread, numba 0.56; why, is not known). The
    parallel build, whose loop body numba outlines, was never slowed.
    """
    for i in range(start, stop):
        update_point(params, kinds, i, L, dt, rho, e, S, p, c, eps_p, T, damage, burn, mat,
                     Q, Dd, St)


# cached: the whole material library inlined takes seconds to compile, which every
# process paid at its first step (the quick 2-D seed impact's matching run: 16.9 s of
# steps, 3.0 s cached; docs/materials.md)
update_points = njit(parallel=True, cache=True)(_update_points)
