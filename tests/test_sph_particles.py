"""ParticleSet, generators and bad-input errors."""

import numpy as np
import pytest

from dolfinx_sph.sph import (FIELD_NAMES, ParticleSet, SPHSolver, box, cylinder, disk,
                             from_meshio, merge, ring, shells, sphere)
from dolfinx_sph.sph.problems import elastic_table


def test_generators_mass_and_h():
    ps = box([0, 0, 0], [1e-2, 2e-2, 1e-2], 1e-3, 7800.0, eta=1.5, velocity=[1, 0, 0],
             material=0, body=3)
    assert ps.n == 10 * 20 * 10 and ps.dim == 3
    assert np.allclose(ps.m, 7800.0 * 1e-9) and np.allclose(ps.h, 1.5e-3)
    assert np.all(ps.v[:, 0] == 1.0) and np.all(ps.body == 3)
    d = disk([0, 0], 0.01, 1e-3, 1000.0)
    assert d.m.sum() == pytest.approx(1000.0 * np.pi * 1e-4, rel=0.03)
    s = sphere([0, 0, 0], 0.01, 1e-3, 1000.0)
    assert s.m.sum() == pytest.approx(1000.0 * 4 / 3 * np.pi * 1e-6, rel=0.03)
    c = cylinder([0, 0, 0], 0.005, 0.02, 1e-3, 1000.0, axis=2)
    assert c.m.sum() == pytest.approx(1000.0 * np.pi * 0.005**2 * 0.02, rel=0.03)
    r = ring([0, 0], 0.03, 0.04, 1e-3, 1200.0)
    assert r.m.sum() == pytest.approx(1200.0 * np.pi * (0.04**2 - 0.03**2), rel=1e-12)
    rad = np.linalg.norm(r.x, axis=1)
    assert rad.min() > 0.03 and rad.max() < 0.04



def test_ring_sector_is_a_part_of_the_ring_kept_off_its_edges():
    """A quarter ring: a quarter of the ring's mass exactly, every particle more than 0.3
    spacings inside the two edges (none on a symmetry plane; half a spacing but for the
    rounding of the inner circles' counts), and mirrored twice it is a whole ring of the
    same spacing."""
    dx, rho = 1e-3, 1200.0
    q = ring([0, 0], 0.0, 0.02, dx, rho, sector=0.5 * np.pi)
    assert q.m.sum() == pytest.approx(rho * np.pi * 0.02 ** 2 / 4.0, rel=1e-12)
    rad = np.linalg.norm(q.x, axis=1)
    phi = np.arctan2(q.x[:, 1], q.x[:, 0])
    gap = np.minimum(phi, 0.5 * np.pi - phi) * rad  # arc length to the nearer edge
    assert gap.min() > 0.3 * dx
    whole = np.concatenate([q.x, q.x * [-1, 1], q.x * [1, -1], -q.x])
    spacing = [np.sort(np.linalg.norm(whole - p, axis=1))[1] for p in whole[::97]]
    assert 0.6 * dx < min(spacing) and max(spacing) < 1.2 * dx
    with pytest.raises(ValueError, match="sector"):
        ring([0, 0], 0.0, 0.02, dx, rho, sector=0.0)

def test_shells_ball_is_round_with_exact_mass():
    """Concentric shells: exact mass, a particle at each pole on the axis, and the outer
    shell at R - dx / 2 all round (a lattice sphere is flat at its poles)."""
    R, dx, rho = 5e-3, 5e-4, 2700.0
    ball = shells([0.0, 0.0, 0.0], 0.0, R, dx, rho, axis=1, velocity=[0.0, -1.0, 0.0])
    assert ball.m.sum() == pytest.approx(rho * 4.0 / 3.0 * np.pi * R ** 3, rel=1e-12)
    r = np.linalg.norm(ball.x, axis=1)
    assert r.max() == pytest.approx(R - 0.5 * dx, rel=1e-12)
    lowest = ball.x[np.argmin(ball.x[:, 1])]
    assert np.allclose(lowest, [0.0, -(R - 0.5 * dx), 0.0], atol=1e-15)
    # about one particle per dx^3 (volume / count within 10 % of dx^3)
    assert 4.0 / 3.0 * np.pi * R ** 3 / ball.n == pytest.approx(dx ** 3, rel=0.1)
    assert np.all(ball.v[:, 1] == -1.0)
    with pytest.raises(ValueError, match="r_inner < r_outer"):
        shells([0.0, 0.0, 0.0], R, R, dx, rho)
    with pytest.raises(ValueError, match="dx must be > 0"):
        shells([0.0, 0.0, 0.0], 0.0, R, 0.0, rho)
    with pytest.raises(ValueError, match="dx must be > 0"):
        ring([0.0, 0.0], 0.0, R, -dx, rho)


def test_fields_round_trip_and_ghosts():
    a = box([0, 0], [1, 1], 0.1, 1.0)
    b = box([2, 0], [3, 1], 0.1, 1.0, body=1)
    ps = merge(a, b)
    assert np.array_equal(ps.gid, np.arange(200))
    f = ps.fields()
    assert set(f) == set(FIELD_NAMES) and all(v.shape[0] == 200 for v in f.values())
    ghosts = {k: v[:30] for k, v in b.fields().items()}
    q = ParticleSet.from_fields(f, n_owned=150)
    assert (q.n_owned, q.n_ghost) == (150, 50)
    q.set_ghosts(ghosts)
    assert (q.n_owned, q.n_ghost, q.n) == (150, 30, 180)
    assert np.array_equal(q.x[150:], b.x[:30])


def test_from_meshio(tmp_path):
    meshio = pytest.importorskip("meshio")
    pts = np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0]])
    fname = tmp_path / "pts.vtu"
    meshio.write(str(fname), meshio.Mesh(pts, [("vertex", np.arange(3)[:, None])]))
    ps = from_meshio(str(fname), 1e-3, 1000.0)
    assert ps.dim == 2 and ps.n == 3 and np.allclose(ps.m, 1e-3)


def test_in_mesh_fills_cells():
    dolfinx = pytest.importorskip("dolfinx")
    from mpi4py import MPI

    from dolfinx_sph.sph import in_mesh

    mesh = dolfinx.mesh.create_rectangle(MPI.COMM_SELF, [np.array([0.0, 0.0]),
                                                          np.array([0.01, 0.02])], [3, 5])
    ps = in_mesh(mesh, 1e-3, 1000.0)
    assert ps.n == 10 * 20
    assert np.all((ps.x > 0) & (ps.x < [0.01, 0.02]))


TABLE = elastic_table(1000.0, 1e7, 4e6)


def _bad(field, value):
    ps = box([0, 0], [1e-2, 1e-2], 1e-3, 1000.0)
    getattr(ps, field)[5] = value
    return ps


@pytest.mark.parametrize("field,value,match", [
    ("m", 0.0, "non-positive mass"),
    ("rho", -1.0, "non-positive density"),
    ("h", 0.0, "non-positive smoothing length"),
    ("x", np.nan, "NaN"),
    ("v", np.inf, "NaN or infinite"),
])
def test_bad_particles_raise(field, value, match):
    with pytest.raises(ValueError, match=match):
        SPHSolver(_bad(field, value), TABLE)


def test_empty_set_raises():
    with pytest.raises(ValueError, match="ParticleSet is empty"):
        SPHSolver(ParticleSet(2, 0), TABLE)


def test_overlapping_bodies_reported_with_count():
    a = box([0, 0], [1e-2, 1e-2], 1e-3, 1000.0, body=0)
    b = box([9e-3, 0], [2e-2, 1e-2], 1e-3, 1000.0, body=1)  # one column overlaps exactly
    with pytest.raises(ValueError, match=r"10 particle pairs of different bodies overlap"):
        SPHSolver(merge(a, b), TABLE)
    SPHSolver(merge(a, b), TABLE, allow_overlap=True)  # warning only


def test_bad_options_raise():
    ps = box([0, 0], [1e-2, 1e-2], 1e-3, 1000.0)
    with pytest.raises(ValueError, match="density must be"):
        SPHSolver(ps, TABLE, density="mixed")
    with pytest.raises(ValueError, match="dim must be 1, 2 or 3"):
        ParticleSet(4, 1)
