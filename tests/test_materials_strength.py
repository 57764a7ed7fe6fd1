"""Strength models: yield surface, uniaxial strain, objectivity, Johnson-Cook return."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from dolfinx_sph.constants import ROOM_TEMPERATURE
from dolfinx_sph.materials import (J2, Elastic, JohnsonCook, LinearEOS, Material,
                                   MaterialState, MaterialTable, drive, elastic)

E, NU, Y = 70.0e9, 0.33, 0.3e9
K = E / (3 * (1 - 2 * NU))
G = E / (2 * (1 + NU))
RHO0 = 2700.0


def j2_material(H=0.0, name="j2"):
    return Material(name, RHO0, LinearEOS(K), J2(G, Y, H))


def jc_material(n, C=0.0, chi=0.0, m=1.0, name="jc"):
    return Material(name, RHO0, LinearEOS(K),
                    JohnsonCook(G, Y, 0.5e9, n, C, m, T_melt=900.0,
                                T_room=ROOM_TEMPERATURE, cp=900.0, taylor_quinney=chi))


def one_point(mat):
    table = MaterialTable([mat])
    return table, MaterialState.create(table, [0])


def von_mises(S):
    return np.sqrt(1.5 * np.einsum("...ij,...ij->...", S, S))


def test_j2_return_lands_on_yield_surface():
    H = 2.0e9
    table, state = one_point(j2_material(H))
    L = np.array([[-3e5, 1e5, 0.0], [4e4, 2e5, 0.0], [0.0, -7e4, 1e5]])
    drive(table, state, L, 1e-7, 3)  # strain ~0.1: far past yield in 3 steps
    assert state.eps_p[0] > 0.01
    assert von_mises(state.S[0]) == pytest.approx(Y + H * state.eps_p[0], rel=1e-10)
    assert np.trace(state.S[0]) == pytest.approx(0.0, abs=1e-6)


def test_jc_return_is_consistent_with_rate_term():
    """After a plastic step q = sigma_y(eps_p, d eps_p/dt, T) with the step's own rate."""
    mat = jc_material(0.4, C=0.05, chi=0.9)
    table, state = one_point(mat)
    T0 = state.T[0]
    dt = 1e-7
    L = np.diag([-1e5, 5e4, 5e4])
    out = drive(table, state, L, dt, 40, record=("eps_p",))
    deps = out["eps_p"][-1, 0] - out["eps_p"][-2, 0]
    assert deps > 0
    jc = mat.strength
    t_star = (state.T[0] - T0 - 0.9 * von_mises(state.S[0]) * deps / (RHO0 * jc.cp)) \
        / (jc.T_melt - jc.T_room)  # the return used the start-of-step temperature
    sy = ((jc.A + jc.B * state.eps_p[0] ** jc.n)
          * (1 + jc.C * math.log(max(deps / dt, 1.0))) * (1 - t_star ** jc.m))
    assert von_mises(state.S[0]) == pytest.approx(sy, rel=1e-10)


def test_jc_adiabatic_heating():
    """dT = chi sigma_y d eps_p / (rho cp) in every plastic step."""
    mat = jc_material(0.4, C=0.0, chi=0.9)
    table, state = one_point(mat)
    out = drive(table, state, np.diag([-1e5, 5e4, 5e4]), 1e-7, 60,
                record=("eps_p", "T", "S", "rho"))
    deps = np.diff(out["eps_p"][:, 0])
    dT = np.diff(out["T"][:, 0])
    expected = 0.9 * von_mises(out["S"][1:, 0]) * deps / (out["rho"][1:, 0] * 900.0)
    assert deps.sum() > 0.05
    np.testing.assert_allclose(dT, expected, rtol=1e-12, atol=1e-15)


def uniaxial_strain(mat, rate=-1e3, dstrain=2e-6, strain=0.02):
    """Compress along x (L = diag(rate, 0, 0)); returns log strain and sigma_xx."""
    table, state = one_point(mat)
    dt = dstrain / abs(rate)
    nsteps = int(round(strain / dstrain))
    out = drive(table, state, np.diag([rate, 0.0, 0.0]), dt, nsteps,
                record=("sigma", "eps_p"))
    eps = np.arange(nsteps + 1) * dstrain  # compressive log strain ln(rho/rho0)
    return eps, out["sigma"][:, 0, 0, 0], out["eps_p"][:, 0]


def analytic_sigma_xx(eps, H):
    """Exact uniaxial-strain path: p = K(rho/rho0 - 1), S_xx from the hypoelastic law."""
    eps_y = Y / (2 * G)
    p = K * np.expm1(eps)
    sxx = np.where(eps <= eps_y, -4.0 / 3.0 * G * eps,
                   -2.0 / 3.0 * (Y + H * 2 * G * (eps - eps_y) / (3 * G + H)))
    return -p + sxx


def test_hugoniot_elastic_limit():
    eps, sxx, eps_p = uniaxial_strain(j2_material())
    first_plastic = np.argmax(eps_p > 0)
    hel = (1 - NU) / (1 - 2 * NU) * Y
    assert abs(sxx[first_plastic]) == pytest.approx(hel, rel=1e-2)


@pytest.mark.parametrize("H", [0.0, 5.0e9])
def test_uniaxial_strain_stress_path(H):
    eps, sxx, _ = uniaxial_strain(j2_material(H))
    ref = analytic_sigma_xx(eps, H)
    hel = (1 - NU) / (1 - 2 * NU) * Y
    assert np.max(np.abs(sxx - ref)) < 1e-2 * hel
    # slopes: elastic K + 4G/3, plastic K + 4GH/(3(3G + H)); the EOS stiffens as
    # K exp(eps) in log strain, so K is taken at the middle of each fitted range
    eps_y = Y / (2 * G)
    for sel, dev in ((eps < 0.5 * eps_y, 4 * G / 3),
                     (eps > 2 * eps_y, 4 * G * H / (3 * (3 * G + H)))):
        slope = np.polyfit(eps[sel], -sxx[sel], 1)[0]
        k_mid = K * math.exp(0.5 * (eps[sel][0] + eps[sel][-1]))
        assert slope == pytest.approx(k_mid + dev, rel=1e-3)


def test_rigid_rotation_is_objective():
    table, state = one_point(elastic(RHO0, E, NU))
    S0 = np.array([[1.0, 0.4, -0.3], [0.4, -0.2, 0.7], [-0.3, 0.7, -0.8]]) * 1e8
    state.S[0] = S0
    axis = np.array([1.0, 2.0, 3.0]) / math.sqrt(14.0)
    omega = 1.0e4
    W = omega * np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]],
                          [-axis[1], axis[0], 0]])
    dt, nsteps = 1e-6, 500  # 5 rad in steps of 0.01 rad
    e0, p0 = state.e[0], state.p[0]
    drive(table, state, W, dt, nsteps)
    S = state.S[0]
    assert 0.5 * np.sum(S * S) == pytest.approx(0.5 * np.sum(S0 * S0), rel=1e-12)
    assert np.linalg.det(S) == pytest.approx(np.linalg.det(S0), rel=1e-11)
    assert state.e[0] == e0 and state.p[0] == p0
    R = Rotation.from_rotvec(axis * omega * dt * nsteps).as_matrix()
    np.testing.assert_allclose(S, R @ S0 @ R.T, atol=1e-4 * np.abs(S0).max())


def test_deviatoric_work_is_shear_energy():
    """Simple shear, elastic: e = tau^2 / (2 G rho) (rho constant, small strain)."""
    table, state = one_point(elastic(RHO0, E, NU))
    L = np.zeros((3, 3))
    L[0, 1] = 1e3
    drive(table, state, L, 1e-8, 200)  # gamma = 2e-3
    tau = state.S[0, 0, 1]
    assert tau == pytest.approx(G * 2e-3, rel=1e-5)
    assert state.e[0] == pytest.approx(np.sum(state.S[0] ** 2) / (4 * G * RHO0), rel=1e-5)


def test_plane_strain_keeps_szz():
    table, state = one_point(j2_material())
    L = np.zeros((3, 3))
    L[0, 0], L[1, 1], L[0, 1] = -2e3, 1e3, 5e2
    drive(table, state, L, 1e-7, 50)
    S = state.S[0]
    assert S[2, 2] != 0.0 and S[0, 2] == S[1, 2] == 0.0
    assert S[2, 2] == pytest.approx(-(S[0, 0] + S[1, 1]), rel=1e-12)


NONPROPORTIONAL = [np.diag([-2e4, 1e4, 1e4]), np.array([[0, 3e4, 0], [0, 0, 0], [0, 0, 0]]),
                   np.array([[1e4, 0, 2e4], [0, -1e4, 0], [-1e4, 0, 0]])]


def path(mat, dt=2e-8, nsteps=150):
    """Stress history of one point under three successive non-proportional loadings."""
    table, state = one_point(mat)
    hist = [drive(table, state, L, dt, nsteps, record=("S", "eps_p"))
            for L in NONPROPORTIONAL]
    return (np.concatenate([h["S"][1:, 0] for h in hist]),
            np.concatenate([h["eps_p"][1:, 0] for h in hist]))


def test_johnson_cook_linear_hardening_equals_j2():
    """JC with n = 1, C = 0, chi = 0 is J2 with Y0 = A, H = B: same return."""
    S_jc, ep_jc = path(jc_material(1.0))
    S_j2, ep_j2 = path(j2_material(0.5e9))
    assert ep_j2[-1] > 0.05
    np.testing.assert_allclose(S_jc, S_j2, rtol=0, atol=1e-10 * Y)
    np.testing.assert_allclose(ep_jc, ep_j2, rtol=1e-10)


def reference_power_law_path(n, dt=2e-8, nsteps=150):
    """Independent radial return for sigma_y = A + B eps_p^n (brentq), same kinematics."""
    A, B = Y, 0.5e9
    S = np.zeros((3, 3))
    ep = 0.0
    out_S, out_ep = [], []
    for L in NONPROPORTIONAL:
        D = 0.5 * (L + L.T)
        Dd = D - np.trace(D) / 3 * np.eye(3)
        Wh = 0.25 * dt * (L - L.T)
        Q = np.linalg.solve(np.eye(3) - Wh, np.eye(3) + Wh)
        for _ in range(nsteps):
            St = Q @ S @ Q.T + 2 * G * dt * Dd
            q = von_mises(St)
            if q > A + B * ep ** n:
                x = brentq(lambda x: q - 3 * G * x - (A + B * (ep + x) ** n), 0.0, q / (3 * G),
                           xtol=1e-16, rtol=1e-15)
                St *= (q - 3 * G * x) / q
                ep += x
            S = St
            out_S.append(S.copy())
            out_ep.append(ep)
    return np.array(out_S), np.array(out_ep)


@pytest.mark.parametrize("n", [0.26, 0.65])
def test_johnson_cook_power_law_equals_reference_return(n):
    S_jc, ep_jc = path(jc_material(n))
    S_ref, ep_ref = reference_power_law_path(n)
    assert ep_ref[-1] > 0.05
    np.testing.assert_allclose(S_jc, S_ref, rtol=0, atol=1e-6 * Y)
    np.testing.assert_allclose(ep_jc, ep_ref, rtol=1e-6)


def test_thermal_softening_and_melt():
    mat = jc_material(0.4, m=1.0)
    table = MaterialTable([mat])
    state = MaterialState.create(table, [0, 0, 0], T=[ROOM_TEMPERATURE, 596.575, 900.0])
    L = np.diag([-1e4, 5e3, 5e3])
    drive(table, state, L, 1e-7, 200)  # past yield
    q = von_mises(state.S)
    jc = mat.strength
    flow = jc.A + jc.B * state.eps_p ** jc.n
    assert q[0] == pytest.approx(flow[0], rel=1e-10)
    assert q[1] == pytest.approx(0.5 * flow[1], rel=1e-10)  # T* = 0.5, m = 1
    assert q[2] == 0.0  # molten: no deviatoric stress


def test_elastic_never_yields_and_fluid_has_no_stress():
    table = MaterialTable([Material("el", RHO0, LinearEOS(K), Elastic(G)),
                           Material("fluid", 1000.0, LinearEOS(2.2e9))])
    state = MaterialState.create(table, [0, 1])
    state.eps_p[:] = -1.0  # sentinel: must not be touched
    drive(table, state, np.diag([-1e2, 0, 0]), 1e-7, 100)  # log strain 1e-3
    assert state.S[0, 0, 0] == pytest.approx(-4 / 3 * G * 1e-3, rel=1e-12)
    assert np.all(state.eps_p == -1.0)
    assert np.all(state.S[1] == 0.0) and state.e[1] > 0.0  # volumetric work only
