"""SPH gas dynamics: Sod shock tube against the exact Riemann solution (verification.md §3)."""

import numpy as np
import pytest

from dolfinx_sph.sph.problems import SOD, sod_shock_tube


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
