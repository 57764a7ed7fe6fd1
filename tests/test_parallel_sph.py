"""Distributed SPH steps agree with the serial solver, for any number of ranks.

Every rank runs the serial reference (the plain SPHSolver on the whole set) and the
distributed solver starting from all particles on rank 0; after a fixed number of steps the
global sums and the per-particle fields (gathered to rank 0, sorted by global id) must agree
to 1e-10 relative.  Run serially, with ``mpirun -n 2`` and ``-n 3 --oversubscribe``.
"""

import numpy as np
import pytest
from mpi4py import MPI

from dolfinx_sph.parallel.sph_step import DistributedSPH
from dolfinx_sph.sph import SPHSolver, SymmetryPlane
from dolfinx_sph.sph.kernels import SUPPORT
from dolfinx_sph.sph.problems import sod_shock_tube, two_blocks_2d

COMM = MPI.COMM_WORLD
FIELDS = ("x", "v", "rho", "e", "p", "S", "h")


def on_rank0(particles):
    """All particles on rank 0, none elsewhere (the layer decomposes them)."""
    return particles if COMM.rank == 0 else particles.select(np.zeros(0, dtype=np.int64))


def serial_reference(setup, n_steps):
    """The plain serial solver on the whole set: fields sorted by gid and global sums."""
    solver = setup.solver()
    p0 = solver.momentum()
    for _ in range(n_steps):
        solver.step()
    ps = solver.ps
    order = np.argsort(ps.gid[: ps.n_owned])
    fields = {name: getattr(ps, name)[: ps.n_owned][order] for name in FIELDS + ("gid",)}
    sums = {"momentum": solver.momentum(), "kinetic": solver.kinetic_energy(),
            "internal": solver.internal_energy()}
    return fields, sums, p0


def distributed_run(setup, n_steps, **options):
    options = dict(setup.options, **options)
    sph = DistributedSPH(COMM, on_rank0(setup.particles), setup.table, **options)
    p0 = sph.momentum()
    for _ in range(n_steps):
        sph.step()
    sums = {"momentum": sph.momentum(), "kinetic": sph.kinetic_energy(),
            "internal": sph.internal_energy()}
    return sph, sph.gather(FIELDS + ("gid",)), sums, p0


def relative_difference(a, b):
    """max |a - b| over max |b| (0 when both vanish)."""
    scale = float(np.max(np.abs(b)))
    return float(np.max(np.abs(a - b))) / scale if scale > 0 else float(np.max(np.abs(a)))


@pytest.mark.parametrize(
    "make, n_steps",
    [
        (lambda: two_blocks_2d(n=10, speed_factor=0.05), 80),
        (lambda: sod_shock_tube(n_left=80, n_wall=4), 80),
    ],
    ids=["two_blocks_2d", "sod_1d"],
)
def test_distributed_steps_match_serial(make, n_steps):
    ref_fields, ref_sums, _ = serial_reference(make(), n_steps)
    sph, fields, sums, _ = distributed_run(make(), n_steps, threshold=1.2)
    for name in ("kinetic", "internal"):
        assert relative_difference(np.array(sums[name]), np.array(ref_sums[name])) < 1e-10, name
    scale = np.abs(ref_fields["v"]).max() * ref_fields["rho"].mean()
    n = len(ref_fields["gid"])
    assert np.max(np.abs(sums["momentum"] - ref_sums["momentum"])) < 1e-10 * scale * n
    if COMM.rank == 0:
        assert np.array_equal(fields["gid"], ref_fields["gid"])
        worst = {name: relative_difference(fields[name], ref_fields[name]) for name in FIELDS}
        assert max(worst.values()) < 1e-10, worst
    assert COMM.allreduce(sph.solver.ps.n_owned) == len(ref_fields["gid"])
    if COMM.size > 1:
        assert COMM.allreduce(sph.solver.ps.n_ghost) > 0


def test_collision_conserves_momentum():
    setup = two_blocks_2d(n=10, speed_factor=0.05)
    sph, _, sums, p0 = distributed_run(setup, 120, threshold=1.05)
    ps = sph.solver.ps
    owned = slice(0, ps.n_owned)
    scale = COMM.allreduce(float(np.sum(ps.m[owned] * np.linalg.norm(ps.v[owned], axis=1))))
    assert np.max(np.abs(sums["momentum"] - p0)) <= 1e-12 * scale
    assert sph.layer.counters["rebuild"] > 1


def test_symmetry_planes_across_ranks():
    """One block hitting a symmetry plane at x = 0, distributed, equals the two blocks of
    the mirror problem run serially; both sit on a plane at y = 0, which the particles of
    two ranks or more reach (the partition cuts along x first). Each rank mirrors its
    owned and ghost particles: a particle's images within its support are images of
    particles within its support."""
    setup = two_blocks_2d(n=10)
    floor = SymmetryPlane(axis=1, position=0.0)
    full = SPHSolver(setup.particles, setup.table, symmetry=[floor], **setup.options)
    half_particles = setup.particles.select(setup.particles.x[:, 0] > 0.0)
    half = DistributedSPH(COMM, on_rank0(half_particles), setup.table,
                          symmetry=[SymmetryPlane(axis=0, position=0.0), floor],
                          **setup.options)
    while full.time < setup.t_end:
        dt = full.stable_dt()
        full.step(dt)
        half.step(dt)
    fields = half.gather(FIELDS + ("gid",))
    ps = half.solver.ps
    reach = SUPPORT * float(ps.h.max())
    on_floor = bool(np.any(ps.x[: ps.n_owned, 1] < reach))
    # the floor's images were made on both sides of a rank boundary (collectives first:
    # a failed assertion on rank 0 then leaves no rank waiting)
    assert COMM.allreduce(int(on_floor)) >= min(COMM.size, 2)
    if COMM.rank == 0:
        order = {int(g): k for k, g in enumerate(full.ps.gid[: full.ps.n_owned])}
        idx = np.array([order[int(g)] for g in fields["gid"]])
        worst = {name: relative_difference(fields[name], getattr(full.ps, name)[idx])
                 for name in FIELDS}
        assert max(worst.values()) < 1e-9, worst
        # the block, sent at -speed towards the plane, bounced off it
        assert fields["v"][:, 0].mean() > 0.25 * setup.info["speed"]
