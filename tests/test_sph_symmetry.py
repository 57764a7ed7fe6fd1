"""Symmetry planes: half of a mirror-symmetric problem with a plane equals the full one."""

import numpy as np
import pytest

from dolfinx_sph.sph import SPHSolver, SymmetryPlane
from dolfinx_sph.sph.problems import noh_1d, two_blocks_2d

FIELDS = ("x", "v", "rho", "e", "p", "S")


def _lockstep(setup, keep, plane, t_end):
    """Run the full problem and its half `keep` with `plane` at the same time steps."""
    full = setup.solver()
    half_particles = setup.particles.select(keep)
    half = SPHSolver(half_particles, setup.table, symmetry=[plane], **setup.options)
    while full.time < t_end:
        dt = full.stable_dt()
        full.step(dt)
        half.step(dt)
    return full, half


def _by_gid(ps, gids):
    order = {int(g): k for k, g in enumerate(ps.gid[: ps.n_owned])}
    return np.array([order[int(g)] for g in gids])


def _difference(full, half):
    """Largest field difference of the half's particles over the field's scale."""
    idx = _by_gid(full.ps, half.ps.gid)
    worst = {}
    for name in FIELDS:
        a = getattr(half.ps, name)
        b = getattr(full.ps, name)[idx]
        worst[name] = float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))
    return worst


def test_noh_half_with_plane_equals_full():
    """1-D Noh on x > 0 with a plane at x = 0 (summation density, conductivity)."""
    setup = noh_1d(n=200)
    full, half = _lockstep(setup, setup.particles.x[:, 0] > 0.0,
                           SymmetryPlane(axis=0, position=0.0), 0.3)
    worst = _difference(full, half)
    assert max(worst.values()) < 1e-9, worst
    # the half has half the full energy, conserved as in the full problem
    ratio = (half.kinetic_energy() + half.internal_energy()) / (
        full.kinetic_energy() + full.internal_energy())
    assert ratio == pytest.approx(0.5, rel=1e-12)


def test_block_hitting_plane_equals_two_blocks():
    """2-D elastic block hitting a plane = two blocks colliding (tensor stress mirrored)."""
    setup = two_blocks_2d(n=10)
    full, half = _lockstep(setup, setup.particles.x[:, 0] > 0.0,
                           SymmetryPlane(axis=0, position=0.0), setup.t_end)
    worst = _difference(full, half)
    assert max(worst.values()) < 1e-9, worst
    # the block, sent at -speed towards the plane, bounced off it
    assert half.ps.v[:, 0].mean() > 0.25 * setup.info["speed"]


def test_bad_planes_raise():
    setup = two_blocks_2d(n=4)
    with pytest.raises(ValueError, match="distinct axes below dim"):
        setup.solver(symmetry=[SymmetryPlane(axis=2)])
    with pytest.raises(ValueError, match="axis must be 0, 1 or 2"):
        SymmetryPlane(axis=3)
