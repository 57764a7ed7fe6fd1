"""Johnson-Cook damage: failure strain of the formula, then no shear and no tension."""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from dolfinx_sph.constants import ROOM_TEMPERATURE
from dolfinx_sph.materials import (J2, JohnsonCook, JohnsonCookDamage, LinearEOS, Material,
                                   MaterialState, MaterialTable, drive, steel_4340)

E, NU, Y = 70.0e9, 0.33, 0.3e9
K = E / (3 * (1 - 2 * NU))
G = E / (2 * (1 + NU))
RHO0 = 2700.0
DAMAGE = JohnsonCookDamage(D1=0.05, D2=0.5, D3=-1.5, D4=0.02, D5=0.5)


def damaged_material(strength=None):
    return Material("dam", RHO0, LinearEOS(K), strength or J2(G, Y), DAMAGE)


def one_point(mat):
    table = MaterialTable([mat])
    return table, MaterialState.create(table, [0])


def test_failure_in_simple_shear_at_zero_triaxiality():
    """Simple shear keeps rho = rho0, so p = 0 and sigma* = 0: eps_f = (D1 + D2)(1 + D4 ln)."""
    table, state = one_point(damaged_material())
    gdot, dt = 1.0e4, 2e-8
    L = np.zeros((3, 3))
    L[0, 1] = gdot
    out = drive(table, state, L, dt, 8000, record=("eps_p", "damage", "p", "S"))
    failed = np.argmax(out["damage"][:, 0] >= 1.0)
    assert failed > 0
    eps_f = DAMAGE.failure_strain(0.0, epsdot_p=gdot / math.sqrt(3.0))
    assert out["eps_p"][failed, 0] == pytest.approx(eps_f, rel=2e-2)
    assert np.all(out["p"][:, 0] == 0.0)
    assert np.all(out["S"][failed:, 0] == 0.0) and np.any(out["S"][failed - 1, 0] != 0.0)


def expected_failure_strain_uniaxial_tension(rate):
    """Plastic strain at failure under uniaxial-strain tension, J2 perfectly plastic.

    After yield (log strain eps_y = Y/(2G)) d eps_p = 2/3 d eps, p = K(exp(-eps) - 1),
    sigma* = -p/Y; D(eps) = int 2/3 d eps / eps_f(sigma*(eps)) reaches 1 at failure.
    """
    eps_y = Y / (2 * G)
    rate_p = 2.0 / 3.0 * rate

    def integrand(eps):
        triax = K * (1.0 - math.exp(-eps)) / Y
        return (2.0 / 3.0) / DAMAGE.failure_strain(triax, epsdot_p=rate_p)

    eps_fail = brentq(lambda x: quad(integrand, eps_y, x)[0] - 1.0, eps_y, 1.0, xtol=1e-12)
    return 2.0 / 3.0 * (eps_fail - eps_y)


def test_failure_in_uniaxial_strain_tension_then_no_tension():
    table, state = one_point(damaged_material())
    rate, dt = 1.0e3, 4e-9
    out = drive(table, state, np.diag([rate, 0.0, 0.0]), dt, 40000,
                record=("eps_p", "damage", "p", "S"))
    failed = np.argmax(out["damage"][:, 0] >= 1.0)
    assert failed > 0
    expected = expected_failure_strain_uniaxial_tension(rate)
    assert out["eps_p"][failed, 0] == pytest.approx(expected, rel=2e-2)
    assert out["p"][failed - 1, 0] < -1e9  # it was carrying GPa of tension
    assert np.all(out["p"][failed:, 0] == 0.0)
    assert np.all(out["S"][failed:, 0] == 0.0)
    assert np.all(out["eps_p"][failed:, 0] == out["eps_p"][failed, 0])
    # a failed point still resists compression
    drive(table, state, np.diag([-rate, 0.0, 0.0]), dt, 60000)
    assert state.rho[0] > RHO0 and state.p[0] > 0.0
    assert np.all(state.S == 0.0) and state.damage[0] == 1.0


def test_failure_with_johnson_cook_strength_and_temperature():
    """Thermal term: eps_f scales with (1 + D5 T*) at the temperature of the point."""
    jc = JohnsonCook(G, Y, 0.0, 1.0, 0.0, 1.0, T_melt=900.0, T_room=ROOM_TEMPERATURE,
                     cp=900.0, taylor_quinney=0.0)
    mat = damaged_material(jc)
    table = MaterialTable([mat])
    T_half = ROOM_TEMPERATURE + 0.5 * (900.0 - ROOM_TEMPERATURE)
    state = MaterialState.create(table, [0], T=T_half)
    gdot = 1.0e4
    L = np.zeros((3, 3))
    L[0, 1] = gdot
    out = drive(table, state, L, 2e-8, 10000, record=("eps_p", "damage"))
    failed = np.argmax(out["damage"][:, 0] >= 1.0)
    eps_f = DAMAGE.failure_strain(0.0, epsdot_p=gdot / math.sqrt(3.0), T_star=0.5)
    assert out["eps_p"][failed, 0] == pytest.approx(eps_f, rel=2e-2)


def test_no_failure_model_never_touches_damage():
    table, state = one_point(Material("j2", RHO0, LinearEOS(K), J2(G, Y)))
    state.damage[:] = 7.0  # sentinel
    drive(table, state, np.diag([2e3, 0.0, 0.0]), 1e-8, 3000)
    assert state.eps_p[0] > 0.02 and state.damage[0] == 7.0
    assert np.any(state.S[0] != 0.0) and state.p[0] < 0.0


def test_library_4340_failure_strain():
    """The 4340 set [JC85] at sigma* = 1/3, reference rate, room temperature."""
    dmg = steel_4340().failure
    assert dmg.failure_strain(1.0 / 3.0) == pytest.approx(0.05 + 3.44 * math.exp(-2.12 / 3),
                                                          rel=1e-14)
