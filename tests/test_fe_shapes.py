"""Structured body meshes: their volume, orientation and the errors on bad input."""

import numpy as np
import pytest
from mpi4py import MPI

from dolfinx_sph.fe import ExplicitSolid, shapes
from dolfinx_sph.fe.kernels import cell_kernels
from dolfinx_sph.materials import elastic_aluminium

RHO = elastic_aluminium().rho0


def _volume_and_min_jacobian(mesh):
    solid = ExplicitSolid(mesh, elastic_aluminium())
    volume = solid.comm.allreduce(solid.mass[:solid.num_owned_nodes].sum(), op=MPI.SUM)
    signed = cell_kernels(solid.cell_name).signed_volumes(solid.x, solid.cells)
    return volume / RHO, solid.comm.allreduce(signed.min(initial=np.inf),
                                                              op=MPI.MIN)


def _polygon_area_ratio(segments):
    """Area of an inscribed regular polygon over the circle's."""
    return segments / (2 * np.pi) * np.sin(2 * np.pi / segments)


@pytest.mark.parametrize("cell", ["quadrilateral", "triangle"])
def test_disc_area_converges_to_pi_r2(cell):
    ratios = []
    for n in (8, 16, 32):
        volume, jmin = _volume_and_min_jacobian(
            shapes.disc(MPI.COMM_WORLD, (1.0, -2.0), 0.5, n, cell=cell))
        assert jmin > 0.0
        ratios.append(volume / (np.pi * 0.25))
    # boundary nodes lie on the circle: 4 m segments, m = n / 2 core cells per edge; the
    # segments are not uniform, so allow 40 % more error than the regular polygon
    for n, ratio in zip((8, 16, 32), ratios):
        assert 0.0 < 1.0 - ratio < 1.4 * (1.0 - _polygon_area_ratio(2 * n))
    assert 1.0 - ratios[-1] < 0.3 * (1.0 - ratios[0])


def test_annulus_area_and_orientation():
    volume, jmin = _volume_and_min_jacobian(shapes.annulus(MPI.COMM_WORLD, 0.010, 0.013, 3, 90))
    exact = np.pi * (0.013**2 - 0.010**2)
    assert jmin > 0.0
    assert abs(volume / exact - _polygon_area_ratio(90)) < 1e-12


def test_ball_volume_converges():
    errors = []
    for n in (6, 12):
        volume, jmin = _volume_and_min_jacobian(shapes.ball(MPI.COMM_WORLD, (0, 0, 0), 1.0, n))
        assert jmin > 0.0
        errors.append(1.0 - volume / (4.0 / 3.0 * np.pi))
    # second order in the cell size: the error falls by about 4 when n doubles
    assert 0.0 < errors[1] < 0.3 * errors[0] and errors[0] < 0.15


def test_two_bodies_in_one_mesh_share_no_node():
    pieces = [shapes.box_geometry([0, 0], [2, 1], [4, 2]),
              shapes.disc_geometry([1.0, 2.0], 0.5, 8)]
    mesh = shapes.from_pieces(MPI.COMM_WORLD, pieces)
    volume, jmin = _volume_and_min_jacobian(mesh)
    nodes = sum(len(x) for x, _ in pieces)
    assert mesh.geometry.index_map().size_global == nodes
    assert jmin > 0.0
    assert abs(volume - 2.0 - np.pi * 0.25) < 0.05


def test_bad_input_names_the_fix():
    with pytest.raises(ValueError, match="r_inner < r_outer"):
        shapes.annulus_geometry(0.02, 0.01, 2, 40)
    with pytest.raises(ValueError, match="at least one"):
        shapes.from_pieces(MPI.COMM_WORLD, [])
    with pytest.raises(ValueError, match="same cell type"):
        shapes.from_pieces(MPI.COMM_WORLD, [shapes.box_geometry([0, 0], [1, 1], [1, 1]),
                                            shapes.box_geometry([0, 0], [1, 1], [1, 1],
                                                                cell="triangle")])
    with pytest.raises(ValueError, match="must be an integer >= 4"):
        shapes.disc_geometry([0, 0], 1.0, 2)
    with pytest.raises(ValueError, match="hexahedron"):
        shapes.box_geometry([0, 0, 0], [1, 1, 1], [1, 1, 1], cell="tetrahedron")


def test_tube_volume_and_orientation():
    """The extruded ring: its volume is the ring's polygon area times the length."""
    n_around = 48
    volume, jmin = _volume_and_min_jacobian(
        shapes.tube(MPI.COMM_WORLD, 0.010, 0.012, 0.03, 2, n_around, 5))
    exact = np.pi * (0.012**2 - 0.010**2) * 0.03
    assert jmin > 0.0
    assert abs(volume / exact - _polygon_area_ratio(n_around)) < 1e-12


def test_graded_box_keeps_its_core_cells_and_volume():
    cell, core, growth = 1.0e-3, 3.0e-3, 1.25
    axis = shapes.graded_axis(0.02, cell, core, growth)
    steps = np.diff(axis)
    assert axis[0] == 0.0 and axis[-1] == pytest.approx(0.02, rel=1e-12)
    assert np.allclose(steps[:3], cell)                 # uniform up to the core
    assert np.allclose(steps[4:-1] / steps[3:-2], growth)  # then geometric
    assert steps.max() < 1.5 * growth * steps[-2]       # the last one only stretched
    across = np.concatenate([-axis[:0:-1], axis])
    mesh = shapes.from_pieces(MPI.COMM_WORLD, [shapes.tensor_geometry([across, -axis[::-1],
                                                                       across])])
    volume, jmin = _volume_and_min_jacobian(mesh)
    assert volume == pytest.approx(0.04 * 0.02 * 0.04, rel=1e-12)
    assert jmin > 0
    with pytest.raises(ValueError, match="growth >= 1"):
        shapes.graded_axis(1.0, 0.1, 0.2, 0.9)
    with pytest.raises(ValueError, match="strictly increasing"):
        shapes.tensor_geometry([np.array([0.0, 1.0]), np.array([1.0, 0.0])])
