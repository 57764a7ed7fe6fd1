"""Deviatoric strength: hypoelastic (Jaumann), J2 with linear hardening, Johnson-Cook.

The Jaumann rate ``dS/dt = 2 G D' + W S - S W`` is integrated with the Hughes-Winget
rotation (Hughes & Winget, Int. J. Numer. Meth. Eng. 15 (1980) 1862-1867):
``S_rot = Q S Q^T`` with ``Q = (I - dt W/2)^-1 (I + dt W/2)``, which is exactly orthogonal,
so a rigid rotation leaves the stress invariants unchanged to round-off (forward Euler
would grow |S| by O(dt^2) per step). Then ``S_trial = S_rot + 2 G dt D'``; plastic
materials return ``S_trial`` radially to the von Mises surface.
"""

import math
from dataclasses import dataclass, field
from typing import ClassVar

from numba import njit

from . import _checks
from ..constants import JC_REFERENCE_STRAIN_RATE, TAYLOR_QUINNEY
from .layout import (J2_H, J2_Y0, JC_A, JC_B, JC_C, JC_CHI, JC_CP, JC_EPSDOT0, JC_M, JC_N,
                     JC_TMELT, JC_TROOM, P_G, STRENGTH_ELASTIC, STRENGTH_J2,
                     STRENGTH_JOHNSON_COOK)

#: Relative tolerance |f| <= JC_RTOL * q_trial on the Johnson-Cook consistency condition.
JC_RTOL = 1.0e-13
#: Iteration cap of the safeguarded Newton solve (it needs 3-8 in practice).
JC_MAX_ITER = 60


@dataclass(frozen=True)
class Elastic:
    """Hypoelastic strength with shear modulus ``G`` (Pa); never yields."""

    G: float
    kind: ClassVar[int] = STRENGTH_ELASTIC

    def __post_init__(self):
        object.__setattr__(self, "G", _checks.positive("Elastic", "G", self.G, "Pa"))

    def pack(self, row):
        """Write the constants into one row of the parameter table."""
        row[P_G] = self.G


@dataclass(frozen=True)
class J2:
    """Von Mises plasticity with linear isotropic hardening ``sigma_y = Y0 + H eps_p``.

    Args:
        G: shear modulus, Pa.
        Y0: initial yield stress, Pa.
        H: hardening modulus d sigma_y / d eps_p, Pa (0: perfect plasticity).
    """

    G: float
    Y0: float
    H: float = 0.0
    kind: ClassVar[int] = STRENGTH_J2

    def __post_init__(self):
        object.__setattr__(self, "G", _checks.positive("J2", "G", self.G, "Pa"))
        object.__setattr__(self, "Y0", _checks.positive("J2", "Y0", self.Y0, "Pa"))
        object.__setattr__(self, "H", _checks.nonnegative("J2", "H", self.H, "Pa"))

    def pack(self, row):
        """Write the constants into one row of the parameter table."""
        row[P_G] = self.G
        row[J2_Y0] = self.Y0
        row[J2_H] = self.H


@dataclass(frozen=True)
class JohnsonCook:
    """Johnson-Cook flow stress ``(A + B eps_p^n)(1 + C ln epsdot*)(1 - T*^m)``.

    ``epsdot* = max(epsdot_p / epsdot0, 1)`` (the log is not allowed to soften below the
    reference rate), ``T* = (T - T_room)/(T_melt - T_room)`` clipped to [0, 1]. The
    temperature rises adiabatically by ``chi sigma_y d eps_p / (rho cp)``.

    Args:
        G: shear modulus, Pa.
        A: initial yield stress, Pa.
        B: hardening coefficient, Pa.
        n: hardening exponent.
        C: strain-rate coefficient.
        m: thermal-softening exponent.
        T_melt: melting temperature, K.
        T_room: room (reference) temperature, K; also the initial temperature.
        cp: specific heat, J/(kg K).
        epsdot0: reference plastic strain rate, 1/s.
        taylor_quinney: fraction chi of plastic work turned into heat (keyword only;
            0 switches thermal softening off).
    """

    G: float
    A: float
    B: float
    n: float
    C: float
    m: float
    T_melt: float
    T_room: float
    cp: float
    epsdot0: float = JC_REFERENCE_STRAIN_RATE
    taylor_quinney: float = field(default=TAYLOR_QUINNEY, kw_only=True)
    kind: ClassVar[int] = STRENGTH_JOHNSON_COOK

    def __post_init__(self):
        owner = "JohnsonCook"
        checks = (("G", _checks.positive, "Pa"), ("A", _checks.positive, "Pa"),
                  ("B", _checks.nonnegative, "Pa"), ("n", _checks.positive, ""),
                  ("C", _checks.nonnegative, ""), ("m", _checks.positive, ""),
                  ("T_melt", _checks.positive, "K"), ("T_room", _checks.positive, "K"),
                  ("cp", _checks.positive, "J/(kg K)"), ("epsdot0", _checks.positive, "1/s"))
        for name, check, unit in checks:
            object.__setattr__(self, name, check(owner, name, getattr(self, name), unit))
        if self.T_melt <= self.T_room:
            raise ValueError(f"{owner}: T_melt must be > T_room = {self.T_room:g} K, "
                             f"got {self.T_melt:g}")
        object.__setattr__(self, "taylor_quinney", _checks.between(
            owner, "taylor_quinney", self.taylor_quinney, 0.0, 1.0))

    def pack(self, row):
        """Write the constants into one row of the parameter table."""
        row[P_G] = self.G
        row[JC_A] = self.A
        row[JC_B] = self.B
        row[JC_N] = self.n
        row[JC_C] = self.C
        row[JC_M] = self.m
        row[JC_TMELT] = self.T_melt
        row[JC_TROOM] = self.T_room
        row[JC_CP] = self.cp
        row[JC_EPSDOT0] = self.epsdot0
        row[JC_CHI] = self.taylor_quinney


@njit
def jaumann_trial(L, S, i, dt, G, Q, Dd, St):
    """Rotate ``S[i]`` objectively and add the elastic deviatoric increment.

    The batch arrays are indexed in place (no per-point views, which slowed the loop).

    Args:
        L: (N, 3, 3) velocity gradients.
        S: (N, 3, 3) deviatoric stresses at the start of the step (read only).
        i: point index.
        dt: time step, s.
        G: shear modulus, Pa.
        Q, Dd, St: (3, 3) scratch; on return ``Dd`` is D' = dev sym L[i] and ``St`` the
            trial stress ``Q S[i] Q^T + 2 G dt D'``.

    Returns:
        ``(Q S Q^T) : D'``, the start-of-step half of the deviatoric work rate.
    """
    # axial vector of dt W / 2
    a0 = 0.25 * dt * (L[i, 2, 1] - L[i, 1, 2])
    a1 = 0.25 * dt * (L[i, 0, 2] - L[i, 2, 0])
    a2 = 0.25 * dt * (L[i, 1, 0] - L[i, 0, 1])
    aa = a0 * a0 + a1 * a1 + a2 * a2
    f = 2.0 / (1.0 + aa)
    # Cayley transform of the skew A: Q = I + f (A + A^2), A^2 = a a^T - |a|^2 I
    Q[0, 0] = 1.0 + f * (a0 * a0 - aa)
    Q[1, 1] = 1.0 + f * (a1 * a1 - aa)
    Q[2, 2] = 1.0 + f * (a2 * a2 - aa)
    Q[0, 1] = f * (-a2 + a0 * a1)
    Q[1, 0] = f * (a2 + a0 * a1)
    Q[0, 2] = f * (a1 + a0 * a2)
    Q[2, 0] = f * (-a1 + a0 * a2)
    Q[1, 2] = f * (-a0 + a1 * a2)
    Q[2, 1] = f * (a0 + a1 * a2)
    trd = (L[i, 0, 0] + L[i, 1, 1] + L[i, 2, 2]) / 3.0
    for r in range(3):
        for s in range(3):
            Dd[r, s] = 0.5 * (L[i, r, s] + L[i, s, r])
        Dd[r, r] -= trd
    # St = Q S Q^T one row at a time: row r of Q S is (t0, t1, t2)
    work = 0.0
    for r in range(3):
        t0 = Q[r, 0] * S[i, 0, 0] + Q[r, 1] * S[i, 1, 0] + Q[r, 2] * S[i, 2, 0]
        t1 = Q[r, 0] * S[i, 0, 1] + Q[r, 1] * S[i, 1, 1] + Q[r, 2] * S[i, 2, 1]
        t2 = Q[r, 0] * S[i, 0, 2] + Q[r, 1] * S[i, 1, 2] + Q[r, 2] * S[i, 2, 2]
        for s in range(3):
            acc = t0 * Q[s, 0] + t1 * Q[s, 1] + t2 * Q[s, 2]
            St[r, s] = acc
            work += acc * Dd[r, s]
    g2dt = 2.0 * G * dt
    for r in range(3):
        for s in range(3):
            St[r, s] += g2dt * Dd[r, s]
    return work


@njit
def von_mises(S):
    """Equivalent stress ``sqrt(3/2 S:S)`` of a (3, 3) deviator."""
    ss = 0.0
    for r in range(3):
        for s in range(3):
            ss += S[r, s] * S[r, s]
    return math.sqrt(1.5 * ss)


@njit
def _scale(S, factor):
    for r in range(3):
        for s in range(3):
            S[r, s] *= factor


@njit
def j2_return(St, G, Y0, H, eps_p):
    """Closed-form radial return for linear hardening; scales ``St`` in place.

    Returns:
        The plastic strain increment (0 for an elastic step).
    """
    q = von_mises(St)
    sy = Y0 + H * eps_p
    if q <= sy:
        return 0.0
    deps = (q - sy) / (3.0 * G + H)
    _scale(St, (sy + H * deps) / q)
    return deps


@njit
def johnson_cook_flow(A, B, n, C, eps_p, deps, rate_scale, thermal):
    """Johnson-Cook flow stress and its derivative with respect to ``deps``.

    Args:
        A, B, n, C: Johnson-Cook constants.
        eps_p: plastic strain at the start of the step.
        deps: plastic strain increment of the step.
        rate_scale: ``1 / (dt epsdot0)``, so that ``epsdot* = deps * rate_scale``.
        thermal: ``1 - T*^m`` (held fixed over the step).

    Returns:
        (sigma_y, d sigma_y / d deps).
    """
    ep = eps_p + deps
    hard = A + B * ep ** n
    dhard = B * n * ep ** (n - 1.0) if ep > 0.0 else math.inf
    r = deps * rate_scale
    if r > 1.0:
        rate = 1.0 + C * math.log(r)
        drate = C / deps
    else:  # below the reference rate the log term is cut off at 0
        rate = 1.0
        drate = 0.0
    return hard * rate * thermal, (dhard * rate + hard * drate) * thermal


@njit
def johnson_cook_return(St, G, A, B, n, C, eps_p, rate_scale, thermal):
    """Consistent Johnson-Cook radial return; scales ``St`` in place.

    Solves ``q_trial - 3 G x = sigma_y(eps_p + x, x / dt, T)`` for the plastic increment
    ``x`` by Newton's method safeguarded by bisection on the bracket
    ``[0, (q_trial - sigma_y(eps_p, 0)) / (3 G)]`` (sigma_y does not decrease with x, so
    the root is inside it; starting at the upper end avoids the infinite slope of
    eps_p^n at eps_p = 0).

    Returns:
        (deps, sigma_y): plastic increment (0 for an elastic step) and the flow stress at
        the end of the step.
    """
    q = von_mises(St)
    sy0 = johnson_cook_flow(A, B, n, C, eps_p, 0.0, rate_scale, thermal)[0]
    if q <= sy0:
        return 0.0, sy0
    g3 = 3.0 * G
    lo = 0.0
    hi = (q - sy0) / g3
    x = hi
    for _ in range(JC_MAX_ITER):
        sy, dsy = johnson_cook_flow(A, B, n, C, eps_p, x, rate_scale, thermal)
        f = q - g3 * x - sy
        if abs(f) <= JC_RTOL * q:
            break
        if f > 0.0:
            lo = x
        else:
            hi = x
        xn = x + f / (g3 + dsy)
        if not lo < xn < hi:  # Newton left the bracket (or dsy was infinite): bisect
            xn = 0.5 * (lo + hi)
        if xn == x:
            break
        x = xn
    _scale(St, (q - g3 * x) / q)
    return x, q - g3 * x


@njit
def homologous_temperature(T, T_room, T_melt):
    """``T* = (T - T_room)/(T_melt - T_room)`` clipped to [0, 1]."""
    ts = (T - T_room) / (T_melt - T_room)
    return min(max(ts, 0.0), 1.0)
