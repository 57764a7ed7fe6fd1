"""Equations of state: reference values, Hugoniot, sound speeds, cutoff, floors."""

import math

import numpy as np
import pytest

from dolfinx_sph.materials import (SOUND_SPEED_MIN, IdealGasEOS, JWLEOS, LinearEOS,
                                   Material, MaterialState, MaterialTable, MieGruneisenEOS,
                                   al6061_t6, comp_b, eos_pressure_sound_speed,
                                   hmx_jo9159_proxy, tnt)


def pc(mat, rho, e, burn=1.0):
    table = MaterialTable([mat])
    return eos_pressure_sound_speed(table.params, table.kinds, 0, rho, e, burn)


@pytest.mark.parametrize("factory, p_ref", [(tnt, 8.43e9), (comp_b, 11.92e9)])
def test_jwl_at_reference_volume(factory, p_ref):
    """materials.md [C]: p(V = 1, E = E0) = 8.43 GPa (TNT), 11.92 GPa (Comp B)."""
    mat = factory()
    p, _ = pc(mat, mat.rho0, mat.eos.e0 / mat.rho0)
    assert p == pytest.approx(p_ref, rel=5e-3)


def test_jwl_burn_scales_pressure_not_sound_speed():
    mat = tnt()
    e = mat.eos.e0 / mat.rho0
    p1, c1 = pc(mat, 1.2 * mat.rho0, e, 1.0)
    p4, c4 = pc(mat, 1.2 * mat.rho0, e, 0.25)
    assert p4 == pytest.approx(0.25 * p1, rel=1e-14)
    assert c4 == c1


def test_jwl_initial_state_energy():
    """MaterialState starts an explosive at e = e0/rho0, so p = p(V = 1, E0)."""
    table = MaterialTable([tnt()])
    state = MaterialState.create(table, [0, 0])
    assert state.e == pytest.approx(6.0e9 / 1630.0, rel=1e-14)
    assert state.p == pytest.approx(8.43e9, rel=5e-3)


@pytest.mark.parametrize("up", [50.0, 300.0, 1000.0, 2500.0, 4000.0])
def test_mie_gruneisen_on_its_hugoniot(up):
    """On Us = c0 + s up with e = up^2/2 the EOS returns the Rankine-Hugoniot p."""
    mat = al6061_t6()
    rho0, c0, s = mat.rho0, mat.eos.c0, mat.eos.s
    us = c0 + s * up
    p, _ = pc(mat, rho0 * us / (us - up), 0.5 * up * up)
    assert p == pytest.approx(rho0 * us * up, rel=1e-10)


def test_mie_gruneisen_tension_branch_and_reference_state():
    mat = al6061_t6()
    rho0, c0, g0 = mat.rho0, mat.eos.c0, mat.eos.gamma0
    p, c = pc(mat, rho0, 0.0)
    assert p == 0.0 and c == pytest.approx(c0, rel=1e-14)
    rho, e = 0.95 * rho0, 2.0e4
    p, _ = pc(mat, rho, e)
    assert p == pytest.approx(rho0 * c0 ** 2 * (rho / rho0 - 1.0) + g0 * rho0 * e, rel=1e-13)


def test_linear_and_ideal_gas_values():
    lin = Material("lin", 1000.0, LinearEOS(2.2e9))
    p, c = pc(lin, 1010.0, 5.0)
    assert p == pytest.approx(2.2e9 * 0.01, rel=1e-12)
    assert c == pytest.approx(math.sqrt(2.2e9 / 1000.0), rel=1e-14)
    gas = Material("gas", 1.0, IdealGasEOS(1.4))
    p, c = pc(gas, 0.5, 2.5)
    assert p == pytest.approx(0.4 * 0.5 * 2.5, rel=1e-14)
    assert c == pytest.approx(math.sqrt(1.4 * p / 0.5), rel=1e-14)


def _isentropic_c2(mat, rho, e, burn=1.0):
    """c^2 = dp/drho along de = p/rho^2 drho, central differences (O(h^2))."""
    p, _ = pc(mat, rho, e, burn)
    h = 1e-5 * rho
    de = p / rho ** 2 * h
    return (pc(mat, rho + h, e + de, burn)[0] - pc(mat, rho - h, e - de, burn)[0]) / (2 * h)


SOUND_SPEED_CASES = [
    ("linear", Material("lin", 2700.0, LinearEOS(70e9)), 1.03, 1.0e3),
    ("MG compression", al6061_t6(), 1.25, 4.0e5),
    ("MG tension", al6061_t6(), 0.93, 3.0e4),
    ("JWL V=1", tnt(), 1.0, None),
    ("JWL V=0.8", tnt(), 1.25, None),
    ("JWL V=3", comp_b(), 1.0 / 3.0, None),
    ("JWL V=8", hmx_jo9159_proxy(), 1.0 / 8.0, 2.0e6),
    ("ideal gas", Material("gas", 1.2, IdealGasEOS(5.0 / 3.0)), 3.0, 2.0e5),
]


@pytest.mark.parametrize("label, mat, ratio, e", SOUND_SPEED_CASES,
                         ids=[case[0] for case in SOUND_SPEED_CASES])
def test_sound_speed_is_isentropic_derivative(label, mat, ratio, e):
    e = mat.e_initial if e is None else e
    rho = ratio * mat.rho0
    _, c = pc(mat, rho, e)
    assert c ** 2 == pytest.approx(_isentropic_c2(mat, rho, e), rel=1e-7)


def test_sound_speed_floor_never_nan():
    gas = Material("gas", 1.0, IdealGasEOS(1.4))
    for e in (0.0, -10.0, float("nan")):
        c = pc(gas, 1.0, e)[1]
        assert c == SOUND_SPEED_MIN
    mat = tnt()
    assert pc(mat, mat.rho0, mat.e_initial, 0.0)[1] > 1000.0
    # Mie-Grueneisen crushed past the pole of its Hugoniot fit stays finite
    al = al6061_t6()
    p, c = pc(al, 4.0 * al.rho0, 0.0)
    assert np.isfinite(p) and np.isfinite(c) and p > 0


def test_pressure_cutoff():
    mat = Material("lin", 1000.0, LinearEOS(2.0e9), p_min=-1.0e7)
    assert pc(mat, 900.0, 0.0)[0] == -1.0e7  # uncut: -2e8
    assert pc(mat, 999.0, 0.0)[0] == pytest.approx(-2.0e6, rel=1e-12)
    assert pc(mat, 1100.0, 0.0)[0] == pytest.approx(2.0e8, rel=1e-12)


def test_eos_jwl_spec_keeps_cj_data():
    eos = JWLEOS(A=1e11, B=1e9, R1=4.0, R2=1.0, omega=0.3, e0=7e9, D_cj=7000.0, p_cj=2e10)
    assert (eos.D_cj, eos.p_cj) == (7000.0, 2e10)
    assert MieGruneisenEOS(4000, 1.5, 2).c0 == 4000.0
