"""SPH gas dynamics: Sod shock tube against the exact Riemann solution (verification.md §3)."""

import numpy as np
import pytest

from dolfinx_sph.sph.problems import NOH, SOD, noh_1d, sod_shock_tube


def _crossing(x, f, level, lo, hi):
    m = (x > lo) & (x < hi)
    xs, fs = x[m], f[m]
    k = np.nonzero((fs[:-1] - level) * (fs[1:] - level) <= 0.0)[0]
    assert k.size >= 1
    i = k[-1]
    return xs[i] + (level - fs[i]) * (xs[i + 1] - xs[i]) / (fs[i + 1] - fs[i])


@pytest.fixture(scope="module")
def sod():
    setup = sod_shock_tube(n_left=200)
    solver = setup.solver()
    solver.run(setup.t_end)
    ps = solver.ps
    gas = ps.flags[: ps.n_owned] == 0
    order = np.argsort(ps.x[gas, 0])
    return (ps.x[gas, 0][order], ps.rho[gas][order], ps.p[gas][order],
            ps.v[gas, 0][order], setup.info)


def test_sod_waves_and_plateaus(sod):
    x, rho, p, u, info = sod
    s = SOD
    x_shock = _crossing(x, rho, 0.5 * (s["rho_star_r"] + s["rho_r"]), 0.75, 0.95)
    x_contact = _crossing(x, rho, 0.5 * (s["rho_star_l"] + s["rho_star_r"]), 0.6, 0.78)
    assert abs(x_shock - s["x_shock"]) < 2.0 * info["dx_right"]
    dx_contact = info["dx_left"] * s["rho_l"] / s["rho_star_l"]
    assert abs(x_contact - s["x_contact"]) < 2.0 * dx_contact
    left = (x > 0.52) & (x < 0.66)
    right = (x > 0.72) & (x < 0.82)
    assert rho[left].mean() == pytest.approx(s["rho_star_l"], rel=0.03)
    assert rho[right].mean() == pytest.approx(s["rho_star_r"], rel=0.03)
    assert p[left | right].mean() == pytest.approx(s["p_star"], rel=0.03)
    assert u[left | right].mean() == pytest.approx(s["u_star"], rel=0.03)


def test_noh_post_shock_density_and_energy():
    """1-D Noh (verification.md §3): rho = 4 behind the shock at x = t/3, rho0 ahead.

    The wall-heating region (the inner third of the shocked gas, |x| < t/9) and the
    smeared shock front (within 2 h of it) are excluded from the plateau check.
    """
    setup = noh_1d()
    solver = setup.solver()
    e0 = solver.kinetic_energy() + solver.internal_energy()
    solver.run(setup.t_end)
    ps = solver.ps
    x = np.abs(ps.x[:, 0])
    x_shock = NOH["shock_speed"] * setup.t_end
    h = float(ps.h.max())
    plateau = (x > x_shock / 3.0) & (x < x_shock - 2.0 * h)
    assert plateau.sum() >= 20
    assert np.abs(ps.rho[plateau] / NOH["rho_post"][1] - 1.0).max() < 0.05
    assert ps.rho[plateau].mean() == pytest.approx(NOH["rho_post"][1], rel=0.01)
    ahead = (x > x_shock + 4.0 * h) & (x < x.max() - 2.0 * h)  # away from the free ends
    assert np.abs(ps.rho[ahead] - NOH["rho0"]).max() < 0.01
    # the shocked gas is at rest with e = u0^2/2 (all kinetic energy turned into heat)
    assert np.abs(ps.v[plateau, 0]).max() < 0.02
    assert ps.e[plateau].mean() == pytest.approx(0.5 * NOH["u0"] ** 2, rel=0.01)
    # shock front: half-way density crossing within one initial spacing of t/3
    right = np.argsort(ps.x[:, 0])
    right = right[ps.x[right, 0] > 0.0]
    level = 0.5 * (NOH["rho_post"][1] + NOH["rho0"])
    x_front = _crossing(ps.x[right, 0], ps.rho[right], level, 0.1, 0.4)
    assert abs(x_front - x_shock) < setup.info["dx"]
    # the pair work is the exact counterpart of the pair forces
    e1 = solver.kinetic_energy() + solver.internal_energy()
    assert abs(e1 - e0) <= 1e-12 * e0
