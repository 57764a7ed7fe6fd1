"""Equations of state: pressure p(rho, e) and isentropic sound speed.

Specs (:class:`LinearEOS`, :class:`MieGruneisenEOS`, :class:`JWLEOS`, :class:`IdealGasEOS`)
are small immutable holders that validate their constants and pack them into a row of the
material table. The numba kernels below read that row.

Every sound speed is the isentropic one,
``c^2 = dp/drho|_e + (p / rho^2) dp/de|_rho``, from analytic derivatives, floored at
``SOUND_SPEED_MIN**2`` so that it is never zero, negative or NaN.
"""

import math
from dataclasses import dataclass
from typing import ClassVar

from numba import njit

from . import _checks
from .layout import (EOS_IDEAL_GAS, EOS_JWL, EOS_LINEAR, EOS_MIE_GRUNEISEN, IG_GAMMA,
                     JWL_A, JWL_B, JWL_OMEGA, JWL_R1, JWL_R2, KIND_EOS, LIN_K, MG_C0,
                     MG_GAMMA0, MG_S, P_PMIN, P_RHO0)

#: Smallest sound speed returned, m/s. Keeps c > 0 (e.g. an ideal gas at e = 0) so that
#: c never divides by zero or turns into NaN; far below any physical sound speed.
SOUND_SPEED_MIN = 1.0e-6

#: Smallest denominator 1 - (s - 1) mu of the Mie-Grueneisen Hugoniot. The fit diverges at
#: mu = 1/(s - 1) (about 3.5 rho0 for metals), far outside its range; the floor only keeps
#: the kernel finite if a point is crushed that far.
MG_DENOMINATOR_MIN = 1.0e-3


@dataclass(frozen=True)
class LinearEOS:
    """Linear EOS ``p = K (rho/rho0 - 1)``; sound speed ``sqrt(K/rho0)``.

    Args:
        K: bulk modulus, Pa.
    """

    K: float
    kind: ClassVar[int] = EOS_LINEAR

    def __post_init__(self):
        object.__setattr__(self, "K", _checks.positive("LinearEOS", "K", self.K, "Pa"))

    def pack(self, row):
        """Write the constants into one row of the parameter table."""
        row[LIN_K] = self.K


@dataclass(frozen=True)
class MieGruneisenEOS:
    """Mie-Grueneisen EOS on the linear shock Hugoniot ``Us = c0 + s up``.

    With ``mu = rho/rho0 - 1`` and ``Gamma rho = Gamma0 rho0``:
    compression (mu > 0) ``p = rho0 c0^2 mu (1 + (1 - Gamma0/2) mu) / (1 - (s-1) mu)^2
    + Gamma0 rho0 e``; tension ``p = rho0 c0^2 mu + Gamma0 rho0 e``.

    Args:
        c0: intercept of the Us-up fit (bulk sound speed), m/s.
        s: slope of the Us-up fit.
        gamma0: Grueneisen coefficient at the reference state.
    """

    c0: float
    s: float
    gamma0: float
    kind: ClassVar[int] = EOS_MIE_GRUNEISEN

    def __post_init__(self):
        owner = "MieGruneisenEOS"
        object.__setattr__(self, "c0", _checks.positive(owner, "c0", self.c0, "m/s"))
        object.__setattr__(self, "s", _checks.positive(owner, "s", self.s))
        object.__setattr__(self, "gamma0", _checks.nonnegative(owner, "gamma0", self.gamma0))

    def pack(self, row):
        """Write the constants into one row of the parameter table."""
        row[MG_C0] = self.c0
        row[MG_S] = self.s
        row[MG_GAMMA0] = self.gamma0


@dataclass(frozen=True)
class JWLEOS:
    """Jones-Wilkins-Lee EOS of detonation products.

    ``p = A (1 - w/(R1 V)) exp(-R1 V) + B (1 - w/(R2 V)) exp(-R2 V) + w rho e`` with
    ``V = rho0/rho``; the last term is ``w E / V`` with ``E = rho0 e`` the energy per unit
    initial volume. The kernel multiplies p by the burn fraction.

    Args:
        A: Pa.
        B: Pa.
        R1: dimensionless.
        R2: dimensionless.
        omega: Grueneisen coefficient of the products.
        e0: detonation energy per unit initial volume, J/m^3 (Pa); the initial specific
            energy of a point is ``e0 / rho0``.
        D_cj: Chapman-Jouguet detonation speed, m/s (for programmed burn).
        p_cj: Chapman-Jouguet pressure, Pa (for checks of the burn).
    """

    A: float
    B: float
    R1: float
    R2: float
    omega: float
    e0: float
    D_cj: float
    p_cj: float
    kind: ClassVar[int] = EOS_JWL

    def __post_init__(self):
        owner = "JWLEOS"
        for name, unit in (("A", "Pa"), ("B", "Pa"), ("R1", ""), ("R2", ""),
                           ("omega", ""), ("e0", "J/m^3"), ("D_cj", "m/s"), ("p_cj", "Pa")):
            object.__setattr__(self, name,
                               _checks.positive(owner, name, getattr(self, name), unit))

    def pack(self, row):
        """Write the constants into one row of the parameter table."""
        row[JWL_A] = self.A
        row[JWL_B] = self.B
        row[JWL_R1] = self.R1
        row[JWL_R2] = self.R2
        row[JWL_OMEGA] = self.omega


@dataclass(frozen=True)
class IdealGasEOS:
    """Ideal gas ``p = (gamma - 1) rho e``; sound speed ``sqrt(gamma p / rho)``.

    Args:
        gamma: ratio of specific heats, > 1.
    """

    gamma: float
    kind: ClassVar[int] = EOS_IDEAL_GAS

    def __post_init__(self):
        g = _checks.number("IdealGasEOS", "gamma", self.gamma)
        if g <= 1.0:
            raise ValueError(f"IdealGasEOS: gamma must be > 1, got {g:g}")
        object.__setattr__(self, "gamma", g)

    def pack(self, row):
        """Write the constants into one row of the parameter table."""
        row[IG_GAMMA] = self.gamma


@njit
def _mie_gruneisen(c0, s, gamma0, rho0, rho, e):
    """Pressure and c^2 of the Mie-Grueneisen EOS (analytic derivatives)."""
    mu = rho / rho0 - 1.0
    k0 = rho0 * c0 * c0
    if mu > 0.0:
        den = 1.0 - (s - 1.0) * mu
        if den < MG_DENOMINATOR_MIN:
            den = MG_DENOMINATOR_MIN
        a = 1.0 - 0.5 * gamma0
        num = mu * (1.0 + a * mu)
        ph = k0 * num / (den * den)
        # d/dmu [num / den^2] = num'/den^2 + 2 (s-1) num / den^3
        dph_dmu = k0 * ((1.0 + 2.0 * a * mu) / (den * den)
                        + 2.0 * (s - 1.0) * num / (den * den * den))
    else:
        ph = k0 * mu
        dph_dmu = k0
    p = ph + gamma0 * rho0 * e
    c2 = dph_dmu / rho0 + p / (rho * rho) * gamma0 * rho0
    return p, c2


@njit
def _jwl(A, B, R1, R2, w, rho0, rho, e):
    """Pressure and c^2 of the JWL EOS (analytic derivatives)."""
    V = rho0 / rho
    x1 = math.exp(-R1 * V)
    x2 = math.exp(-R2 * V)
    p = A * (1.0 - w / (R1 * V)) * x1 + B * (1.0 - w / (R2 * V)) * x2 + w * rho * e
    # d/dV of A (1 - w/(R V)) exp(-R V) = A exp(-R V) (w/(R V^2) + w/V - R)
    dp_dV = (A * x1 * (w / (R1 * V * V) + w / V - R1)
             + B * x2 * (w / (R2 * V * V) + w / V - R2))
    dp_drho = -dp_dV * V / rho + w * e  # dV/drho = -V/rho
    c2 = dp_drho + p / (rho * rho) * w * rho
    return p, c2


@njit
def eos_pressure_sound_speed(params, kinds, m, rho, e, burn):
    """Pressure and sound speed of material ``m`` at density ``rho`` and energy ``e``.

    The JWL pressure is multiplied by the burn fraction ``burn``; its sound speed is the
    one of the fully reacted products, so that a time step taken ahead of the burn front
    stays stable when the front arrives. The pressure cutoff ``p_min`` of the material
    is applied last.

    Args:
        params: (nmat, NPARAM) float64 parameter table.
        kinds: (nmat, 3) int64 kind table.
        m: material index.
        rho: density, kg/m^3 (> 0).
        e: specific internal energy, J/kg.
        burn: burn fraction in [0, 1] (only read by JWL).

    Returns:
        (p, c): pressure, Pa (positive in compression), and sound speed, m/s (> 0).
    """
    k = kinds[m, KIND_EOS]
    rho0 = params[m, P_RHO0]
    if k == EOS_LINEAR:
        K = params[m, LIN_K]
        p = K * (rho / rho0 - 1.0)
        c2 = K / rho0
    elif k == EOS_MIE_GRUNEISEN:
        p, c2 = _mie_gruneisen(params[m, MG_C0], params[m, MG_S], params[m, MG_GAMMA0],
                               rho0, rho, e)
    elif k == EOS_JWL:
        p, c2 = _jwl(params[m, JWL_A], params[m, JWL_B], params[m, JWL_R1],
                     params[m, JWL_R2], params[m, JWL_OMEGA], rho0, rho, e)
        p *= burn
    else:  # EOS_IDEAL_GAS
        gm1 = params[m, IG_GAMMA] - 1.0
        p = gm1 * rho * e
        c2 = gm1 * e + p / (rho * rho) * gm1 * rho
    # "not >" also catches NaN
    if not c2 > SOUND_SPEED_MIN * SOUND_SPEED_MIN:
        c2 = SOUND_SPEED_MIN * SOUND_SPEED_MIN
    pmin = params[m, P_PMIN]
    if p < pmin:
        p = pmin
    return p, math.sqrt(c2)


@njit
def eos_update(params, kinds, mat, rho, e, burn, p, c):
    """Fill ``p`` and ``c`` for a batch of points from the EOS (no strength, no damage).

    Args:
        params, kinds: material tables.
        mat: (N,) material index per point.
        rho, e, burn: (N,) state.
        p, c: (N,) output arrays, written in place.
    """
    for i in range(mat.shape[0]):
        p[i], c[i] = eos_pressure_sound_speed(params, kinds, mat[i], rho[i], e[i], burn[i])
