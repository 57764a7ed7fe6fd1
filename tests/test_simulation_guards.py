"""The time loop stops at the step a NaN appears and says where; dt collapse; bad cfl."""

import numpy as np
import pytest
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph import ExplicitSolid, Simulation
from dolfinx_sph.materials import MaterialTable, elastic_aluminium
from dolfinx_sph.sph import SPHSolver, box

serial = pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="a serial SPHSolver")


def _poison_at(step, action):
    def callback(sim):
        if sim.step_count == step:
            action()
    return callback


def test_nan_in_a_cell_is_reported_at_the_next_step_with_its_stage():
    mesh = dolfinx.mesh.create_rectangle(MPI.COMM_WORLD, [[0, 0], [1e-2, 1e-3]], [10, 1],
                                         dolfinx.mesh.CellType.quadrilateral)
    solid = ExplicitSolid(mesh, elastic_aluminium())
    solid.set_initial_velocity([1.0, 0.0])
    sim = Simulation(solid=solid)

    def poison():
        if solid.comm.rank == 0 and solid.num_cells:
            solid.state.S[0, 0, 1] = np.nan

    # the stress update of step 4 makes the cell's force for step 5 (the fused cell pass),
    # whose kick and drift are the first to see it; the cell test of that step names it
    with pytest.raises(FloatingPointError, match=r"NaN/inf at step 5 .* FE nodal positions"):
        sim.run(1e-5, callback=_poison_at(3, poison))


@serial
def test_nan_in_a_particle_names_the_sph_stage_and_a_particle():
    material = elastic_aluminium()
    ps = box([0.0, 0.0], [2e-3, 1e-3], 1e-4, material.rho0, velocity=[5.0, 0.0])
    sph = SPHSolver(ps, MaterialTable([material]))
    sim = Simulation(particles=sph)

    def poison():
        sph.ps.S[7, 0, 1] = np.nan

    with pytest.raises(FloatingPointError,
                       match=r"NaN/inf at step 6 .* SPH acceleration of particle gid \d+"):
        sim.run(1e-5, callback=_poison_at(5, poison))


def test_cfl_at_or_above_the_limit_is_refused_before_any_step():
    mesh = dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, 2, 2)
    solid = ExplicitSolid(mesh, elastic_aluminium())
    with pytest.raises(ValueError, match="unstable at and above"):
        Simulation(solid=solid, cfl=1.2)
