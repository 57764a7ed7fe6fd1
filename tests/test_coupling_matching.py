"""Matching-degree FE-SPH coupling: interface power, momentum, penetration, bad input.

Run serially, with ``mpirun -n 2`` and ``mpirun -n 3 --oversubscribe``: under MPI the mesh is
partitioned by DOLFINx and the particles are a DistributedSPH; the figures checked are
global (allreduced) and the tolerances those of the serial runs.
"""

import numpy as np
import pytest
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph import Simulation
from dolfinx_sph.coupling import MatchingDegreeCoupling, PlainHybridCoupling
from dolfinx_sph.coupling.problems import (block_and_particles, particle_solver,
                                           solver_particles, transmission,
                                           transmission_case)
from dolfinx_sph.coupling.subcells import subcell_table
from dolfinx_sph.materials import MaterialTable, elastic
from dolfinx_sph.sph import SPHSolver, box

COMM = MPI.COMM_WORLD

RHO, E, NU = 2700.0, 70e9, 0.33  # aluminium, verification.md section 2
SIZE = 0.01  # FE block edge, m
C_BAR = float(np.sqrt(E / RHO))  # bar wave speed, m/s


def scene(*, n=8, ratio=2.0, speed=100.0, fe_speed=0.0, cls=MatchingDegreeCoupling,
          gap=0.5, slide=0.0, comm=COMM, distributed=None, cell="quadrilateral", **options):
    """Square FE block [0, SIZE]^2 (n x n quads or triangles, right face tag 2) and a
    particle block to its right moving at -speed (and at slide along the face); particle
    spacing = cell size / ratio."""
    solid, sph, tags = block_and_particles(size=SIZE, n=n, ratio=ratio, speed=speed,
                                           material=elastic(RHO, E, NU), fe_speed=fe_speed,
                                           gap=gap, slide=slide, comm=comm,
                                           distributed=distributed, cell=cell)
    return solid, sph, cls(solid, sph, tags, 2, **options), tags


def global_sum(comm, value):
    return comm.allreduce(float(value), op=MPI.SUM)


@pytest.mark.parametrize("cell", ["triangle", "quadrilateral", "tetrahedron", "hexahedron"])
@pytest.mark.parametrize("eps", [1, 2, 3])
def test_subcells_partition_the_cell(cell, eps):
    """eps^d sub-cells, shape functions sum to one, centroids average to the cell centre."""
    N, _ = subcell_table(cell, eps)
    dim = 2 if cell in ("triangle", "quadrilateral") else 3
    assert N.shape[0] == eps**dim
    assert np.allclose(N.sum(axis=1), 1.0, atol=1e-14)
    assert np.allclose(N.mean(axis=0), 1.0 / N.shape[1], atol=1e-14)


@pytest.mark.parametrize("cell", ["quadrilateral", "hexahedron"])
@pytest.mark.parametrize("eps", [1, 2, 3])
def test_virtual_particles_follow_the_linear_field_of_their_cell(cell, eps):
    """The interpolation weights of quads and hexes: a virtual particle of a distorted cell
    moves exactly with any affine motion of the nodes (position and velocity), its
    reaction N^T f has no part in the cell's hourglass modes, and from eps = 2 on the
    weights differ from Q1's (they drop its hourglass terms; eps = 1 is the centroid)."""
    from dolfinx_sph.coupling import kernels
    from dolfinx_sph.coupling.subcells import _tensor_centroids, shape_functions
    from dolfinx_sph.fe.kernels import hourglass_base_vectors, vertex_signs

    rng = np.random.default_rng(7)
    tdim = 2 if cell == "quadrilateral" else 3
    nv = 2**tdim
    N, dN = subcell_table(cell, eps)
    corners = 0.5 * (vertex_signs(tdim) + 1.0)  # the reference cell's vertices
    X = (corners + 0.2 * rng.uniform(-1.0, 1.0, (nv, tdim))).reshape(-1, tdim)
    A, c = np.eye(tdim) + 0.3 * rng.standard_normal((tdim, tdim)), rng.standard_normal(tdim)
    A_rate, c_rate = rng.standard_normal((tdim, tdim)), rng.standard_normal(tdim)
    x, v = X @ A.T + c, X @ A_rate.T + c_rate
    cells = np.arange(nv, dtype=np.int32)[None, :]
    ns = N.shape[0]
    X_vp, x_vp, v_vp = np.empty((ns, tdim)), np.empty((ns, tdim)), np.empty((ns, tdim))
    one = np.zeros(1, dtype=np.int64)
    kernels.virtual_kinematics(X, v, cells, one, N, dN, False, X_vp, v_vp, np.zeros(0), 0)
    kernels.virtual_kinematics(x, v, cells, one, N, dN, False, x_vp, v_vp, np.zeros(0), 0)
    assert np.allclose(x_vp, X_vp @ A.T + c, rtol=0.0, atol=1e-13)
    assert np.allclose(v_vp, X_vp @ A_rate.T + c_rate, rtol=0.0, atol=1e-13)
    force = rng.standard_normal((ns, tdim))
    f_nodes = np.zeros((nv, tdim))
    kernels.spread_forces(cells, one, N, force, 0, f_nodes)
    assert np.allclose(f_nodes.sum(axis=0), force.sum(axis=0), rtol=1e-14, atol=1e-14)
    assert np.abs(hourglass_base_vectors(cell) @ f_nodes).max() < 1e-13
    Q1, _ = shape_functions(cell, _tensor_centroids(tdim, eps))
    assert (np.abs(Q1 - N).max() > 0.05) == (eps > 1)


@pytest.mark.parametrize("transfer", ["surface", "volume", "foot"])
@pytest.mark.parametrize("cls", [MatchingDegreeCoupling, PlainHybridCoupling])
def test_power_and_momentum_of_a_free_collision(cls, transfer):
    """FE block and particle block collide, free in space: at every step the power of the
    reactions at their transfer points (the virtual particles themselves with
    transfer="volume"; the particles' feet on the face with "foot", in contact mode)
    equals the power on the nodes, and momentum is conserved."""
    check_power_and_momentum(cls, transfer, "quadrilateral")


def test_feet_on_triangles_keep_power_and_momentum():
    """transfer="foot" on a triangle mesh: the feet's weights are the P1 ones of the
    facet's cell (on the facet's two vertices)."""
    check_power_and_momentum(MatchingDegreeCoupling, "foot", "triangle")


def check_power_and_momentum(cls, transfer, cell):
    """The free collision's power and momentum checks (tied; contact mode for "foot")."""
    mode = "contact" if transfer == "foot" else "tied"
    solid, sph, coupling, _ = scene(fe_speed=20.0, speed=80.0, cls=cls, count_penetrations=True,
                                    transfer=transfer, mode=mode, cell=cell)
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling])
    p0 = sim.momentum()
    ps = solver_particles(sph)
    no = ps.n_owned
    scale = global_sum(COMM, np.sum(solid.mass[:solid.num_owned_nodes]) * 20.0
                       + np.sum(ps.m[:no] * np.linalg.norm(ps.v[:no], axis=1)))
    worst = {"power": 0.0, "momentum": 0.0, "active": 0, "inside": 0}

    def check(s):
        d = coupling.diagnostics
        if d["virtual_particles"]:
            worst["power"] = max(worst["power"], abs(d["power_transfer"] - d["power_nodes"])
                                 / d["power_abs"])
            if transfer in ("volume", "foot"):
                worst["power"] = max(worst["power"], abs(d["power_virtual"] - d["power_nodes"])
                                     / d["power_abs"])
        worst["momentum"] = max(worst["momentum"], np.abs(s.momentum() - p0).max() / scale)
        worst["active"] = max(worst["active"], d["active_facets"])
        worst["inside"] = max(worst["inside"], d["penetrations"])

    # (contact mode: the particles' volumes reach the face at 3.1 us)
    sim.run(6e-6 if transfer == "foot" else 3e-6, callback=check)
    assert worst["active"] == 8
    assert worst["power"] <= 1e-12
    assert worst["momentum"] <= 1e-12
    assert worst["inside"] == 0
    # the blocks pushed each other: the FE block gained momentum to the left
    n = solid.num_owned_nodes
    assert global_sum(COMM, (solid.mass[:n] * solid.v[:n, 0]).sum()) \
        < 0.5 * global_sum(COMM, solid.mass[:n].sum()) * 20.0


@pytest.mark.parametrize("speed", [100.0, 1000.0])
def test_fine_particles_do_not_penetrate(speed):
    """Particles six times finer than the mesh (dx = L/6) driven onto a coarse block: no
    particle inside an FE cell at any step (matching degree eps = 5 here)."""
    solid, sph, coupling, _ = scene(n=4, ratio=6.0, speed=speed, count_penetrations=True)
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling])
    counts, eps = [], []

    def check(s):
        counts.append(coupling.diagnostics["penetrations"])
        eps.append(coupling.diagnostics["eps_histogram"])

    sim.run(2e-6, callback=check)
    assert max(counts) == 0
    assert len(eps[-1]) >= 5 and eps[-1][4] > 0  # the matching degree is 5 on the facets


def test_push_back_puts_the_particles_found_inside_back_out():
    """push_back: the particle column next to the face, moved 0.3 spacings into the
    block's cells and moving in at 100 m/s, is put back out after the drift (none inside
    a cell), and no other particle moves. The impulses conserve the total momentum of
    particles and nodes to 1e-12 and take kinetic energy away (an approach stopped), on
    any partition of the mesh and the particles."""
    solid, sph, coupling, _ = scene(n=4, ratio=3.0, mode="contact", push_back=True)
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling])
    ps = getattr(sph, "solver", sph).ps
    n, dx = ps.n_owned, SIZE / 4 / 3.0
    front = ps.x[:n, 0] < SIZE + 1.5 * dx  # the column a spacing from the face
    ps.x[np.flatnonzero(front), 0] -= 1.3 * dx
    layer = getattr(sph, "layer", None)
    if layer is not None:
        layer.update_ghosts(["x", "v"])
    moved = int(global_sum(COMM, front.sum()))
    assert moved > 0 and coupling.penetrations() == moved
    x_rest = ps.x[:n][~front].copy()
    p0 = sim.momentum()
    k0 = sim.energy()["fe_kinetic"] + sim.energy()["sph_kinetic"]
    coupling.correct(1e-8)
    assert coupling.diagnostics["pushed_back"] == moved
    assert coupling.diagnostics["push_impulse"] > 0.0
    assert coupling.penetrations() == 0
    assert np.array_equal(ps.x[:n][~front], x_rest)
    scale = global_sum(COMM, np.sum(ps.m[:n] * np.linalg.norm(ps.v[:n], axis=1)))
    assert np.abs(sim.momentum() - p0).max() <= 1e-12 * scale
    energy = sim.energy()
    assert energy["fe_kinetic"] + energy["sph_kinetic"] < k0


def test_bad_input_names_the_fix():
    solid, sph, coupling, tags = scene()
    with pytest.raises(ValueError, match="marks no facet"):
        MatchingDegreeCoupling(solid, sph, tags, 7)
    with pytest.raises(ValueError, match=r"outside \[1, 2\]"):
        MatchingDegreeCoupling(solid, sph, tags, 2, k=2.5)
    with pytest.raises(ValueError, match="mode"):
        MatchingDegreeCoupling(solid, sph, tags, 2, mode="glued")
    with pytest.raises(ValueError, match="transfer"):
        MatchingDegreeCoupling(solid, sph, tags, 2, transfer="nodes")
    with pytest.raises(ValueError, match="virtual_density"):
        MatchingDegreeCoupling(solid, sph, tags, 2, virtual_density="solid")
    with pytest.raises(ValueError, match="virtual_stress"):
        MatchingDegreeCoupling(solid, sph, tags, 2, virtual_stress="nodes")
    with pytest.raises(ValueError, match="friction = -0.1: the Coulomb coefficient"):
        MatchingDegreeCoupling(solid, sph, tags, 2, mode="contact", friction=-0.1)
    with pytest.raises(ValueError, match="a tied interface does not slide"):
        MatchingDegreeCoupling(solid, sph, tags, 2, friction=0.2)
    with pytest.raises(ValueError, match="transfer = 'foot' with mode = 'tied'"):
        MatchingDegreeCoupling(solid, sph, tags, 2, transfer="foot")
    with pytest.raises(ValueError, match="needs mode='contact' and friction=None"):
        MatchingDegreeCoupling(solid, sph, tags, 2, transfer="foot", mode="contact",
                               friction=0.1)
    feet = MatchingDegreeCoupling(solid, sph, tags, 2, transfer="foot", mode="contact")
    with pytest.raises(ValueError, match="the scene's only virtual-particle coupling"):
        Simulation(solid=solid, particles=sph, couplings=[feet, coupling])
    with pytest.raises(ValueError, match="pass 'quadrilateral' or 'triangle'"):
        scene(cell="hexahedron")
    mesh = solid.mesh
    fdim = mesh.topology.dim - 1
    interior = dolfinx.mesh.locate_entities(mesh, fdim, lambda x: np.isclose(x[0], 0.5 * SIZE))
    inner_tags = dolfinx.mesh.meshtags(mesh, fdim, np.sort(interior).astype(np.int32),
                                       np.full(len(interior), 5, dtype=np.int32))
    with pytest.raises(ValueError, match="interior facets"):
        MatchingDegreeCoupling(solid, sph, inner_tags, 5)
    inside = box([0.5 * SIZE, 0.0], [0.6 * SIZE, 0.1 * SIZE], 0.05 * SIZE, RHO)
    table = MaterialTable([elastic(RHO, E, NU)])
    with pytest.raises(ValueError, match="4 particles start inside FE cells"):
        MatchingDegreeCoupling(solid, particle_solver(inside, table), tags, 2)
    if COMM.size > 1:
        with pytest.raises(ValueError, match="DistributedSPH"):
            MatchingDegreeCoupling(solid, SPHSolver(inside, table), tags, 2)


def test_fe_only_and_particles_only_scenes_run():
    solid, sph, _, _ = scene()
    Simulation(solid=solid).run(1e-7)
    sim = Simulation(particles=sph)
    sim.run(1e-7)
    assert sim.step_count > 0 and sim.t == pytest.approx(1e-7)


#: The transmission bars far from L/dx = 1 take 20-90 s a run; on 3 ranks (this file's
#: partition check, oversubscribed on 2 cores) only the cheaper ratios run: the
#: distributed bar is the same code at every ratio, and n = 2 runs them all.
TWO_RANKS_AT_MOST = pytest.mark.skipif(COMM.size > 2, reason="a 20-90 s bar: n <= 2 only")
#: Issue 4's L/dx of the transmission tests.
ISSUE_RATIOS = [pytest.param(0.25, marks=TWO_RANKS_AT_MOST), 0.5, 1.0, 2.0,
                pytest.param(4.0, marks=TWO_RANKS_AT_MOST),
                pytest.param(8.0, marks=TWO_RANKS_AT_MOST)]


def test_transmission_case_outside_the_table_names_the_cases():
    """A ratio or side the table does not hold is refused before any run, naming both."""
    for ratio, side in [(3.0, "fe"), (1.0, "left")]:
        with pytest.raises(ValueError, match=r"side 'fe' or 'sph' and L/dx in \[0.25"):
            transmission_case(ratio, side)


@pytest.mark.parametrize("ratio", ISSUE_RATIOS)
def test_transmission_reflects_less_than_two_percent(ratio):
    """Pulse from the FE side through an FE|SPH interface in one material (ramps of 16
    spacings of the coarser side, the all-FE reference at the coupled step). Measured
    R = 0.012 / 0.012 / 0.011 / 0.010 / 0.0081 / 0.0058, T = 1.009 / 1.006 / 1.014 / 1.016
    / 1.0055 / 1.0069 at L/dx = 0.25 / 0.5 / 1 / 2 / 4 / 8. The cells finer than the
    spacing need the kernel-sum consistency of the virtual pairs (without it R = 0.027 /
    0.023 at width 24), and the ratios away from 1 a bar 48 spacings wide (at 24: T =
    1.022 / 1.020 at 0.25 / 0.5 and 1.020 / 1.021 at 4 / 8, the narrow particle half's
    free faces over the long path of the long pulses; docs/coupling.md)."""
    result = transmission_case(ratio, "fe")
    assert result["reflected"] <= 0.02
    assert result["transmitted"] == pytest.approx(1.0, abs=0.02)


@pytest.mark.parametrize("ratio", ISSUE_RATIOS)
def test_pulse_from_the_sph_side_crosses(ratio):
    """The same bar with the pulse launched by a particle wall at the far end of the SPH
    half (reference: the all-SPH bar at the coupled step), the particles' artificial
    viscosity set for an elastic wave. Measured R = 0.0031 / 0.0032 / 0.0038 / 0.0128 /
    0.0178 / 0.0177, T = 0.981 / 0.984 / 0.986 / 0.987 / 0.988 / 0.986 at L/dx = 0.25 /
    0.5 / 1 / 2 / 4 / 8 (with the shock defaults T = 0.956 / 0.971 at 1 / 2: the
    viscosity's own plateau decay before the interface; docs/coupling.md)."""
    result = transmission_case(ratio, "sph")
    assert result["reflected"] <= 0.02
    assert result["transmitted"] == pytest.approx(1.0, abs=0.02)


def test_shear_pulse_crosses_the_tied_interface():
    """A shear pulse (v_y, sigma_xy, at c_s = c_0 / sqrt 2 for nu = 0) from the FE side
    crosses the tied interface at L/dx = 1, 16-spacing ramps. The FE half's lateral faces
    are rollers (the plane wave's v_x = 0); the particles' are free and cannot carry
    sigma_xy, so the bar is 200 spacings wide and probed within 6 spacings of its axis,
    out of reach of the edge waves until the run ends. Measured: incident 1.002 rho c_s v,
    R = 0.0098, T = 1.005 (docs/coupling.md; a coupling that carried only normal pair
    forces would give T near 0)."""
    result = transmission(1.0, side="fe", wave="s", ramp=16.0, width=200, band=6.0)
    assert result["incident"] == pytest.approx(result["expected"], rel=0.02)
    assert result["reflected"] <= 0.02
    assert result["transmitted"] == pytest.approx(1.0, abs=0.02)


@pytest.fixture(scope="module")
def bar_pulses():
    """The L/dx = 1 bar of test_transmission_reflects_less_than_two_percent with a
    compressive and a tensile pulse, tied and in contact mode (each mode's default
    virtual stress: the cells' tied, the particles' in contact), and a compressive one
    in contact mode with the cells' stress on the virtual particles."""
    pulses = {(mode, sign): transmission(1.0, side="fe", ramp=16.0, width=24, mode=mode,
                                         speed=sign)
              for mode in ("tied", "contact") for sign in (1.0, -1.0)}
    pulses["contact-cells", 1.0] = transmission(1.0, side="fe", ramp=16.0, width=24,
                                                mode="contact", speed=1.0,
                                                virtual_stress="cell")
    return pulses


def test_tied_interface_carries_tension_as_it_carries_compression(bar_pulses):
    """A tensile pulse crosses the tied interface as a compressive one does (linear
    elasticity: same |T|). Measured R = 0.012, T = 1.031 (compression 0.011, 1.014): the
    tensile overshoot is the SPH bar's own (an all-SPH bar: plateau +4.9 % of rho c v in
    tension, -1.5 % in compression, no artificial viscosity in tension; docs/coupling.md)."""
    pull, push = bar_pulses["tied", -1.0], bar_pulses["tied", 1.0]
    assert pull["incident"] > 0.0 > push["incident"]  # tension and compression
    assert pull["reflected"] <= 0.02
    assert pull["transmitted"] == pytest.approx(push["transmitted"], abs=0.02)


def test_contact_interface_separates_under_tension(bar_pulses):
    """Contact mode: compression crosses, tension opens the interface and comes back as
    from a free end (measured R = 1.013, T = 0.002).

    The compression's figures depend on the virtual stress (docs/coupling.md, "Flat
    contact"). With the particles' (contact mode's default, and its volume transfer)
    measured R = 0.036, T = 1.055: the virtual particles take the stress of particles up
    to a support beyond the interface, which passes the pulse as a slightly stiffer layer
    would. With the cells' (and the surface transfer) R = 0.037, T = 1.016: the gate
    leaves the second particle row without virtual neighbours."""
    push, pull = bar_pulses["contact", 1.0], bar_pulses["contact", -1.0]
    tied = bar_pulses["tied", 1.0]["transmitted"]
    assert push["transmitted"] == pytest.approx(tied, abs=0.05)
    assert push["reflected"] <= 0.06
    cells = bar_pulses["contact-cells", 1.0]
    assert cells["transmitted"] == pytest.approx(tied, abs=0.02)
    assert cells["reflected"] <= 0.05
    assert abs(pull["transmitted"]) < 0.02
    assert pull["reflected"] == pytest.approx(1.0, abs=0.05)


def sliding_contact(friction):
    """The particle block driven onto the FE block at 100 m/s while sliding along its face
    at 50 m/s, contact mode, 4 us: (the particles' momentum change, the total momentum
    change over the scale of the momenta, the energy drift over the initial kinetic
    energy, the most particles capped in a step)."""
    solid, sph, coupling, _ = scene(slide=50.0, mode="contact", friction=friction)
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling])
    ps = solver_particles(sph)
    no = ps.n_owned
    momentum0, total0 = ps.m[:no] @ ps.v[:no], sim.momentum()
    energy0 = sim.energy()
    scale = global_sum(COMM, np.sum(ps.m[:no] * np.linalg.norm(ps.v[:no], axis=1)))
    capped = [0]

    def record(s):
        capped[0] = max(capped[0], coupling.diagnostics.get("friction_capped", 0))

    sim.run(4e-6, callback=record)
    change = np.array([global_sum(COMM, value) for value in ps.m[:no] @ ps.v[:no]
                       - momentum0])
    energy = sim.energy()
    return (change, np.abs(sim.momentum() - total0).max() / scale,
            abs(energy["total"] - energy0["total"]) / energy0["sph_kinetic"], capped[0])


def test_contact_friction_caps_the_shear_at_mu_times_the_normal_force():
    """Sliding contact (:func:`sliding_contact`). The only force on the particle block from
    outside is the virtual pairs', so its momentum change along the face over the one
    across it is the contact's friction ratio. Frictionless (mu = 0) it is 0 (measured
    8e-4: the face tilts as the block deforms); at mu = 0.1 the particles slide, capped at
    every step, and it is -mu (measured -0.0969); with friction=None the pairs' shear
    passes whole (measured -0.216, stickier than mu = 0.1). Momentum is exact, and the
    energy balance closes with the cut's work given back to the internal energies
    (drift 8.3e-4 of the kinetic energy at mu = 0, as 1.05e-3 without friction; leaving
    that work out, 0.118)."""
    ratios = {}
    for mu in (None, 0.0, 0.1):
        change, momentum, drift, capped = sliding_contact(mu)
        assert change[0] > 0.0  # pushed back
        ratios[mu] = change[1] / change[0]
        assert momentum <= 1e-12
        assert drift <= 2e-3
        assert (capped > 0) == (mu is not None)
    assert abs(ratios[0.0]) <= 0.005
    assert -0.1 * (1.0 + 1e-9) <= ratios[0.1] <= -0.09
    assert ratios[None] < -0.15


def test_contacts_of_one_scene_share_one_friction():
    """Every coupling's virtual particles go through one force pass: contact couplings
    with different friction are refused before any step, and the merged sources of two
    with the same friction keep it (a tied part, with zero normals, takes no cap)."""
    from dolfinx_sph.simulation import _merge_sources
    from dolfinx_sph.sph import Sources
    solid, sph, coupling, tags = scene(mode="contact", friction=0.1)
    other = MatchingDegreeCoupling(solid, sph, tags, 1, mode="contact")
    with pytest.raises(ValueError, match=r"share one friction law"):
        Simulation(solid=solid, particles=sph, couplings=[coupling, other])
    x, one = np.zeros((2, 2)), np.ones(2)
    normal = np.array([[1.0, 0.0], [1.0, 0.0]])
    parts = [Sources(x, x, one, one, one, one, one, face=x, normal=normal, friction=0.1),
             Sources(x, x, one, one, one, one, one, face=x, normal=normal, friction=0.1),
             Sources(x, x, one, one, one, one, one)]
    merged = _merge_sources(parts)
    assert merged.friction == 0.1 and len(merged) == 6
    assert np.all(merged.normal[4:] == 0.0)


def test_separation_and_recompaction_between_two_walls():
    """A particle block between two FE blocks fixed at their outer faces, contact mode on
    both inner faces: it hits the right block, bounces off, crosses the gap and hits the
    left one. No NaN, no particle inside a cell at any step, the block's velocity reverses
    twice (measured: 50 -> -42.4 -> 36.0 m/s), and the total energy stays within 1 % of
    the initial kinetic energy (measured 0.20 %; elastic:
    what the contact takes from the block's motion, 28 % at the first hit (rebound at
    42.4 m/s), goes into the bodies' vibrations and stays in the total)."""
    from dolfinx_sph.fe import ExplicitSolid, shapes, tag_boundary_facets
    wall, gap, block, n = 4.0e-3, 0.5e-3, 4.0e-3, 8
    dx, speed = block / n, 50.0
    left, right = (-wall, 0.0), (block + 2.0 * gap, block + 2.0 * gap + wall)
    mesh = shapes.from_pieces(COMM, [
        shapes.box_geometry([left[0], 0.0], [left[1], block], [n, n]),
        shapes.box_geometry([right[0], 0.0], [right[1], block], [n, n])])
    tags = tag_boundary_facets(mesh, {
        1: lambda x: np.isclose(x[0], left[1]) | np.isclose(x[0], right[0]),
        2: lambda x: np.isclose(x[0], left[0]) | np.isclose(x[0], right[1])})
    material = elastic(RHO, E, NU)
    solid = ExplicitSolid(mesh, material)
    solid.fix(tags, 2)
    ps = box([gap, 0.0], [gap + block, block], dx, RHO, velocity=[speed, 0.0])
    sph = particle_solver(ps, MaterialTable([material]), comm=COMM)
    coupling = MatchingDegreeCoupling(solid, sph, tags, 1, mode="contact",
                                      count_penetrations=True)
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling])
    kinetic0 = sim.energy()["sph_kinetic"]
    total0 = sim.energy()["total"]
    history = {"v": [], "inside": [], "drift": []}

    def record(s):
        p = solver_particles(sph)
        no = p.n_owned
        momentum = global_sum(COMM, np.sum(p.m[:no] * p.v[:no, 0]))
        history["v"].append(momentum / global_sum(COMM, p.m[:no].sum()))
        history["inside"].append(coupling.diagnostics["penetrations"])
        history["drift"].append(abs(s.energy()["total"] - total0) / kinetic0)

    # to the right wall (gap / speed), a contact of about 2 block / c, back across the two
    # gaps (the rebound is slower: measured 42.4 m/s) and the second contact
    sim.run(gap / speed + 2.0 * gap / (0.7 * speed) + 8.0 * block / C_BAR, callback=record)
    v = np.array(history["v"])
    assert np.all(np.isfinite(v))
    assert max(history["inside"]) == 0
    assert max(history["drift"]) < 0.01
    signs = np.sign(v[np.abs(v) > 0.5 * speed])
    reversals = np.count_nonzero(np.diff(signs) != 0)
    assert reversals == 2, f"the block's velocity reversed {reversals} times, not twice"


def collision_history(comm, distributed, cls, transfer, t_end=3e-6, mode="tied",
                      **options):
    """The free collision of test_power_and_momentum_of_a_free_collision: the total reaction
    on the virtual particles at every step, the final energies and momentum (options: the
    coupling's)."""
    solid, sph, coupling, _ = scene(fe_speed=20.0, speed=80.0, cls=cls, comm=comm,
                                    distributed=distributed, count_penetrations=True,
                                    transfer=transfer, mode=mode, **options)
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling])
    history = {"t": [], "force": [], "virtual": [], "inside": []}

    def record(s):
        d = coupling.diagnostics
        history["t"].append(s.t)
        history["force"].append(d["force"].copy())
        history["virtual"].append(d["virtual_particles"])
        history["inside"].append(d["penetrations"])

    sim.run(t_end, callback=record)
    out = {k: np.array(v) for k, v in history.items()}
    energy = sim.energy()
    out["energy"] = np.array([energy[k] for k in sorted(energy)])
    out["momentum"] = sim.momentum()
    return out


@pytest.mark.parametrize("transfer", ["surface", "volume"])
@pytest.mark.parametrize("cls", [MatchingDegreeCoupling, PlainHybridCoupling])
def test_distributed_coupling_matches_serial(cls, transfer):
    """The free collision with the mesh partitioned over all ranks and DistributedSPH
    particles (on one rank: DistributedSPH against SPHSolver) against the serial run on
    each rank (COMM_SELF): the same virtual-particle count and total reaction at every
    step, and the same energies and momentum, to round-off (measured 1.4e-14 / 1.9e-14 of
    the largest reaction at n = 2 for the two transfers)."""
    par = collision_history(COMM, True, cls, transfer)
    ref = collision_history(MPI.COMM_SELF, False, cls, transfer)
    assert_agree(par, ref)


@pytest.mark.parametrize("options", [{"virtual_stress": "cell"},
                                     {"virtual_stress": "particles"},
                                     {"friction": 0.1, "slide": 30.0},
                                     {"transfer": "foot"}],
                         ids=["cell", "particles", "friction", "foot"])
def test_distributed_contact_mode_matches_serial(options):
    """Contact mode through the rebound (8 us): the virtual particles that the particles
    pull are dropped, under MPI by their owner on the reaction summed over the copies; the
    same particles are dropped at every step as serially, with the same reactions. With
    the particles' stress the owner sums its copies' Shepard sums: every real particle
    counted once on any partition. With friction (the particles sliding along the face)
    each rank caps its owned particles' shear and the cuts return with the reactions on
    the copies. With the feet each rank locates its own particles' feet on the gathered
    facets and sends their resultants to the facets' owners."""
    options = dict(options)
    transfer = options.pop("transfer", "surface")
    par = collision_history(COMM, True, MatchingDegreeCoupling, transfer, 8e-6, "contact",
                            **options)
    ref = collision_history(MPI.COMM_SELF, False, MatchingDegreeCoupling, transfer, 8e-6,
                            "contact", **options)
    assert ref["virtual"].min() < ref["virtual"].max()  # some were dropped
    assert_agree(par, ref)


def assert_agree(par, ref):
    """Per-step virtual-particle counts equal, times, reactions, impulse, energies and
    momentum to 1e-10 relative (dt follows the state: round-off reaches it)."""
    assert len(par["t"]) == len(ref["t"])
    assert np.allclose(par["t"], ref["t"], rtol=1e-10, atol=0.0)
    assert np.array_equal(par["virtual"], ref["virtual"])
    assert par["virtual"].max() > 0 and par["inside"].max() == 0
    scale = np.abs(ref["force"]).max()
    assert np.abs(par["force"] - ref["force"]).max() <= 1e-10 * scale
    impulse = np.diff(par["t"], prepend=0.0) @ par["force"]
    impulse_ref = np.diff(ref["t"], prepend=0.0) @ ref["force"]
    assert np.abs(impulse - impulse_ref).max() <= 1e-10 * np.abs(impulse_ref).max()
    assert np.allclose(par["energy"], ref["energy"], rtol=1e-10,
                       atol=1e-10 * np.abs(ref["energy"]).max())
    p_scale = np.abs(ref["momentum"]).max()
    assert np.abs(par["momentum"] - ref["momentum"]).max() <= 1e-10 * p_scale


@pytest.mark.parametrize("nfv", [2, 3, 4])
def test_transfer_points_are_projections_on_the_facet(nfv):
    """facet_transfer: the facet-node weights of a point above a (distorted) facet
    interpolate its projection on the facet, sum to one, and pick the nearest facet."""
    from dolfinx_sph.coupling import kernels
    dim = 2 if nfv == 2 else 3
    base = {2: [[0, 0], [1, 0]], 3: [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
            4: [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1.2, 1.1, 0]]}[nfv]
    x = np.array(base + [[p[0] + 5.0] + p[1:] for p in base], dtype=float)
    facets = np.array([np.arange(nfv), np.arange(nfv) + nfv])
    centre = np.array([x[f].mean(axis=0) for f in facets])
    rng = np.random.default_rng(1)
    on = {2: lambda: [rng.uniform(0.1, 0.9), 0.0],
          3: lambda: [rng.uniform(0.05, 0.45), rng.uniform(0.05, 0.45), 0.0],
          4: lambda: [rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8), 0.0]}[nfv]
    proj = np.array([on() for _ in range(20)])
    if nfv == 4:
        # points of the bilinear face at parameters (u, w)
        u, w = proj[:, 0:1], proj[:, 1:2]
        proj = ((1 - u) * (1 - w) * x[0] + u * (1 - w) * x[1] + (1 - u) * w * x[2]
                + u * w * x[3])
    points = proj.copy()
    points[:, dim - 1] -= rng.uniform(0.1, 0.5, len(points))  # below the facet
    weight, node = np.empty((len(points), nfv)), np.empty((len(points), nfv), dtype=np.int64)
    facet = np.empty(len(points), dtype=np.int64)
    kernels.nearest_centre(points, centre, 1.0, facet)
    kernels.facet_transfer(points, x, facets, facet, weight, node)
    assert (node < nfv).all()
    assert np.allclose(weight.sum(axis=1), 1.0, atol=1e-14)
    assert np.allclose(np.einsum("ia,iad->id", weight, x[node]), proj, atol=1e-10)
