"""Verification of the explicit FE solid (serial and under mpirun)."""

import numpy as np
import pytest
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph.materials import J2, LinearEOS, Material, elastic

RHO, E, NU = 2700.0, 70e9, 0.33  # aluminium, verification.md section 2


def moduli(nu):
    """Bulk and shear moduli of the aluminium's E with Poisson ratio nu, Pa."""
    return E / (3 * (1 - 2 * nu)), E / (2 * (1 + nu))


def p_wave_speed(nu):
    """Longitudinal wave speed of the aluminium's E and RHO with Poisson ratio nu, m/s."""
    bulk, shear = moduli(nu)
    return np.sqrt((bulk + 4 * shear / 3) / RHO)


K, G = moduli(NU)
C_P = p_wave_speed(NU)

CELLS_2D = [dolfinx.mesh.CellType.triangle, dolfinx.mesh.CellType.quadrilateral]
CELLS_3D = [dolfinx.mesh.CellType.tetrahedron, dolfinx.mesh.CellType.hexahedron]


def bar_mesh(comm, cell, length, n, width=None, nw=1):
    """Bar along x: 2-D (n x nw) or 3-D (n x nw x nw) cells, lateral size width."""
    width = length / n * nw if width is None else width
    if cell in CELLS_2D:
        return dolfinx.mesh.create_rectangle(comm, [[0, 0], [length, width]], [n, nw], cell)
    return dolfinx.mesh.create_box(comm, [[0, 0, 0], [length, width, width]], [n, nw, nw], cell)


def confined_bar(comm, cell, length, n, *, bulk_viscosity=(0.0, 0.06), nw=1):
    """Bar with rollers on its lateral faces (uniaxial strain) and tags 1 (x=0), 2 (x=L)."""
    mesh = bar_mesh(comm, cell, length, n, nw=nw)
    gdim = mesh.geometry.dim
    top = mesh.geometry.x[:, 1].max()
    top = comm.allreduce(top, op=MPI.MAX)
    # Markers test each facet vertex, so each lateral face gets its own tag.
    markers = {3: lambda x: np.isclose(x[1], 0.0), 4: lambda x: np.isclose(x[1], top)}
    if gdim == 3:
        markers.update({5: lambda x: np.isclose(x[2], 0.0), 6: lambda x: np.isclose(x[2], top)})
    markers.update({1: lambda x: np.isclose(x[0], 0.0), 2: lambda x: np.isclose(x[0], length)})
    tags = tag_boundary_facets(mesh, markers)
    solid = ExplicitSolid(mesh, elastic(RHO, E, NU), bulk_viscosity=bulk_viscosity)
    solid.fix(tags, (3, 4), components=(1,))
    if gdim == 3:
        solid.fix(tags, (5, 6), components=(2,))
    return solid, tags


def gather_cells(solid, values):
    """Reference centroids (x) and values of all owned cells on all ranks."""
    x = solid.X0[solid.cells].mean(axis=1)[:, 0]
    xs = np.concatenate(solid.comm.allgather(x))
    vs = np.concatenate(solid.comm.allgather(values))
    order = np.argsort(xs, kind="stable")
    return xs[order], vs[order]


@pytest.mark.parametrize("cell", CELLS_2D + [dolfinx.mesh.CellType.hexahedron])
def test_wave_plateau_and_arrival(cell, record_property):
    """A confined bar hitting a rigid wall: plateau rho c_p v, front at c_p t."""
    length, n, v0 = 0.1, 100 if cell in CELLS_2D else 60, 10.0
    solid, tags = confined_bar(MPI.COMM_WORLD, cell, length, n)
    solid.set_initial_velocity(np.r_[-v0, np.zeros(solid.gdim - 1)])
    solid.fix(tags, 1, components=(0,))
    sim = Simulation(solid=solid, cfl=0.9)
    expected = -RHO * C_P * v0
    history = []

    def record(s):
        x, sxx = gather_cells(s.solid, s.solid.cauchy_stress()[:, 0, 0])
        history.append((s.t, sxx[np.argmin(np.abs(x - length / 2))]))

    t_front = 0.8 * length / C_P
    sim.run(t_front, callback=record)
    x, sxx = gather_cells(solid, solid.cauchy_stress()[:, 0, 0])
    # Front: last cell (from the wall) whose stress exceeds half the plateau.
    front = x[np.flatnonzero(sxx < 0.5 * expected).max()]
    dx = length / n
    record_property("front_error_cells", (front - C_P * solid.t) / dx)
    assert abs(front - C_P * solid.t) < 2 * dx, (front, C_P * solid.t)
    sim.run(1.4 * length / C_P, callback=record)
    h = np.array(history)
    window = (h[:, 0] > 0.7 * length / C_P) & (h[:, 0] < 1.35 * length / C_P)
    plateau = h[window, 1].mean()
    record_property("plateau_ratio", plateau / expected)
    assert abs(plateau / expected - 1) < 0.02, plateau / expected


def test_rigid_wall_contact_time_and_rebound(record_property):
    """Bar on a rigid wall: contact lasts 2 L / c_p and the bar rebounds at v0."""
    length, n, v0 = 0.1, 80, 10.0
    solid, tags = confined_bar(MPI.COMM_WORLD, dolfinx.mesh.CellType.quadrilateral, length, n)
    solid.set_initial_velocity(np.array([-v0, 0.0]))
    solid.add_rigid_wall(tags, 1, point=(0.0, 0.0), normal=(1.0, 0.0))
    owned = slice(0, solid.num_owned_nodes)
    mass = solid.comm.allreduce(float(np.sum(solid.mass[owned])), op=MPI.SUM)
    history = []

    def record(s):
        momentum = s.comm.allreduce(float(np.sum(solid.mass[owned] * solid.v[owned, 0])),
                                    op=MPI.SUM)
        history.append((s.t, momentum / mass))

    Simulation(solid=solid, cfl=0.9).run(2.5 * length / C_P, callback=record)
    h = np.array(history)
    # Contact ends when the mean velocity stops changing (the wall force vanishes).
    released = h[np.flatnonzero(h[:, 1] < 0.99 * h[-1, 1]).max() + 1, 0]
    record_property("contact_time_ratio", released / (2 * length / C_P))
    record_property("rebound_ratio", h[-1, 1] / v0)
    assert abs(released / (2 * length / C_P) - 1) < 0.03, released / (2 * length / C_P)
    assert abs(h[-1, 1] / v0 - 1) < 0.03, h[-1, 1] / v0


def free_mode_solid(comm, cell, n, *, bulk_viscosity=(0.0, 0.0), v0=1.0, length=0.1):
    """Free-free confined bar vibrating in its first mode v = v0 cos(pi x / L)."""
    solid, _ = confined_bar(comm, cell, length, n, bulk_viscosity=bulk_viscosity)

    def mode(x):
        values = np.zeros((solid.gdim, x.shape[1]))
        values[0] = v0 * np.cos(np.pi * x[0] / length)
        return values

    solid.set_initial_velocity(mode)
    return solid


@pytest.mark.parametrize("cell", CELLS_2D + CELLS_3D)
def test_energy_conserved_over_ten_periods(cell, record_property):
    """Free elastic vibration at CFL 0.5: total energy within 0.5 % over 10 periods."""
    length = 0.1
    solid = free_mode_solid(MPI.COMM_WORLD, cell, 20, bulk_viscosity=(1.5, 0.06), length=length)
    n = solid.num_owned_nodes
    e0 = solid.comm.allreduce(0.5 * float(np.sum(solid.mass[:n, None] * solid.v[:n] ** 2)),
                              op=MPI.SUM)
    sim = Simulation(solid=solid, cfl=0.5)
    worst = [0.0]

    def check(s):
        _, error = s.solid.total_energy_error(e0)
        worst[0] = max(worst[0], abs(error))

    sim.run(10 * 2 * length / C_P, callback=check)
    record_property("worst_energy_error", worst[0])
    assert worst[0] < 5e-3, worst[0]
    # The energy must still be in the vibration, not lost to the bulk viscosity.
    assert solid.energy["kinetic"] + solid.energy["internal"] > 0.9 * e0


def test_time_convergence_second_order(record_property):
    """Displacement error at fixed mesh falls as dt^2."""
    length, n = 0.1, 10
    period = 2 * length / C_P
    t_end = 0.3 * period
    probe = MPI.COMM_WORLD

    def displacement(steps):
        solid = free_mode_solid(probe, dolfinx.mesh.CellType.quadrilateral, n, length=length)
        dt = t_end / steps
        for _ in range(steps):
            solid.step(dt)
        solid.sync_geometry()
        u = solid.displacement.x.array.reshape(-1, solid.gdim)[:solid.num_owned_nodes, 0]
        X = solid.X0[:solid.num_owned_nodes, 0]
        xs = np.concatenate(probe.allgather(X))
        us = np.concatenate(probe.allgather(u))
        return us[np.lexsort((np.concatenate(probe.allgather(
            solid.X0[:solid.num_owned_nodes, 1])), xs))]

    base = 40  # about 0.5 of the critical step
    reference = displacement(base * 16)
    errors = [np.abs(displacement(base * k) - reference).max() for k in (1, 2, 4)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    record_property("orders", orders.tolist())
    assert np.all((orders > 1.8) & (orders < 2.3)), orders


@pytest.mark.parametrize("cell", [dolfinx.mesh.CellType.quadrilateral,
                                  dolfinx.mesh.CellType.hexahedron])
def test_uniaxial_strain_elastic_plastic_path(cell, record_property):
    """One cell squeezed in uniaxial strain follows -K mu + S_yy(eps) with J2 yield."""
    comm = MPI.COMM_SELF
    Y0 = 300e6
    mat = Material("J2 aluminium", RHO, LinearEOS(K=K), J2(G=G, Y0=Y0, H=0.0))
    side = 1e-3
    if cell == dolfinx.mesh.CellType.quadrilateral:
        mesh = dolfinx.mesh.create_rectangle(comm, [[0, 0], [side, side]], [1, 1], cell)
    else:
        mesh = dolfinx.mesh.create_box(comm, [[0, 0, 0], [side] * 3], [1, 1, 1], cell)
    tags = tag_boundary_facets(mesh, {3: lambda x: np.isclose(x[0], 0.0),
                                      4: lambda x: np.isclose(x[0], side),
                                      1: lambda x: np.isclose(x[1], 0.0),
                                      2: lambda x: np.isclose(x[1], side)})
    solid = ExplicitSolid(mesh, mat, bulk_viscosity=(0.0, 0.0))
    rate = 100.0  # 1/s: quasi-static for a 1 mm cell
    solid.fix(tags, 1, components=(1,))
    solid.fix(tags, 2, components=(1,), velocity=-rate * side)
    solid.fix(tags, (3, 4), components=(0,))
    if solid.gdim == 3:
        tags3 = tag_boundary_facets(mesh, {5: lambda x: np.isclose(x[2], 0),
                                           6: lambda x: np.isclose(x[2], side)})
        solid.fix(tags3, (5, 6), components=(2,))
    steps, total_strain = 400, 0.02
    dt = total_strain / rate / steps
    errors = []
    for _ in range(steps):
        solid.step(dt)
        height = side - rate * side * solid.t
        eps_log = np.log(height / side)
        mu = side / height - 1.0
        s_yy = (4.0 / 3.0) * G * eps_log if 2 * G * abs(eps_log) < Y0 else -2.0 / 3.0 * Y0
        analytic = -K * mu + s_yy
        errors.append(abs(solid.cauchy_stress()[0, 1, 1] - analytic) / abs(analytic))
    record_property("max_path_error", max(errors[steps // 10:]))
    assert max(errors[steps // 10:]) < 0.01, max(errors)
    assert solid.state.eps_p[0] > 0.0


@pytest.mark.parametrize("cell", CELLS_2D + CELLS_3D)
def test_numba_force_matches_ufl_assembly(cell, record_property):
    """The fast internal force equals DOLFINx's assembly of inner(sigma, grad w) dx."""
    mesh = bar_mesh(MPI.COMM_WORLD, cell, 1e-2, 6, nw=3)
    solid = ExplicitSolid(mesh, elastic(RHO, E, NU), backend="ufl", hourglass=0.0)
    rng = np.random.default_rng(7 + MPI.COMM_WORLD.rank)
    # Distort the geometry smoothly (same on every rank) and load the cells randomly.
    solid.x += 1e-4 * np.sin(solid.x[:, ::-1] * 300.0)
    solid.mesh.geometry.x[solid._geometry_node, :solid.gdim] = solid.x
    sym = rng.normal(size=(solid.num_cells, 3, 3))
    solid.state.S[:] = 1e8 * (sym + sym.transpose(0, 2, 1))
    solid.compute_internal_force()
    ufl_force = solid.f_int[:solid.num_owned_nodes].copy()
    fast = np.zeros_like(solid.f_int)
    solid.kernels.internal_force(solid.x, solid.v, solid.cells, solid.state.S,
                                 solid.state.p + solid.q, np.zeros(0),
                                 np.zeros((0, 0, solid.gdim)), fast, np.zeros((0, solid.gdim)))
    solid.f_int[:] = fast
    from dolfinx_sph import _compat
    _compat.scatter_reverse_add(solid._force)
    diff = MPI.COMM_WORLD.allreduce(np.abs(solid.f_int[:solid.num_owned_nodes] - ufl_force).max(),
                                    op=MPI.MAX)
    scale = MPI.COMM_WORLD.allreduce(np.abs(ufl_force).max(), op=MPI.MAX)
    record_property("relative_difference", diff / scale)
    assert diff <= 1e-12 * scale, diff / scale


@pytest.mark.parametrize("cell", [dolfinx.mesh.CellType.quadrilateral,
                                  dolfinx.mesh.CellType.hexahedron])
def test_hourglass_mode_does_not_grow(cell, record_property):
    """A pure hourglass velocity field on a free block decays under the viscous control."""
    n = 6
    mesh = bar_mesh(MPI.COMM_WORLD, cell, 1e-2, n, nw=n)
    solid = ExplicitSolid(mesh, elastic(RHO, E, NU), bulk_viscosity=(0.0, 0.0))
    h = 1e-2 / n
    idx = np.rint(solid.x / h).astype(np.int64)
    checker = (-1.0) ** idx.sum(axis=1)
    solid.v[:, 0] = checker
    kinetic0 = 0.5 * solid.comm.allreduce(
        float(np.sum(solid.mass[:solid.num_owned_nodes])), op=MPI.SUM)
    sim = Simulation(solid=solid, cfl=0.5)
    energies = []
    sim.run(50 * h / C_P, callback=lambda s: energies.append(s.solid.energy["kinetic"]))
    energies = np.array(energies)
    record_property("final_kinetic_fraction", energies[-1] / kinetic0)
    assert energies.max() <= kinetic0 * (1 + 1e-9)
    assert energies[-1] < 0.05 * kinetic0, energies[-1] / kinetic0
    # Where the kinetic energy went: dissipated by the hourglass control, accounted.
    balance = solid.energy["kinetic"] + solid.energy["internal"] + solid.energy["hourglass"]
    assert abs(balance / kinetic0 - 1) < 0.02


@pytest.mark.parametrize("cell, modes_per_node", [
    (dolfinx.mesh.CellType.quadrilateral, 8.0), (dolfinx.mesh.CellType.hexahedron, 12.0)])
def test_stiffness_hourglass_control_stores_the_mode_energy(cell, modes_per_node,
                                                             record_property,
                                                             tmp_path_factory):
    """The checkerboard velocity field is an eigenmode of the stiffness hourglass control
    alone (its cells' one-point strain rate is zero): it oscillates at
    omega = sqrt(k Q_s) c / l (k = 8 for squares, 12 for cubes; ExplicitSolid's
    hourglass_stiffness), so the kinetic energy has its minimum at a quarter period (to
    1 %) and is back at its start after pi / omega,
    the mode's energy is stored and accounted (kinetic + hourglass work constant), and
    the checkpoint carries the stored forces."""
    n, q_s = 4, 0.1
    h = 1e-2 / n
    mesh = bar_mesh(MPI.COMM_WORLD, cell, 1e-2, n, nw=n)

    def solid_in_mode():
        solid = ExplicitSolid(mesh, elastic(RHO, E, NU), bulk_viscosity=(0.0, 0.0),
                              hourglass=0.0, hourglass_stiffness=q_s)
        idx = np.rint(solid.x / h).astype(np.int64)
        solid.v[:, 0] = (-1.0) ** idx.sum(axis=1)
        return solid

    solid = solid_in_mode()
    kinetic0 = 0.5 * solid.comm.allreduce(
        float(np.sum(solid.mass[:solid.num_owned_nodes])), op=MPI.SUM)
    omega = np.sqrt(modes_per_node * q_s) * C_P / h
    sim = Simulation(solid=solid, cfl=0.1)
    rows = []
    # (the energy account of a step is that of its start, at energy["time"])
    sim.run(np.pi / omega, callback=lambda s: rows.append(
        (s.solid.energy["time"], s.solid.energy["kinetic"], s.solid.energy["hourglass"])))
    t, kinetic, stored = np.array(rows).T
    # the kinetic energy's minimum, between the steps by a parabola through three
    low = int(np.argmin(kinetic))
    a, b, _ = np.polyfit(t[low - 1:low + 2], kinetic[low - 1:low + 2], 2)
    quarter = -b / (2.0 * a)
    record_property("quarter_period_error", quarter / (0.5 * np.pi / omega) - 1.0)
    assert quarter == pytest.approx(0.5 * np.pi / omega, rel=0.01)
    assert kinetic[low] < 0.01 * kinetic0
    assert kinetic[-1] > 0.97 * kinetic0
    # (the leapfrog's kinetic energy at mid-step velocities: an O((omega dt)^2) wobble,
    # measured 1.0e-3 in 2-D; a dissipating control would lose all of it)
    balance = np.abs(kinetic + stored - kinetic0).max() / kinetic0
    record_property("energy_balance", balance)
    assert balance < 3e-3
    # stop at a quarter period with the energy stored, resume in a new scene
    folder = MPI.COMM_WORLD.bcast(str(tmp_path_factory.mktemp("hourglass")), root=0)
    quarter, half = 0.25 * np.pi / omega, 0.5 * np.pi / omega
    straight = Simulation(solid=solid_in_mode(), cfl=0.1)
    straight.run(quarter)
    straight.run(half)
    Simulation(solid=solid_in_mode(), cfl=0.1).run(quarter, checkpoint=folder)
    resumed = Simulation(solid=solid_in_mode(), cfl=0.1)
    resumed.load_checkpoint(folder)
    resumed.run(half)
    assert np.abs(resumed.solid.v - straight.solid.v).max() <= 1e-9


@pytest.mark.parametrize("cell", [dolfinx.mesh.CellType.quadrilateral,
                                  dolfinx.mesh.CellType.hexahedron])
@pytest.mark.parametrize("stiffness, nu, aspect", [("cap", NU, 1), ("elastic", 0.0, 4)])
def test_stiffness_hourglass_control_at_its_cap_keeps_the_step_stable(
        cell, stiffness, nu, aspect, record_property):
    """The stiffest controls with the step the one-point cells allow (cfl 0.9), random
    nodal velocities exciting every mode, 1 000 transits of a cell's shortest side: the
    total energy wobbles (the leapfrog's, as without any hourglass control) but does not
    grow. An unstable step would grow it without bound. MAX_HOURGLASS_STIFFNESS on square
    cells; "elastic" where it is stiffest against the step, nu = 0 (its beam modulus is
    then rho c_p^2) on cells four times longer across than along the bar."""
    from dolfinx_sph.fe.solid import MAX_HOURGLASS_STIFFNESS
    n = 4
    h = 1e-2 / n
    mesh = bar_mesh(MPI.COMM_WORLD, cell, 1e-2, n, width=1e-2 * aspect, nw=n)
    solid = ExplicitSolid(mesh, elastic(RHO, E, nu), bulk_viscosity=(0.0, 0.0),
                          hourglass=0.0, hourglass_stiffness=MAX_HOURGLASS_STIFFNESS
                          if stiffness == "cap" else stiffness)
    solid.v[:] = 1e-3 * np.random.default_rng(2).standard_normal(solid.v.shape)
    total = []
    Simulation(solid=solid, cfl=0.9).run(
        1000 * h / p_wave_speed(nu), callback=lambda s: total.append(
            s.solid.energy["kinetic"] + s.solid.energy["internal"]
            + s.solid.energy["hourglass"]))
    total = np.array(total) / total[0]
    tenth = len(total) // 10
    record_property("wobble", total.max() - 1.0)
    record_property("growth", total[-tenth:].max() / total[:tenth].max() - 1.0)
    assert total[-tenth:].max() <= 1.02 * total[:tenth].max()
    assert total.max() < 1.3


#: Free-free beam: first root of cos(bL) cosh(bL) = 1 and its mode's sinh/sin weight.
FREE_FREE_ROOT = 4.730040745
FREE_FREE_SIGMA = ((np.cosh(FREE_FREE_ROOT) - np.cos(FREE_FREE_ROOT))
                   / (np.sinh(FREE_FREE_ROOT) - np.sin(FREE_FREE_ROOT)))


def free_free_beam_frequency_error(cell, hourglass_stiffness):
    """A free-free beam of length 0.2 m and thickness L/40, two cells thick (square cells),
    started in its first Euler-Bernoulli bending mode (v_y = phi(x), v_x = -y phi'(x)),
    no hourglass viscosity, for one period: the relative error of its measured angular
    frequency against omega_1 = (b L)^2 sqrt(M I / (rho A L^4)), M = E (3-D) or
    E / (1 - nu^2) (plane strain). The period comes from the first two zero crossings
    of the modal velocity (the mass-weighted projection on phi, which filters the other
    modes)."""
    length, n, layers = 0.2, 80, 2
    thickness = length / n * layers
    mesh = bar_mesh(MPI.COMM_WORLD, cell, length, n, nw=layers)
    modulus = E / (1 - NU**2) if cell in CELLS_2D else E
    omega = FREE_FREE_ROOT**2 * np.sqrt(modulus * thickness**2 / 12 / (RHO * length**4))
    solid = ExplicitSolid(mesh, elastic(RHO, E, NU), bulk_viscosity=(0.0, 0.0), hourglass=0.0,
                          hourglass_stiffness=hourglass_stiffness)
    s = FREE_FREE_ROOT * solid.x[:, 0] / length
    phi = np.cosh(s) + np.cos(s) - FREE_FREE_SIGMA * (np.sinh(s) + np.sin(s))
    slope = FREE_FREE_ROOT / length * (np.sinh(s) - np.sin(s)
                                       - FREE_FREE_SIGMA * (np.cosh(s) + np.cos(s)))
    solid.v[:, 1] = phi
    solid.v[:, 0] = -(solid.x[:, 1] - thickness / 2) * slope
    owned = solid.num_owned_nodes
    weight = solid.mass[:owned] * phi[:owned]
    rows = []
    Simulation(solid=solid, cfl=0.9).run(2.0 * np.pi / omega, callback=lambda sim: rows.append(
        (sim.solid.t, sim.solid.comm.allreduce(float(weight @ sim.solid.v[:owned, 1])))))
    t, modal = np.array(rows).T
    crossing = np.flatnonzero(np.sign(modal[1:]) != np.sign(modal[:-1]))
    assert len(crossing) >= 2, "the modal velocity did not change sign twice"
    t0, t1 = (t[i] - modal[i] * (t[i + 1] - t[i]) / (modal[i + 1] - modal[i])
              for i in crossing[:2])
    return np.pi / (t1 - t0) / omega - 1.0


@pytest.mark.parametrize("cell", [dolfinx.mesh.CellType.quadrilateral,
                                  dolfinx.mesh.CellType.hexahedron])
def test_elastic_hourglass_stiffness_bends_a_beam_two_cells_thick(cell, record_property):
    """hourglass_stiffness="elastic" gives the bending modes of rectangular cells the
    energy of their linear normal strain: a beam two cells thick rings at its
    Euler-Bernoulli frequency to 1.5 % (measured -0.33 % in plane strain, where Timoshenko's
    shear and rotary inertia account for about -0.3 %, and +0.72 % in 3-D, where the
    cells' Poisson contraction across the width, a linear eps_zz in the mode u_z = q eta
    zeta, costs the free beam nothing but is stiffened too). Without stiffness the cells'
    centres see three quarters of the bending stiffness (-13.7 % in both); the coefficient
    0.1 is recorded beside them (its error depends on nu and the dimension)."""
    error = free_free_beam_frequency_error(cell, "elastic")
    record_property("frequency_error", error)
    assert abs(error) < 0.015
    unstabilised = free_free_beam_frequency_error(cell, 0.0)
    record_property("frequency_error_without_stiffness", unstabilised)
    assert unstabilised < -0.12
    record_property("frequency_error_coefficient_0.1", free_free_beam_frequency_error(cell, 0.1))


def test_stiffness_hourglass_control_bad_input():
    mesh = bar_mesh(MPI.COMM_WORLD, dolfinx.mesh.CellType.quadrilateral, 1e-2, 2, nw=2)
    with pytest.raises(ValueError, match="hourglass_stiffness"):
        ExplicitSolid(mesh, elastic(RHO, E, NU), hourglass_stiffness=0.5)
    with pytest.raises(ValueError, match="use 'elastic' or a coefficient"):
        ExplicitSolid(mesh, elastic(RHO, E, NU), hourglass_stiffness="elastc")
    for stiffness in (0.1, "elastic"):
        with pytest.raises(ValueError, match="backend='numba'"):
            ExplicitSolid(mesh, elastic(RHO, E, NU), hourglass_stiffness=stiffness,
                          backend="ufl")


def impact_run(comm, steps):
    """A confined bar hits a wall: global figures after a fixed number of steps."""
    solid, tags = confined_bar(comm, dolfinx.mesh.CellType.quadrilateral, 0.05, 24,
                               bulk_viscosity=(1.5, 0.06), nw=3)
    solid.set_initial_velocity(np.array([-50.0, 0.0]))
    solid.fix(tags, 1, components=(0,))
    dt = 0.5 * 0.05 / 24 / C_P
    for _ in range(steps):
        solid.step(dt)
    n = solid.num_owned_nodes
    v2 = comm.allreduce(float(np.sum(solid.v[:n] ** 2)), op=MPI.SUM)
    u1 = comm.allreduce(float(np.sum(np.abs(solid.x[:n] - solid.X0[:n]))), op=MPI.SUM)
    smax = comm.allreduce(float(np.abs(solid.cauchy_stress()).max()), op=MPI.MAX)
    e = solid.energy
    # (The hourglass energy of this uniaxial motion is round-off, so it is not compared.)
    return np.array([v2, u1, smax, e["kinetic"], e["internal"]])


def test_partition_independent_results(record_property):
    """The same 100 steps on all ranks and on one rank agree to 1e-10 relative."""
    distributed = impact_run(MPI.COMM_WORLD, 100)
    serial = impact_run(MPI.COMM_SELF, 100)
    record_property("max_relative_difference", float(np.max(np.abs(distributed / serial - 1))))
    assert np.allclose(distributed, serial, rtol=1e-10, atol=0.0), (distributed - serial) / serial


def test_checkpoint_restart_reproduces_run(tmp_path_factory):
    """A run stopped at a checkpoint and resumed in a new scene matches an uninterrupted one."""
    folder = MPI.COMM_WORLD.bcast(str(tmp_path_factory.mktemp("ckpt")), root=0)

    def make():
        solid, tags = confined_bar(MPI.COMM_WORLD, dolfinx.mesh.CellType.triangle, 0.05, 20,
                                   bulk_viscosity=(1.5, 0.06))
        solid.set_initial_velocity(np.array([-20.0, 0.0]))
        solid.fix(tags, 1, components=(0,))
        return Simulation(solid=solid, cfl=0.8)

    straight = make()
    t_end = 0.6 * 0.05 / C_P
    straight.run(0.5 * t_end)
    straight.run(t_end)
    first = make()
    first.run(0.5 * t_end, checkpoint=folder)
    resumed = make()
    resumed.load_checkpoint(folder)
    resumed.run(t_end)
    assert resumed.step_count == straight.step_count
    assert np.allclose(resumed.solid.x, straight.solid.x, rtol=0, atol=1e-15)
    assert np.allclose(resumed.solid.state.S, straight.solid.state.S, rtol=1e-12, atol=1e-3)


# -- bad input ---------------------------------------------------------------------------

def small_mesh(cell=dolfinx.mesh.CellType.quadrilateral):
    return dolfinx.mesh.create_rectangle(MPI.COMM_WORLD, [[0, 0], [1e-2, 1e-2]], [4, 4], cell)


def test_unknown_facet_tag_is_reported():
    mesh = small_mesh()
    tags = tag_boundary_facets(mesh, {1: lambda x: np.isclose(x[0], 0.0)})
    solid = ExplicitSolid(mesh, elastic(RHO, E, NU))
    with pytest.raises(ValueError, match=r"facet tag 7 marks no facet \(tags present: \[1\]\)"):
        solid.fix(tags, 7)


def test_non_positive_density_is_reported():
    with pytest.raises(ValueError, match="rho0 must be > 0"):
        elastic(-1.0, E, NU)


def test_cell_without_material_is_reported():
    mesh = small_mesh()
    tdim = mesh.topology.dim
    num_cells = mesh.topology.index_map(tdim).size_local
    centroids = dolfinx.mesh.compute_midpoints(mesh, tdim, np.arange(num_cells, dtype=np.int32))
    left = np.flatnonzero(centroids[:, 0] < 5e-3).astype(np.int32)
    cell_tags = dolfinx.mesh.meshtags(mesh, tdim, left, np.full(len(left), 1, dtype=np.int32))
    with pytest.raises(ValueError, match=r"cells have no material: give every cell a tag"):
        ExplicitSolid(mesh, {1: elastic(RHO, E, NU)}, cell_tags=cell_tags)


@pytest.mark.parametrize("cfl", [1.0, 1.5, 0.0])
def test_cfl_outside_stable_range_is_reported(cfl):
    solid = ExplicitSolid(small_mesh(), elastic(RHO, E, NU))
    with pytest.raises(ValueError, match=r"cfl must be in \(0, 1\)"):
        Simulation(solid=solid, cfl=cfl)


@pytest.mark.parametrize("cell", [dolfinx.mesh.CellType.quadrilateral,
                                  dolfinx.mesh.CellType.triangle])
def test_inverted_cells_are_reported(cell):
    mesh = small_mesh(cell)
    x = mesh.geometry.x
    # Push the interior node at (5 mm, 5 mm) through its neighbour at (7.5 mm, 5 mm).
    centre = np.isclose(x[:, 0], 5e-3) & np.isclose(x[:, 1], 5e-3)
    x[centre, 0] = 9e-3
    with pytest.raises(ValueError, match="inverted or degenerate cells"):
        ExplicitSolid(mesh, elastic(RHO, E, NU))


def test_inversion_during_run_stops_with_step():
    solid = ExplicitSolid(small_mesh(), elastic(RHO, E, NU), bulk_viscosity=(0.0, 0.0))
    solid.v[:, 0] = np.where(solid.x[:, 0] < 5e-3, 5e4, -5e4)  # absurd crushing speed
    sim = Simulation(solid=solid, cfl=0.9)
    with pytest.raises(FloatingPointError, match=r"cells inverted at step \d+"):
        sim.run(1e-5)


def test_two_materials_interface_transmission(record_property):
    """Aluminium | steel bar: the transmitted stress is 2 Z2 / (Z1 + Z2) of the incident."""
    from dolfinx_sph.materials import elastic_steel, elastic_aluminium
    length, n, v0 = 0.1, 100, 10.0
    comm = MPI.COMM_WORLD
    mesh = bar_mesh(comm, dolfinx.mesh.CellType.quadrilateral, length, n)
    tdim = mesh.topology.dim
    num_cells = mesh.topology.index_map(tdim).size_local
    mid = dolfinx.mesh.compute_midpoints(mesh, tdim, np.arange(num_cells, dtype=np.int32))
    values = np.where(mid[:, 0] < length / 2, 1, 2).astype(np.int32)
    cell_tags = dolfinx.mesh.meshtags(mesh, tdim, np.arange(num_cells, dtype=np.int32), values)
    al, steel = elastic_aluminium(), elastic_steel()
    solid = ExplicitSolid(mesh, {1: al, 2: steel}, cell_tags=cell_tags,
                          bulk_viscosity=(0.0, 0.06))
    top = comm.allreduce(mesh.geometry.x[:, 1].max(), op=MPI.MAX)
    tags = tag_boundary_facets(mesh, {3: lambda x: np.isclose(x[1], 0.0),
                                      4: lambda x: np.isclose(x[1], top),
                                      1: lambda x: np.isclose(x[0], 0.0)})
    solid.fix(tags, (3, 4), components=(1,))
    solid.fix(tags, 1, components=(0,))
    solid.set_initial_velocity(np.array([-v0, 0.0]))

    def impedance(material):
        K = material.eos.K
        return np.sqrt(material.rho0 * (K + 4 * material.G / 3))

    z_al, z_steel = impedance(al), impedance(steel)
    c_al = z_al / al.rho0
    c_steel = z_steel / steel.rho0
    sim = Simulation(solid=solid, cfl=0.9)
    # Sample the steel half at 3/4 length while the transmitted front has passed it and
    # before its reflection from the free end returns.
    t_front = length / 2 / c_al + length / 4 / c_steel
    t_back = length / 2 / c_al + 0.75 * length / c_steel
    samples = []

    def record(s):
        if t_front * 1.15 < s.t < t_back * 0.95:
            x, sxx = gather_cells(s.solid, s.solid.cauchy_stress()[:, 0, 0])
            samples.append(sxx[np.argmin(np.abs(x - 0.75 * length))])

    sim.run(t_back, callback=record)
    incident = -z_al * v0
    expected = 2 * z_steel / (z_al + z_steel) * incident
    assert len(samples) > 10
    record_property("transmitted_ratio", np.mean(samples) / expected)
    assert abs(np.mean(samples) / expected - 1) < 0.02, np.mean(samples) / expected


def test_external_force_impulse_and_work():
    """A constant external force on a free body: momentum F t, energy balance closed."""
    solid = ExplicitSolid(small_mesh(), elastic(RHO, E, NU))
    sim = Simulation(solid=solid, cfl=0.5)
    force = 1e3  # N per unit thickness, on every owned node in x (total)
    n = solid.num_owned_nodes
    total_nodes = solid.comm.allreduce(n, op=MPI.SUM)

    def load(s):
        s.solid.external_force()[:n, 0] += force / total_nodes

    load(sim)
    sim.run(2e-6, callback=load)
    momentum = solid.comm.allreduce(float(np.sum(solid.mass[:n] * solid.v[:n, 0])), op=MPI.SUM)
    # v is at t - dt/2 after the last kick: the impulse up to there.
    impulse = force * (solid.t - 0.5 * solid._dt_prev)
    assert abs(momentum / impulse - 1) < 1e-9, momentum / impulse
    e = solid.energy
    balance = e["kinetic"] + e["internal"] + e["hourglass"] - e["external_work"]
    assert abs(balance) < 1e-3 * e["external_work"], balance / e["external_work"]
