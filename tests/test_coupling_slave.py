"""Master-slave contact: SPH particles on an FE block, two FE bars, bad input."""

import numpy as np
import pytest
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph._compat import create_mesh
from dolfinx_sph.coupling import FacetContact, MasterSlaveCoupling, PenaltyFacetContact, kernels
from dolfinx_sph.coupling.problems import block_and_particles
from dolfinx_sph.materials import MaterialTable, elastic
from dolfinx_sph.sph import SPHSolver, box

#: These tests read one rank's arrays; test_contact_on_ranks_matches_serial covers MPI.
serial = pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="figures from one rank's arrays")

RHO, E, NU = 2700.0, 70e9, 0.33  # aluminium, verification.md section 2
SIZE = 0.01  # FE block edge, m


def particle_scene(*, n=4, ratio=6.0, speed=100.0, comm=MPI.COMM_WORLD):
    """FE block [0, SIZE]^2 (n x n quads, right face tag 2) and a particle block (spacing
    cell size / ratio) from half a spacing to its right, moving at -speed."""
    return block_and_particles(size=SIZE, n=n, ratio=ratio, speed=speed,
                               material=elastic(RHO, E, NU), comm=comm)


def _push_back_figures(solid, sph, tags, tag, t_end):
    """Run master-slave contact to t_end; the worst figures over the steps."""
    coupling = MasterSlaveCoupling(solid, sph, tags, tag)
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling])
    p0 = sim.momentum()
    scale = np.sum(sph.ps.m * np.linalg.norm(sph.ps.v, axis=1))
    simplices = kernels.CELL_SIMPLICES[solid.cell_name]
    worst = {"momentum": 0.0, "before": 0, "remaining": 0, "inside": 0}

    def check(s):
        d = coupling.diagnostics
        worst["momentum"] = max(worst["momentum"], np.abs(s.momentum() - p0).max() / scale)
        worst["before"] = max(worst["before"], d["penetrations"])
        worst["remaining"] = max(worst["remaining"], d["remaining"], coupling.penetrations())
        ps = sph.ps
        inside = np.zeros(ps.n_owned, dtype=np.bool_)
        # strictly inside by more than round-off (a particle put back on a facet is on it)
        kernels.points_inside_cells(np.ascontiguousarray(ps.x[:ps.n_owned]), solid.x,
                                    solid.cells, np.arange(solid.num_cells), simplices, 1e-9,
                                    inside)
        worst["inside"] = max(worst["inside"], int(inside.sum()))

    sim.run(t_end, callback=check)
    return worst


def _assert_pushed_back(solid, worst):
    assert worst["before"] > 0  # the particles did reach the block
    assert worst["remaining"] == 0
    assert worst["inside"] == 0
    assert worst["momentum"] <= 1e-12
    # the block was pushed to the left
    n = solid.num_owned_nodes
    assert (solid.mass[:n] * solid.v[:n, 0]).sum() < 0.0


@serial
@pytest.mark.parametrize("speed", [100.0, 1000.0])
def test_particles_pushed_back_with_exact_momentum(speed, record_property):
    """Particles at dx = L/6 driven onto an FE block: after every correction no particle is
    behind the facets or inside a cell, and the total momentum is conserved to 1e-12."""
    solid, sph, tags = particle_scene(speed=speed)
    # 2 us of contact after the gap closed (the first particle row is one spacing away)
    worst = _push_back_figures(solid, sph, tags, 2, SIZE / 24 / speed + 2e-6)
    record_property("max_penetrations_before_correction", worst["before"])
    record_property("momentum_error", worst["momentum"])
    _assert_pushed_back(solid, worst)


@serial
@pytest.mark.parametrize("cell", ["hexahedron", "tetrahedron"])
def test_particles_pushed_back_from_3d_facets(cell, record_property):
    """The same in 3-D: quadrilateral facets (split in two triangles) and triangles."""
    n, ratio, speed = 3, 4.0, 300.0
    mesh = dolfinx.mesh.create_box(MPI.COMM_WORLD, [[0, 0, 0], [SIZE] * 3], [n] * 3,
                                   getattr(dolfinx.mesh.CellType, cell))
    tags = tag_boundary_facets(mesh, {2: lambda x: np.isclose(x[0], SIZE)})
    material = elastic(RHO, E, NU)
    solid = ExplicitSolid(mesh, material)
    dx = SIZE / n / ratio
    ps = box([SIZE + 0.5 * dx, 0.0, 0.0], [SIZE + 0.5 * dx + 3 * dx, SIZE, SIZE], dx,
             material.rho0, velocity=[-speed, 0.0, 0.0])
    sph = SPHSolver(ps, MaterialTable([material]))
    # lattice points are cell centres: the first row starts one spacing from the face
    worst = _push_back_figures(solid, sph, tags, 2, 1.5 * dx / speed + 1e-6)
    record_property("max_penetrations_before_correction", worst["before"])
    record_property("momentum_error", worst["momentum"])
    _assert_pushed_back(solid, worst)


def _one_slave_on_a_segment(slave_velocity, dt, friction=0.0):
    """push_back on one slave 0.01 behind the segment (0,0)-(1,0) (outward normal +y,
    nodal masses 2 and 3, node 1 moving up at 0.1): the figures after one sweep (state:
    momentum, kinetic energy, centre of mass x mass, relative normal and tangential
    velocity)."""
    from dolfinx_sph.coupling.slave import push_back
    xs, vs, ms = np.array([[0.3, -0.01]]), np.array([slave_velocity], float), np.array([0.5])
    xm, vm, mm = np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[0.0, 0.0], [0.0, 0.1]]), \
        np.array([2.0, 3.0])

    def state():
        # momentum, kinetic energy, centre of mass x total mass, relative normal velocity
        # in the frame the impulse is computed in (the facet point and normal before it)
        return (ms @ vs + mm @ vm, 0.5 * (ms @ (vs ** 2).sum(1) + mm @ (vm ** 2).sum(1)),
                ms @ xs + mm @ xm, vs[0, 1] - 0.7 * vm[0, 1] - 0.3 * vm[1, 1],
                vs[0, 0] - 0.7 * vm[0, 0] - 0.3 * vm[1, 0])

    before = state()
    count, impulse, tangential = push_back(
        xs, vs, ms, np.array([0]), np.array([-1]), xm, vm, mm, np.array([[0, 1]]),
        np.array([0]), np.array([[0.0, 1.0]]), np.array([1.0]), dt, True, friction)
    after = state()
    edge = xm[1] - xm[0]
    gap = (xs[0] - xm[0]) @ (np.array([-edge[1], edge[0]]) / np.linalg.norm(edge))
    return count, (impulse, tangential), before, after, gap, vs[0]


@pytest.mark.parametrize("velocity, dt", [([0.5, -2.0], 1e-3), ([0.5, -2.0], 0.1),
                                          ([0.5, 2.0], 1e-3)],
                         ids=["stopped", "landed", "moving-out"])
def test_push_back_closes_the_gap_and_never_adds_energy(velocity, dt):
    """One sweep puts the slave PUSH_MARGIN facet lengths outside the moved facet, with
    the centre of mass and the momentum unchanged to round-off and the tangential velocity
    kept (frictionless). The normal impulse is the one whose drift would have landed the
    slave on the facet (gap 0.01 over dt = 0.1: the relative normal velocity rises by
    0.1 m/s), bounded by the one that stops the approach (dt = 1e-3: it would be 10 m/s
    against an approach of 2.03 m/s); a slave already moving out gets none. The kinetic
    energy never rises."""
    from dolfinx_sph.coupling.slave import PUSH_MARGIN
    count, (impulse, tangential), before, after, gap, v_slave = _one_slave_on_a_segment(
        velocity, dt)
    assert tangential == 0.0
    assert count == 1
    assert gap == pytest.approx(PUSH_MARGIN, abs=1e-15)
    assert np.abs(after[0] - before[0]).max() <= 1e-15
    assert np.abs(after[2] - before[2]).max() <= 1e-15
    assert v_slave[0] == 0.5
    assert after[1] <= before[1]
    if velocity[1] > 0.0:
        assert impulse == 0.0 and after[1] == before[1] and v_slave[1] == 2.0
    elif dt == 0.1:
        assert after[3] == pytest.approx(before[3] + 0.01 / dt, rel=1e-12)
    else:
        assert impulse > 0.0 and abs(after[3]) <= 1e-14


@pytest.mark.parametrize("friction", [0.1, 1.0], ids=["sliding", "sticking"])
def test_friction_takes_mu_times_the_normal_impulse_or_stops_the_sliding(friction):
    """Coulomb friction on the slave of the stopped case, sliding at 0.5 m/s along the
    facet: the normal impulse stops the approach of 2.03 m/s; mu = 0.1 takes 0.1 of it
    from the sliding (0.5 -> 0.297 m/s relative), mu = 1 more than stops it, so it
    sticks (0 relative). Momentum is kept to round-off and kinetic energy falls."""
    count, (impulse, tangential), before, after, _, _ = _one_slave_on_a_segment(
        [0.5, -2.0], 1e-3, friction)
    assert count == 1
    assert abs(after[3]) <= 1e-14  # the approach stopped
    if friction == 0.1:
        assert tangential == pytest.approx(friction * impulse, rel=1e-14)
        assert after[4] == pytest.approx(0.5 - friction * 2.03, rel=1e-12)
    else:
        assert tangential < impulse
        assert abs(after[4]) <= 1e-14
    assert np.abs(after[0] - before[0]).max() <= 1e-15
    assert after[1] < before[1]


def test_negative_friction_names_the_fix():
    solid, sph, tags = particle_scene()
    with pytest.raises(ValueError, match="friction = -0.1: the Coulomb coefficient"):
        MasterSlaveCoupling(solid, sph, tags, 2, friction=-0.1)


@serial
def test_friction_slows_particles_sliding_along_the_face(record_property):
    """Particles driven onto the block at 100 m/s while sliding along its face at 50 m/s,
    with mu = 0.2. The tangential impulses are at most mu times the normal ones, and
    equal to them while a particle slides (measured 0.948 of mu sum J: the front row,
    pressed on, comes to stick). The particles' momentum along the face falls by at most
    their sum, and by 0.964 of it (some stuck particles are dragged by the face, which
    friction sets moving); frictionless it stays within 0.5 % of mu sum J. The total
    momentum is kept to 1e-12."""
    runs = {}
    for mu in (0.0, 0.2):
        solid, sph, tags = particle_scene(speed=100.0)
        sph.ps.v[:, 1] = 50.0
        contact = MasterSlaveCoupling(solid, sph, tags, 2, friction=mu)
        sim = Simulation(solid=solid, particles=sph, couplings=[contact])
        p0, along0 = sim.momentum(), sph.momentum()[1]
        sums = {"normal": 0.0, "friction": 0.0}

        def record(s):
            sums["normal"] += contact.diagnostics["impulse"]
            sums["friction"] += contact.diagnostics["friction_impulse"]

        sim.run(SIZE / 24 / 100.0 + 2e-6, callback=record)
        scale = np.sum(sph.ps.m * np.linalg.norm(sph.ps.v, axis=1))
        assert np.abs(sim.momentum() - p0).max() <= 1e-12 * scale
        runs[mu] = (sph.momentum()[1] - along0, sums["normal"], sums["friction"])
    lost, normal, friction = runs[0.2]
    record_property("friction_over_mu_normal", friction / (0.2 * normal))
    record_property("momentum_lost_over_friction", -lost / friction)
    record_property("frictionless_loss_over_mu_normal", runs[0.0][0] / (0.2 * runs[0.0][1]))
    assert normal > 0.0 and friction <= 0.2 * normal * (1.0 + 1e-12)
    assert friction >= 0.9 * 0.2 * normal  # sliding most of the time (measured 0.948)
    assert 0.9 * friction <= -lost <= friction * (1.0 + 1e-12)
    assert abs(runs[0.0][0]) <= 0.005 * 0.2 * runs[0.0][1]
    assert runs[0.0][2] == 0.0


def two_bars(length, cells, width_cells, comm=MPI.COMM_WORLD):
    """Two identical bars [0, L] and [L, 2L] of one quad mesh, touching with separate nodes;
    tags 1 / 2 on the touching faces of bar 1 / 2, 3 on the lateral faces."""
    h = length / cells
    width = width_cells * h
    nodes, quads = [], []
    for bar in range(2):
        base = len(nodes)
        xs = bar * length + h * np.arange(cells + 1)
        for j in range(width_cells + 1):
            nodes.extend([x, j * h] for x in xs)
        row = cells + 1
        for j in range(width_cells):
            for i in range(cells):
                v = base + j * row + i
                quads.append([v, v + 1, v + row, v + row + 1])
    if comm.rank:
        nodes, quads = np.zeros((0, 2)), np.zeros((0, 4))
    mesh = create_mesh(comm, quads, nodes, "quadrilateral")
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    # which bar a facet at x = L belongs to: the side its cell lies on
    tags = tag_boundary_facets(mesh, {1: lambda x: np.isclose(x[0], length),
                                      3: lambda x: np.isclose(x[1], 0.0)
                                      | np.isclose(x[1], width)})
    f2c = mesh.topology.connectivity(tdim - 1, tdim)
    centres = dolfinx.mesh.compute_midpoints(mesh, tdim, np.arange(
        mesh.topology.index_map(tdim).size_local, dtype=np.int32))
    values = tags.values.copy()
    for k, f in enumerate(tags.indices):
        if values[k] == 1 and centres[f2c.links(f)[0], 0] > length:
            values[k] = 2
    tags = dolfinx.mesh.meshtags(mesh, tdim - 1, tags.indices, values)
    return mesh, tags


@serial
@pytest.mark.parametrize("kind", [FacetContact, PenaltyFacetContact])
def test_two_bars_exchange_velocities(kind, record_property):
    """Identical elastic bars (plane strain, lateral rollers) at relative speed v:
    stress rho c_p v / 2 at mid-length, contact time 2 L / c_p, velocities exchanged
    (verification.md section 1); with the penalty contact the energy account (the
    spring's energy is external work) holds to 1 %."""
    length, cells, v = 0.05, 100, 10.0
    mesh, tags = two_bars(length, cells, 2)
    mat = elastic(RHO, E, NU)
    solid = ExplicitSolid(mesh, mat)
    solid.fix(tags, 3, components=(1,))
    xc = solid.x[solid.cells].mean(axis=1)
    bar1 = np.zeros(solid.num_nodes, dtype=bool)
    bar1[solid.cells[xc[:, 0] < length]] = True
    solid.v[:, 0] = np.where(bar1, 0.5 * v, -0.5 * v)
    contact = kind(solid, tags, 1, 2)
    sim = Simulation(solid=solid, couplings=[contact])
    p0 = sim.momentum()
    e0 = 0.5 * float(np.sum(solid.mass[:, None] * solid.v ** 2))
    scale = np.sum(solid.mass) * 0.5 * v
    K, G = E / (3 * (1 - 2 * NU)), E / (2 * (1 + NU))
    c_p = np.sqrt((K + 4 * G / 3) / RHO)
    mid = np.abs(xc[:, 0] - 0.5 * length) < 0.5 * length / cells + 1e-12
    history = {"t": [], "stress": [], "touch": []}

    def record(s):
        history["t"].append(s.t)
        history["stress"].append(float(solid.cauchy_stress()[mid, 0, 0].mean()))
        history["touch"].append(contact.diagnostics["penetrations"] > 0)

    sim.run(2.6 * length / c_p, callback=record)
    t = np.array(history["t"])
    stress = np.array(history["stress"])
    touch = np.flatnonzero(history["touch"])
    contact_time = t[touch[-1]] - t[0] + (t[1] - t[0])
    # plateau at mid-length: from the front's arrival (L/2c) to the release's (3L/2c)
    window = (t > 0.7 * length / c_p) & (t < 1.3 * length / c_p)
    plateau = -stress[window].mean()
    expected = RHO * c_p * v / 2
    m = solid.mass
    v1 = (m[bar1] * solid.v[bar1, 0]).sum() / m[bar1].sum()
    v2 = (m[~bar1] * solid.v[~bar1, 0]).sum() / m[~bar1].sum()
    record_property("stress_ratio", plateau / expected)
    record_property("contact_time_ratio", contact_time / (2 * length / c_p))
    record_property("final_velocities", (v1, v2))
    # axial momentum (the rollers take lateral reactions)
    record_property("axial_momentum_error", abs(sim.momentum()[0] - p0[0]) / scale)
    assert abs(sim.momentum()[0] - p0[0]) <= 1e-12 * scale
    assert plateau == pytest.approx(expected, rel=0.05)
    assert contact_time == pytest.approx(2 * length / c_p, rel=0.05)
    assert v1 == pytest.approx(-0.5 * v, rel=0.05)
    assert v2 == pytest.approx(0.5 * v, rel=0.05)
    if kind is PenaltyFacetContact:
        drift = abs(sim.energy()["total"] - e0) / e0
        record_property("energy_drift", drift)
        assert drift < 0.01


def _sliding_bars(kind, friction):
    """The two bars free (no rollers), closing at 10 m/s and sliding past each other at
    5 m/s, through the contact: bar 1's momentum change, the total momentum change, the
    kinetic energy and the energy account's drift, both over the initial kinetic energy."""
    length, cells = 0.05, 40
    mesh, tags = two_bars(length, cells, 4)
    solid = ExplicitSolid(mesh, elastic(RHO, E, NU))
    solid.set_initial_velocity(lambda x: np.outer([5.0, 2.5], x[0] < length)
                               - np.outer([5.0, 2.5], x[0] >= length))
    contact = kind(solid, tags, 1, 2, friction=friction)
    sim = Simulation(solid=solid, couplings=[contact])
    centres = solid.x[solid.cells].mean(axis=1)
    bar1 = np.zeros(solid.num_nodes, dtype=bool)
    bar1[solid.cells[centres[:, 0] < length]] = True
    m = solid.mass
    p1, p0, e0 = (m[bar1, None] * solid.v[bar1]).sum(axis=0), sim.momentum(), sim.energy()
    kinetic0 = 0.5 * float(np.sum(m[:, None] * solid.v ** 2))
    sim.run(2.4 * length / 5000.0)
    return ((m[bar1, None] * solid.v[bar1]).sum(axis=0) - p1,
            np.abs(sim.momentum() - p0).max(),
            0.5 * float(np.sum(m[:, None] * solid.v ** 2)) / kinetic0,
            (sim.energy()["total"] - e0["total"]) / kinetic0)


@serial
@pytest.mark.parametrize("kind", [FacetContact, PenaltyFacetContact])
def test_fe_contact_friction_takes_mu_times_the_normal_impulse(kind):
    """Two bars sliding past each other at 5 m/s while they collide: bar 1's momentum
    change along the face over the one across it is the contact's friction ratio while
    the faces slide. Measured: frictionless 0.0008 (push-back) and 0.0013 (penalty), the
    faces tilting as the bars deform; mu = 0.02 gives 0.0201 and 0.0206. (From mu of
    about 0.04 on the faces stick locally and the ratio stays at 0.043: the shear the
    bars can take during the 2 L / c_p contact.) Momentum is exact, friction takes
    kinetic energy, and the penalty contact's energy account (its forces external work)
    drifts as frictionless (measured 5.33e-3 against 5.41e-3)."""
    frictionless = _sliding_bars(kind, 0.0)
    sliding = _sliding_bars(kind, 0.02)
    assert abs(frictionless[0][1] / frictionless[0][0]) <= 0.003
    ratio = sliding[0][1] / sliding[0][0]
    assert 0.9 * 0.02 <= ratio <= 0.02 + 0.003
    for run in (frictionless, sliding):
        assert run[1] <= 1e-12 * np.abs(run[0]).max()
    assert sliding[2] < frictionless[2] - 0.01  # measured 0.908 / 0.928, 0.924 / 0.946
    if kind is PenaltyFacetContact:
        assert abs(sliding[3] - frictionless[3]) <= 1e-3


def _bars_in_contact(kind, comm):
    """The two bars of test_two_bars_exchange_velocities (coarser) on ``comm``."""
    length, cells, v = 0.05, 40, 10.0
    mesh, tags = two_bars(length, cells, 2, comm)
    solid = ExplicitSolid(mesh, elastic(RHO, E, NU))
    solid.fix(tags, 3, components=(1,))
    solid.set_initial_velocity(lambda x: np.outer([0.5 * v, 0.0], x[0] < length)
                               - np.outer([0.5 * v, 0.0], x[0] >= length))
    return solid, None, kind(solid, tags, 1, 2), 2.2 * length / 5000.0


def _particles_on_block(kind, comm):
    solid, sph, tags = particle_scene(speed=300.0, comm=comm)
    return solid, sph, MasterSlaveCoupling(solid, sph, tags, 2), SIZE / 24 / 300.0 + 2e-6


def _particles_sliding_on_block(kind, comm):
    """_particles_on_block sliding along the face at 50 m/s, with friction 0.2."""
    solid, sph, tags = particle_scene(speed=300.0, comm=comm)
    ps = getattr(sph, "solver", sph).ps
    ps.v[:, 1] = 50.0
    layer = getattr(sph, "layer", None)
    if layer is not None:
        layer.update_ghosts(["v"])
    contact = MasterSlaveCoupling(solid, sph, tags, 2, friction=0.2)
    return solid, sph, contact, SIZE / 24 / 300.0 + 2e-6


@pytest.mark.parametrize("make, kind", [(_particles_on_block, MasterSlaveCoupling),
                                        (_particles_sliding_on_block, MasterSlaveCoupling),
                                        (_bars_in_contact, FacetContact),
                                        (_bars_in_contact, PenaltyFacetContact)],
                         ids=["master-slave", "master-slave-friction", "facet", "penalty"])
def test_contact_on_ranks_matches_serial(make, kind):
    """The contacts on all ranks of the run against the same scene on one (each rank runs
    it alone): every rank sweeps the same gathered surface and slaves in global-id order,
    so the per-step penetration counts are equal and the momentum and energy agree to
    round-off (on one rank the test compares serial with serial)."""
    runs = []
    for comm in (MPI.COMM_SELF, MPI.COMM_WORLD):
        solid, sph, contact, t_end = make(kind, comm)
        sim = Simulation(solid=solid, particles=sph, couplings=[contact])
        history = []

        def record(s):
            d = contact.diagnostics
            history.append([d["penetrations"], *s.momentum(), s.energy()["total"]])

        sim.run(t_end, callback=record)
        runs.append(np.array(history, dtype=np.float64))
    serial, parallel = runs
    assert serial.shape == parallel.shape
    assert serial[:, 0].max() > 0  # the bodies did touch
    assert np.array_equal(serial[:, 0], parallel[:, 0])
    momentum, energy = slice(1, -1), -1
    difference = np.abs(parallel - serial).max(axis=0)
    assert difference[momentum].max() <= 1e-10 * np.abs(serial[:, momentum]).max()
    assert difference[energy] <= 1e-10 * np.abs(serial[:, energy]).max()


@serial
def test_absent_tag_names_the_fix():
    solid, sph, tags = particle_scene()
    with pytest.raises(ValueError, match="facet tag 7 marks no facet.*pass a tag"):
        MasterSlaveCoupling(solid, sph, tags, 7)
    with pytest.raises(ValueError, match="facet tag 9 marks no facet.*pass a tag"):
        FacetContact(solid, tags, 9, 2)


def test_reach_pairs_equal_brute_force_with_far_field_facets():
    """The pre-filters of ``surface.reach_pairs`` (facets whose reach meets the points'
    box, points in those facets' box) drop no pair: small facets near a cloud beside large
    far-field ones, as on a graded block."""
    from dolfinx_sph.coupling.surface import reach_pairs
    rng = np.random.default_rng(5)
    x = rng.uniform(-1.0, 1.0, (400, 3)) * [1.0, 0.3, 1.0] + [0.0, 0.5, 0.0]
    near = rng.uniform(-1.5, 1.5, (60, 3)) * [1.0, 0.0, 1.0]
    far = rng.uniform(-20.0, 20.0, (40, 3)) * [1.0, 0.0, 1.0]
    centre = np.vstack([near, far])
    reach = np.concatenate([np.full(60, 0.4), np.full(40, 6.0)])
    facet, point = reach_pairs(centre, reach, x)
    found = set(zip(facet.tolist(), point.tolist()))
    dist = np.linalg.norm(centre[:, None, :] - x[None, :, :], axis=2)
    exact = set(zip(*[a.tolist() for a in np.nonzero(dist < reach[:, None])]))
    assert found == exact and len(exact) > 100
