"""Energy balance of a coupled elastic impact (matching-degree, both force transfers).

The pair equations give each real particle its half of a pair's work; the virtual
particles' half and the surface transfer's power difference go into their cells, and the
account counts both parts at the same instant. What is left of the drift is the
time-integration error: it must be small and fall faster than dt.
"""

import numpy as np
import pytest
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph.coupling import MatchingDegreeCoupling, PlainHybridCoupling
from dolfinx_sph.materials import MaterialTable, elastic
from dolfinx_sph.sph import SPHSolver, box
from dolfinx_sph.sph.solver import DEFAULT_CFL as SPH_CFL

serial = pytest.mark.skipif(MPI.COMM_WORLD.size > 1,
                            reason="exact pair work needs the serial source pairing")

SIZE, CELLS, SPEED = 10e-3, 8, 10.0
MATERIAL = elastic(2700.0, 70e9, 0.3)  # aluminium's density and modulus


def drift(cls, transfer, ratio, scale):
    """Largest |E(t) - E(0)| / E_kin(0) over two wave crossings of the block, with both
    Courant numbers multiplied by ``scale``, and what the coupling gave the cells over
    E_kin(0)."""
    mesh = dolfinx.mesh.create_rectangle(MPI.COMM_WORLD, [[0, 0], [SIZE, SIZE]],
                                         [CELLS, CELLS], dolfinx.mesh.CellType.quadrilateral)
    tags = tag_boundary_facets(mesh, {1: lambda x: np.isclose(x[0], SIZE)})
    solid = ExplicitSolid(mesh, MATERIAL)
    dx = SIZE / CELLS / ratio
    ps = box([SIZE, 0.0], [1.5 * SIZE, SIZE], dx, MATERIAL.rho0, velocity=[-SPEED, 0.0])
    sph = SPHSolver(ps, MaterialTable([MATERIAL]), cfl=SPH_CFL * scale)
    coupling = cls(solid, sph, tags, 1, mode="contact", transfer=transfer)
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling], cfl=0.9 * scale)
    e0 = sim.energy()
    reference = e0["sph_kinetic"]
    worst = [0.0]

    def check(s):
        worst[0] = max(worst[0], abs(s.energy()["total"] - e0["total"]) / reference)

    sim.run(2 * SIZE / 5900.0, callback=check)
    return worst[0], coupling.absorbed_energy / reference


@serial
@pytest.mark.parametrize("cls, transfer", [(MatchingDegreeCoupling, "surface"),
                                           (MatchingDegreeCoupling, None),
                                           (MatchingDegreeCoupling, "foot"),
                                           (PlainHybridCoupling, None)])
def test_coupled_energy_drift_is_small_and_falls_faster_than_dt(cls, transfer,
                                                                record_property):
    """Contact mode; the matching degree's default transfer there is the volume one, whose
    virtual pairs alone go to the cells (measured: drift 0.22 % at the default Courant
    numbers, the cells' share 1.2 % of the impact energy)."""
    coarse, absorbed = drift(cls, transfer, 2.0, 1.0)
    fine, _ = drift(cls, transfer, 2.0, 0.5)
    record_property("energy_drift_cfl_0.9", coarse)
    record_property("energy_drift_cfl_0.45", fine)
    record_property("absorbed_over_kinetic", absorbed)
    assert coarse < 0.01                  # issue 7's bound for elastic runs
    assert fine < 0.45 * coarse           # better than first order in dt
    # the virtual particles' share is a real part of the balance (not round-off)
    assert abs(absorbed) > 4 * coarse


@serial
def test_light_particles_on_a_dense_block_need_the_particles_density():
    """A gas 270 times lighter than the block lying on its face: with virtual particles
    at the cell's density the first gas layer is pulled apart at once (density <= 0);
    at the gas's density the gas expands and the energy balance holds."""
    from dolfinx_sph.materials import Material
    from dolfinx_sph.materials.eos import IdealGasEOS

    gas = Material("gas", 10.0, IdealGasEOS(gamma=1.4))
    results = {}
    for density in ("cell", "particles"):
        mesh = dolfinx.mesh.create_rectangle(MPI.COMM_WORLD, [[0, 0], [SIZE, SIZE]],
                                             [CELLS, CELLS],
                                             dolfinx.mesh.CellType.quadrilateral)
        tags = tag_boundary_facets(mesh, {1: lambda x: np.isclose(x[0], SIZE)})
        solid = ExplicitSolid(mesh, MATERIAL)
        dx = SIZE / CELLS / 2
        ps = box([SIZE, 0.0], [1.5 * SIZE, SIZE], dx, gas.rho0, e0=5e6)
        sph = SPHSolver(ps, MaterialTable([gas]))
        coupling = MatchingDegreeCoupling(solid, sph, tags, 1, virtual_density=density)
        sim = Simulation(solid=solid, particles=sph, couplings=[coupling])
        e0 = sim.energy()["total"]
        try:
            sim.run(10e-6)
            results[density] = abs(sim.energy()["total"] - e0) / e0
        except FloatingPointError as err:
            results[density] = str(err)
    assert "density <= 0" in str(results["cell"])
    assert isinstance(results["particles"], float) and results["particles"] < 0.01
