"""DistributedParticles over many steps of prescribed motion (no SPH physics).

Particles move with a velocity field that shears, rotates and contracts the cloud, so they
cross rank boundaries (migration), use up the skin (plan rebuilds) and pile up on some ranks
(rebalancing).  After every step each owned particle's neighbours among owned + ghost
particles must be those of a brute-force search over the whole serial cloud (compared by
count, sum and sum of squares of the neighbours' global ids).
"""

import numba
import numpy as np
import pytest
from mpi4py import MPI

from dolfinx_sph.parallel.distributed import DistributedParticles

COMM = MPI.COMM_WORLD
N = 900


def everywhere(flag):
    """True when ``flag`` holds on every rank."""
    return COMM.allreduce(bool(flag), op=MPI.LAND)


def initial():
    rng = np.random.default_rng(21)
    x = rng.random((N, 2))
    return {
        "x": x,
        "h": 0.025 + 0.01 * rng.random(N),
        "gid": np.arange(N, dtype=np.int64),
        "v": np.zeros((N, 2)),
        "S": rng.standard_normal((N, 3, 3)),
    }


def velocity(x):
    """Rotation about the centre plus a contraction towards the corner (0, 0)."""
    c = x - 0.5
    return np.stack((-c[:, 1], c[:, 0]), axis=1) - 0.6 * x


@numba.njit(cache=True)
def neighbour_signature(x, h, gid, n_query):
    """Per query point: count, sum and sum of squares of the gids within r < h_i + h_j."""
    out = np.zeros((n_query, 3))
    for i in range(n_query):
        for j in range(x.shape[0]):
            r2 = 0.0
            for a in range(x.shape[1]):
                r2 += (x[i, a] - x[j, a]) ** 2
            if gid[i] != gid[j] and r2 < (h[i] + h[j]) ** 2:
                out[i, 0] += 1.0
                out[i, 1] += gid[j]
                out[i, 2] += float(gid[j]) ** 2
    return out


def test_neighbours_match_serial_over_steps():
    full = initial()
    mine = np.arange(COMM.rank, N, COMM.size)
    share = {k: v[mine] for k, v in full.items()}
    dp = DistributedParticles(COMM, share, support=2.0, skin_factor=0.3, threshold=1.1)
    x_serial = full["x"].copy()
    dt = 0.004
    for _ in range(60):
        x_serial += dt * velocity(x_serial)
        x = dp.owned("x")
        x += dt * velocity(x)
        dp.owned("v")[:] = velocity(x)
        dp.refresh(["v"])
        f = dp.fields
        local = neighbour_signature(f["x"], f["h"], f["gid"], dp.n_owned)
        serial = neighbour_signature(x_serial, full["h"], full["gid"], N)
        assert everywhere(np.array_equal(local, serial[dp.owned("gid")]))
        assert COMM.allreduce(dp.n_owned) == N
        ghost_v = f["v"][dp.n_owned :]
        assert everywhere(np.array_equal(ghost_v, velocity(f["x"][dp.n_owned :])))
    assert 1 < dp.counters["rebuild"] < 50
    if COMM.size > 1:
        assert dp.counters["migrate"] >= 2
        assert dp.counters["rebalance"] >= 2
    gathered = dp.gather(["gid", "x", "S"])
    if COMM.rank == 0:
        assert np.array_equal(gathered["gid"], full["gid"])
        assert np.array_equal(gathered["x"], x_serial)
        assert np.array_equal(gathered["S"], full["S"])
    else:
        assert gathered is None
    total = dp.global_sum(dp.owned("x"))
    np.testing.assert_allclose(total, x_serial.sum(axis=0), rtol=1e-13)


def test_nan_position_is_reported_on_every_rank():
    full = initial()
    mine = np.arange(COMM.rank, N, COMM.size)
    dp = DistributedParticles(COMM, {k: v[mine] for k, v in full.items()}, support=2.0)
    if COMM.rank == COMM.size - 1:
        dp.owned("x")[0, 0] = np.nan
    message = rf"1 particle position\(s\) are NaN or infinite, on rank\(s\) \[{COMM.size - 1}\]"
    with pytest.raises(ValueError, match="DistributedParticles: " + message):
        dp.refresh(["v"])


def test_bad_options_raise():
    fields = {k: v[:0] for k, v in initial().items()}
    with pytest.raises(ValueError, match="threshold must be"):
        DistributedParticles(COMM, fields, support=2.0, threshold=0.5)
    with pytest.raises(ValueError, match=r"fields lack \['h'\]"):
        DistributedParticles(COMM, {"x": fields["x"], "gid": fields["gid"]}, support=2.0)
