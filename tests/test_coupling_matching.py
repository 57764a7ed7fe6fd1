"""Matching-degree FE-SPH coupling: interface power, momentum, penetration, bad input."""

import numpy as np
import pytest
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph.coupling import MatchingDegreeCoupling, PlainHybridCoupling
from dolfinx_sph.coupling.problems import transmission_bar
from dolfinx_sph.coupling.subcells import subcell_table
from dolfinx_sph.materials import MaterialTable, elastic
from dolfinx_sph.sph import SPHSolver, box

serial = pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the coupling is serial so far")

RHO, E, NU = 2700.0, 70e9, 0.33  # aluminium, verification.md section 2
SIZE = 0.01  # FE block edge, m


def scene(*, n=8, ratio=2.0, speed=100.0, fe_speed=0.0, cls=MatchingDegreeCoupling,
          gap=0.5, **options):
    """Square FE block [0, SIZE]^2 (n x n quads, right face tag 2) and a particle block to
    its right moving at -speed; particle spacing = cell size / ratio."""
    mat = elastic(RHO, E, NU)
    mesh = dolfinx.mesh.create_rectangle(MPI.COMM_WORLD, [[0, 0], [SIZE, SIZE]], [n, n],
                                         dolfinx.mesh.CellType.quadrilateral)
    tags = tag_boundary_facets(mesh, {1: lambda x: np.isclose(x[0], 0.0),
                                      2: lambda x: np.isclose(x[0], SIZE)})
    solid = ExplicitSolid(mesh, mat)
    solid.set_initial_velocity([fe_speed, 0.0])
    dx = SIZE / n / ratio
    ps = box([SIZE + gap * dx, 0.0], [SIZE + gap * dx + 0.6 * SIZE, SIZE], dx, RHO,
             velocity=[-speed, 0.0])
    sph = SPHSolver(ps, MaterialTable([mat]))
    coupling = cls(solid, sph, tags, 2, **options)
    return solid, sph, coupling, tags


@pytest.mark.parametrize("cell", ["triangle", "quadrilateral", "tetrahedron", "hexahedron"])
@pytest.mark.parametrize("eps", [1, 2, 3])
def test_subcells_partition_the_cell(cell, eps):
    """eps^d sub-cells, shape functions sum to one, centroids average to the cell centre."""
    N, _ = subcell_table(cell, eps)
    dim = 2 if cell in ("triangle", "quadrilateral") else 3
    assert N.shape[0] == eps**dim
    assert np.allclose(N.sum(axis=1), 1.0, atol=1e-14)
    assert np.allclose(N.mean(axis=0), 1.0 / N.shape[1], atol=1e-14)


@serial
@pytest.mark.parametrize("cls", [MatchingDegreeCoupling, PlainHybridCoupling])
def test_power_and_momentum_of_a_free_collision(cls):
    """FE block and particle block collide, free in space: at every step the interface power
    on the virtual particles equals the power on the nodes, and momentum is conserved."""
    solid, sph, coupling, _ = scene(fe_speed=20.0, speed=80.0, cls=cls, count_penetrations=True)
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling])
    p0 = sim.momentum()
    scale = (np.sum(solid.mass[:solid.num_owned_nodes]) * 20.0
             + np.sum(sph.ps.m * np.linalg.norm(sph.ps.v, axis=1)))
    worst = {"power": 0.0, "momentum": 0.0, "active": 0, "inside": 0}

    def check(s):
        d = coupling.diagnostics
        if d["virtual_particles"]:
            worst["power"] = max(worst["power"], abs(d["power_virtual"] - d["power_nodes"])
                                 / d["power_abs"])
        worst["momentum"] = max(worst["momentum"], np.abs(s.momentum() - p0).max() / scale)
        worst["active"] = max(worst["active"], d["active_facets"])
        worst["inside"] = max(worst["inside"], d["penetrations"])

    sim.run(3e-6, callback=check)
    assert worst["active"] == 8
    assert worst["power"] <= 1e-12
    assert worst["momentum"] <= 1e-12
    assert worst["inside"] == 0
    # the blocks pushed each other: the FE block gained momentum to the left
    n = solid.num_owned_nodes
    assert (solid.mass[:n] * solid.v[:n, 0]).sum() < 0.5 * solid.mass[:n].sum() * 20.0


@serial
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


@serial
def test_bad_input_names_the_fix():
    solid, sph, coupling, tags = scene()
    with pytest.raises(ValueError, match="marks no facet"):
        MatchingDegreeCoupling(solid, sph, tags, 7)
    with pytest.raises(ValueError, match=r"outside \[1, 2\]"):
        MatchingDegreeCoupling(solid, sph, tags, 2, k=2.5)
    with pytest.raises(ValueError, match="mode"):
        MatchingDegreeCoupling(solid, sph, tags, 2, mode="glued")
    mesh = solid.mesh
    fdim = mesh.topology.dim - 1
    interior = dolfinx.mesh.locate_entities(mesh, fdim, lambda x: np.isclose(x[0], 0.5 * SIZE))
    inner_tags = dolfinx.mesh.meshtags(mesh, fdim, np.sort(interior).astype(np.int32),
                                       np.full(len(interior), 5, dtype=np.int32))
    with pytest.raises(ValueError, match="interior facets"):
        MatchingDegreeCoupling(solid, sph, inner_tags, 5)
    inside = box([0.5 * SIZE, 0.0], [0.6 * SIZE, 0.1 * SIZE], 0.05 * SIZE, RHO)
    with pytest.raises(ValueError, match="4 particles start inside FE cells"):
        MatchingDegreeCoupling(solid, SPHSolver(inside, MaterialTable([elastic(RHO, E, NU)])),
                               tags, 2)


@serial
def test_fe_only_and_particles_only_scenes_run():
    solid, sph, _, _ = scene()
    Simulation(solid=solid).run(1e-7)
    sim = Simulation(particles=sph)
    sim.run(1e-7)
    assert sim.step_count > 0 and sim.t == pytest.approx(1e-7)


@serial
@pytest.mark.xfail(strict=True, reason="measured reflection 8-15 % at L/dx = 1, 2 (see "
                   "docs/coupling.md): the interface force is spread over a kernel depth of "
                   "the FE side while the FE boundary defect sits on the surface nodes")
@pytest.mark.parametrize("ratio", [1.0, 2.0])
def test_transmission_reflects_less_than_two_percent(ratio):
    reference = transmission_bar(ratio, side="fe", coupling="fe")
    result = transmission_bar(ratio, side="fe", reference=reference)
    assert result["reflected"] <= 0.02
    assert result["transmitted"] == pytest.approx(1.0, abs=0.02)
