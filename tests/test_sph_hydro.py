"""SPH gas dynamics: Sod shock tube against the exact Riemann solution (verification.md §3)."""

import numpy as np
import pytest

from mpi4py import MPI

from dolfinx_sph.sph.kernels import SUPPORT
from dolfinx_sph.sph.problems import NOH, SOD, noh_1d, noh_2d, sod_shock_tube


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


def test_every_force_pass_has_every_pair_while_h_evolves():
    """Sod evolves h after the step's list check (its first step most: the initial h
    does not match the summation density): every force pass must still find every pair
    within the support (a brute-force search; it missed pairs before the check was
    repeated for evolving h)."""
    setup = sod_shock_tube(n_left=80, n_wall=4)
    solver = setup.solver()
    nb = solver.neighbours
    for _ in range(40):
        solver.compute_forces()
        ps = solver.ps
        n = ps.n_owned
        x, h = ps.x[:, 0], ps.h
        inside = np.abs(x[:n, None] - x[None, :]) < 0.5 * SUPPORT * (h[:n, None] + h[None, :])
        np.fill_diagonal(inside, False)
        rows, cols = np.nonzero(inside)
        upper = {(i, j) for i, j in zip(rows, cols) if j > i}
        half = {(i, int(j)) for i in range(n)
                for j in nb.half_indices[nb.half_offsets[i]:nb.half_offsets[i + 1]]}
        assert upper <= half
        dt = solver.stable_dt()
        solver.kick_drift(dt)
        solver.update_material(dt)
    assert nb.n_filters > nb.n_builds  # the half list was filtered on its own too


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



@pytest.mark.slow
@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="symmetry planes: a serial set-up")
def test_noh_2d_post_shock_density_and_energy():
    """2-D Noh (verification.md §3): rho = 16 behind the shock at r = t/3, rho0 (1 + t/r)
    ahead of it, on a quarter disk between two symmetry planes.

    Wall heating reaches further from the axis than in 1-D: the inner half of the shocked
    gas (r < t/6) is left out of the plateau check, as is the smeared front (within 2 h).
    """
    setup = noh_2d()
    solver = setup.solver()
    e0 = solver.kinetic_energy() + solver.internal_energy()
    solver.run(setup.t_end)
    ps = solver.ps
    no = ps.n_owned
    r = np.linalg.norm(ps.x[:no], axis=1)
    rho = ps.rho[:no]
    r_shock = NOH["shock_speed"] * setup.t_end
    h = float(ps.h.max())
    plateau = (r > 0.5 * r_shock) & (r < r_shock - 2.0 * h)
    assert plateau.sum() >= 1000
    assert np.abs(rho[plateau] / NOH["rho_post"][2] - 1.0).max() < 0.05
    assert ps.e[:no][plateau].mean() == pytest.approx(0.5 * NOH["u0"] ** 2, rel=0.02)
    assert np.abs(ps.v[:no][plateau]).max() < 0.02
    # ahead of the shock and inside the disk's edge (at 1 - u0 t): the converging inflow
    r_edge = 1.0 - NOH["u0"] * setup.t_end
    ahead = (r > r_shock + 3.0 * h) & (r < r_edge - 3.0 * h)
    exact = NOH["rho0"] * (1.0 + NOH["u0"] * setup.t_end / r[ahead])
    assert np.abs(rho[ahead] / exact - 1.0).max() < 0.01
    # the front: the radial profile's half-way crossing within two spacings of t/3 (the
    # 2-D front's smearing puts it one spacing out)
    dx = setup.info["dx"]
    edges = np.arange(0.75 * r_shock, 1.25 * r_shock, dx)
    profile = np.array([rho[(r >= a) & (r < a + dx)].mean() for a in edges])
    level = 0.5 * (NOH["rho_post"][2] + NOH["rho0"] * (1.0 + 1.0 / NOH["shock_speed"]))
    r_front = _crossing(edges + 0.5 * dx, profile, level, 0.75 * r_shock, 1.25 * r_shock)
    assert abs(r_front - r_shock) < 2.0 * dx
    # the mirror images' pair work is the exact counterpart of their forces too
    e1 = solver.kinetic_energy() + solver.internal_energy()
    assert abs(e1 - e0) <= 1e-12 * e0

def _expanding_slab(h_max_factor):
    """A 1-D slab of ideal gas (gamma 1.4) at rest, free at both ends, expanding into
    vacuum with evolving h for 5 crossing times of a spacing at the sound speed."""
    from dolfinx_sph.materials import Material, MaterialTable
    from dolfinx_sph.materials.eos import IdealGasEOS
    from dolfinx_sph.sph import SPHSolver, box

    gas = Material("gas", 1.0, IdealGasEOS(gamma=1.4))
    dx = 0.01
    ps = box([0.0], [1.0], dx, gas.rho0, e0=2.5e5)  # p = 1e5 Pa, c = 374 m/s
    h0 = float(ps.h.max())
    h_max = None if h_max_factor is None else h_max_factor * h0
    solver = SPHSolver(ps, MaterialTable([gas]), evolve_h=True, h_max=h_max)
    energy0 = solver.kinetic_energy() + solver.internal_energy()
    solver.run(40 * dx / 374.0)
    energy = solver.kinetic_energy() + solver.internal_energy()
    return solver.ps, h0, h_max, energy / energy0 - 1.0


def test_h_max_bounds_the_smoothing_length_of_a_gas_expanding_into_vacuum(record_property):
    """Without the bound the edge particles' h grows past 40 h0 in the run (their support
    spans the slab); with h_max = 2 h0 no h exceeds it and the edge particles sit at it,
    every density stays positive, the energy K + U is conserved to round-off as without
    the bound (the pair work does not depend on h), the interior beyond the rarefaction
    head (c0 t = 0.4 m from the edges) stays at rest at rho0, and the edge still runs out
    faster than c0 (the bound slows it: 590 against 930 m/s, exact 2 c0 / (gamma - 1) =
    1870 m/s; the capped particles lose their neighbours)."""
    free, h0, _, drift_free = _expanding_slab(None)
    assert free.h[:free.n_owned].max() > 40.0 * h0
    ps, h0, h_max, drift = _expanding_slab(2.0)
    n = ps.n_owned
    record_property("h_max_over_h0_without_bound", float(free.h[:free.n_owned].max() / h0))
    record_property("edge_velocity_without_bound", float(free.v[:free.n_owned, 0].max()))
    record_property("edge_velocity_with_bound", float(ps.v[:n, 0].max()))
    assert ps.h[:n].max() <= h_max * (1.0 + 1e-15)
    assert np.isclose(ps.h[:n].max(), h_max)
    assert (ps.rho[:n] > 0.0).all()
    assert abs(drift) < 1e-10 and abs(drift_free) < 1e-10
    centre = np.abs(ps.x[:n, 0] - 0.5) < 0.05
    assert ps.rho[:n][centre].mean() == pytest.approx(1.0, rel=0.02)
    assert np.abs(ps.v[:n][centre, 0]).max() < 0.02 * 374.0  # SPH spreads the head
    assert ps.v[:n, 0].max() > 374.0


def test_h_max_needs_evolving_h_and_at_least_the_initial_h():
    from dolfinx_sph.materials import MaterialTable, elastic
    from dolfinx_sph.sph import SPHSolver, box

    material = elastic(2700.0, 70e9, 0.33)
    ps = box([0.0], [0.01], 0.001, material.rho0)
    with pytest.raises(ValueError, match="h_max"):
        SPHSolver(ps, MaterialTable([material]), h_max=1.0)
    with pytest.raises(ValueError, match="at least the largest initial h"):
        SPHSolver(ps, MaterialTable([material]), evolve_h=True, h_max=0.5 * ps.h.max())


def _dilation_rates(density):
    """Relative density rates (1/rho) drho/dt of a 2-D lattice in a uniform dilation
    v = eps (x - x_c) (exact: -2 eps everywhere), pressure-free, with a density jump of
    100 at x = 0.5 (same spacing, masses 100 times larger on the left)."""
    from dolfinx_sph.materials import Material, MaterialTable
    from dolfinx_sph.materials.eos import IdealGasEOS
    from dolfinx_sph.sph import SPHSolver, box

    gas = Material("gas", 1.0, IdealGasEOS(gamma=1.4))
    dx, eps, dt = 0.02, 100.0, 1e-7
    ps = box([0.0, 0.0], [1.0, 1.0], dx, gas.rho0, e0=0.0)
    heavy = ps.x[:, 0] < 0.5
    ps.rho[heavy] *= 100.0
    ps.m[heavy] *= 100.0
    ps.v[:] = eps * (ps.x - 0.5)
    solver = SPHSolver(ps, MaterialTable([gas]), density=density, alpha=0.0, beta=0.0)
    x0, rho0 = ps.x.copy(), ps.rho.copy()
    gid0 = ps.gid.copy()
    solver.step(dt)
    # the solver may reorder: compare by global id
    order = np.argsort(ps.gid)
    rate = (ps.rho[order] / rho0[np.argsort(gid0)] - 1.0) / dt
    x = x0[np.argsort(gid0)]
    reach = 2.0 * float(ps.h.max()) + 1e-12
    interior = np.all((x > reach) & (x < 1.0 - reach), axis=1)
    near_jump = interior & (np.abs(x[:, 0] - 0.5) < reach) & (x[:, 0] > 0.5)
    return rate / (-2.0 * eps), interior, near_jump


def test_volume_continuity_bounds_the_rate_of_a_light_particle_by_its_own_density(
        record_property):
    """A uniform dilation across a density jump of 100: the volume-weighted form
    rho_i sum_j V_j v_ij . grad W gives every interior particle the exact relative rate
    -2 eps within 2 % (the kernel's lattice consistency), on both sides of the jump; the
    mass-weighted form sum_j m_j v_ij . grad W gives the light particles next to the jump
    their heavy neighbours' rate, many times the exact one (this is what drove expanded
    detonation products next to the charge below zero density)."""
    volume, interior, near_jump = _dilation_rates("continuity_volume")
    assert near_jump.any()
    assert np.abs(volume[interior] - 1.0).max() < 0.02
    mass, _, _ = _dilation_rates("continuity")
    record_property("volume_form_rate_over_exact_max", float(volume[interior].max()))
    record_property("mass_form_light_rate_over_exact_max", float(mass[near_jump].max()))
    assert mass[near_jump].max() > 10.0  # measured 37.8 (volume form: 1.0105 everywhere)
