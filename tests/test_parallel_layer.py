"""MPI layer on plain field dicts: RCB, migration, ghosts, send/return, load balance, errors.

Runs on any number of ranks (CI: serial and ``mpirun -n 2``; also ``-n 3 --oversubscribe``).
Every rank builds the same global particle set from a seed and starts with a round-robin
share of it, so the expected answers are known everywhere.  Checks are reduced over ranks
before asserting, so a failure on one rank fails the test on all ranks instead of hanging.
"""

import numpy as np
import pytest
from mpi4py import MPI

from dolfinx_sph.parallel import (
    attach_ghosts,
    ghost_exchange,
    load_imbalance,
    migrate,
    needs_rebalance,
    owned_bounding_boxes,
    rcb_decompose,
    rcb_owner,
    return_to_owner,
    send_to_boxes,
    send_to_ranks,
    update_ghosts,
)

COMM = MPI.COMM_WORLD


def everywhere(flag):
    """True when ``flag`` holds on every rank."""
    return COMM.allreduce(bool(flag), op=MPI.LAND)


def global_set(n, dim, seed=1):
    """The same random particle set on every rank: fields of all n particles."""
    rng = np.random.default_rng(seed)
    x = rng.random((n, dim))
    return {
        "x": x,
        "v": rng.standard_normal((n, dim)),
        "S": rng.standard_normal((n, 3, 3)),
        "h": 0.02 + 0.02 * rng.random(n),
        "gid": np.arange(n, dtype=np.int64),
        "mat": (np.arange(n) % 3).astype(np.int32),
    }


def local_share(fields):
    """Round-robin share of the global set for this rank."""
    mine = np.arange(COMM.rank, len(fields["gid"]), COMM.size)
    return {k: v[mine].copy() for k, v in fields.items()}


def gather_sorted(fields):
    """All ranks' fields concatenated and sorted by gid (on every rank)."""
    out = {}
    order = None
    for name in sorted(fields):
        arr = np.concatenate(COMM.allgather(fields[name]))
        if order is None:
            order = np.argsort(np.concatenate(COMM.allgather(fields["gid"])), kind="stable")
        out[name] = arr[order]
    return out


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_rcb_balanced_disjoint_boxes_covering_domain(dim):
    full = global_set(3001, dim)
    dec = rcb_decompose(COMM, local_share(full)["x"])
    owned = migrate(COMM, dec, local_share(full))
    counts = np.array(COMM.allgather(len(owned["gid"])))
    depth = int(np.ceil(np.log2(COMM.size))) if COMM.size > 1 else 0
    assert counts.sum() == 3001
    assert counts.max() - counts.min() <= depth
    assert everywhere(np.all(dec.owner_of(owned["x"]) == COMM.rank))
    lo = np.maximum(dec.box_lo, dec.bounds_lo)
    hi = np.minimum(dec.box_hi, dec.bounds_hi)
    me = COMM.rank
    inside = np.all((owned["x"] >= dec.box_lo[me]) & (owned["x"] < dec.box_hi[me]))
    assert everywhere(inside)
    for a in range(COMM.size):
        for b in range(a + 1, COMM.size):
            overlap = (np.minimum(dec.box_hi[a], dec.box_hi[b])
                       - np.maximum(dec.box_lo[a], dec.box_lo[b]))
            assert overlap.min() <= 0.0
    volume = np.prod(dec.bounds_hi - dec.bounds_lo)
    assert np.isclose(np.prod(hi - lo, axis=1).sum(), volume, rtol=1e-12, atol=0)
    probe = np.random.default_rng(7).uniform(-2, 3, (500, dim))
    owner = rcb_owner(dec.axis, dec.cut, dec.child, probe)
    for r in range(COMM.size):
        hit = probe[owner == r]
        assert np.all((hit >= dec.box_lo[r]) & (hit < dec.box_hi[r]))


def test_rcb_weights_balance_work():
    full = global_set(2000, 2)
    full["w"] = np.where(full["x"][:, 0] < 0.3, 4.0, 1.0)
    mine = local_share(full)
    dec = rcb_decompose(COMM, mine["x"], weights=mine["w"])
    owned = migrate(COMM, dec, mine)
    work = np.array(COMM.allgather(owned["w"].sum()))
    depth = int(np.ceil(np.log2(COMM.size))) if COMM.size > 1 else 0
    assert work.max() - work.min() <= 4.0 * depth
    assert load_imbalance(COMM, owned["w"].sum()) <= 1.0 + 4.0 * depth / work.mean()


def test_rcb_from_one_rank_and_identical_on_all_ranks():
    full = global_set(999, 2)
    mine = full if COMM.rank == 0 else {k: v[:0] for k, v in full.items()}
    dec = rcb_decompose(COMM, mine["x"])
    cuts = COMM.allgather(dec.cut)
    assert all(np.array_equal(c, cuts[0]) for c in cuts)
    owned = migrate(COMM, dec, mine)
    assert COMM.allreduce(len(owned["gid"])) == 999
    if COMM.size > 1:
        assert not needs_rebalance(COMM, len(owned["gid"]), threshold=1.2)
        assert needs_rebalance(COMM, len(mine["gid"]), threshold=1.2)


def test_migration_round_trip_preserves_the_set():
    full = global_set(1500, 2, seed=3)
    start = local_share(full)
    start["home"] = np.full(len(start["gid"]), COMM.rank, dtype=np.int64)
    dec = rcb_decompose(COMM, start["x"])
    owned = migrate(COMM, dec, start)
    shift = 0.31 * np.array([1.0, -0.5])
    moved = dict(owned, x=owned["x"] + shift)
    again = migrate(COMM, dec, moved)
    assert COMM.allreduce(len(again["gid"])) == 1500
    assert everywhere(np.all(dec.owner_of(again["x"]) == COMM.rank))
    again["x"] = again["x"] - shift
    back, _ = send_to_ranks(COMM, again["home"], again)
    order = np.argsort(back["gid"])
    for name in start:
        assert back[name].dtype == start[name].dtype
        np.testing.assert_allclose(back[name][order], start[name], rtol=1e-15, atol=1e-15)
    collected = gather_sorted(owned)
    for name in full:
        assert np.array_equal(collected[name], full[name])


@pytest.mark.parametrize("per_particle", [False, True])
def test_ghosts_find_every_neighbour_across_ranks(per_particle):
    full = global_set(1200, 2, seed=5)
    dec = rcb_decompose(COMM, local_share(full)["x"])
    owned = migrate(COMM, dec, local_share(full))
    h_max = COMM.allreduce(owned["h"].max() if len(owned["h"]) else 0.0, op=MPI.MAX)
    radius = owned["h"] + h_max if per_particle else 2.0 * h_max
    plan = ghost_exchange(COMM, owned, radius)
    fields = attach_ghosts(plan, owned)
    n_own = plan.n_owned
    x, h = fields["x"], fields["h"]
    d = np.linalg.norm(x[:n_own, None, :] - x[None, :, :], axis=2)
    gid = fields["gid"]
    local_counts = ((d < h[:n_own, None] + h[None, :]) & (gid[:n_own, None] != gid)).sum(axis=1)
    d_all = np.linalg.norm(full["x"][:, None, :] - full["x"][None, :, :], axis=2)
    near = (d_all < full["h"][:, None] + full["h"][None, :]) & ~np.eye(1200, dtype=bool)
    serial_counts = near.sum(axis=1)
    assert COMM.allreduce(int(local_counts.sum())) == int(serial_counts.sum())
    counts = gather_sorted({"gid": fields["gid"][:n_own], "n": local_counts})
    assert np.array_equal(counts["n"], serial_counts)
    assert everywhere(len(np.unique(fields["gid"])) == plan.n_total)
    assert COMM.size > 1 or plan.n_ghost == 0


def test_update_ghosts_resends_selected_fields_only():
    full = global_set(800, 2, seed=9)
    dec = rcb_decompose(COMM, local_share(full)["x"])
    owned = migrate(COMM, dec, local_share(full))
    plan = ghost_exchange(COMM, owned, 0.15)
    fields = attach_ghosts(plan, owned)
    n_own = plan.n_owned
    rho_before = fields["h"][n_own:].copy()
    fields["v"][:n_own] = fields["gid"][:n_own, None] * np.array([2.0, -1.0])
    fields["S"][:n_own] = fields["gid"][:n_own, None, None] * 0.5
    fields["h"][:n_own] = -1.0
    update_ghosts(plan, fields, ["v", "S"])
    g = fields["gid"][n_own:]
    assert np.array_equal(fields["v"][n_own:], g[:, None] * np.array([2.0, -1.0]))
    assert np.array_equal(fields["S"][n_own:], np.ones((len(g), 3, 3)) * g[:, None, None] * 0.5)
    assert np.array_equal(fields["h"][n_own:], rho_before)
    assert np.array_equal(plan.ghost_source, dec.owner_of(fields["x"][n_own:]))
    assert everywhere(np.all(plan.ghost_source != COMM.rank))


def test_send_to_ranks_and_return_to_owner_sum_over_copies():
    full = global_set(600, 2, seed=11)
    dec = rcb_decompose(COMM, local_share(full)["x"])
    owned = migrate(COMM, dec, local_share(full))
    offsets, ranks = dec.ranks_near(owned["x"], 0.1)
    copies = np.diff(offsets)
    assert everywhere(np.all(copies >= 1))
    received, route = send_to_ranks(COMM, ranks, owned, offsets=offsets)
    lo, hi = dec.box_lo[COMM.rank], dec.box_hi[COMM.rank]
    gap = np.maximum(np.maximum(lo - received["x"], received["x"] - hi), 0.0)
    assert everywhere(np.all(np.linalg.norm(gap, axis=1) <= 0.1))
    force = received["v"] * (COMM.rank + 1)
    values = {"f": force, "one": np.ones(route.n_recv), "gid": received["gid"]}
    back = return_to_owner(route, values)
    assert np.array_equal(back["one"], copies.astype(float))
    assert np.array_equal(back["gid"], owned["gid"] * copies)
    expected = np.zeros_like(owned["v"])
    for i in range(len(copies)):
        for r in ranks[offsets[i] : offsets[i + 1]]:
            expected[i] += owned["v"][i] * (r + 1)
    np.testing.assert_allclose(back["f"], expected, rtol=1e-14, atol=0)
    lists = [list(ranks[offsets[i] : offsets[i + 1]]) for i in range(len(copies))]
    same, _ = send_to_ranks(COMM, lists, owned, names=["gid"])
    assert np.array_equal(same["gid"], received["gid"])


def test_return_to_owner_rejects_a_wrong_row_count_on_every_rank():
    full = global_set(200, 2, seed=5)
    dec = rcb_decompose(COMM, local_share(full)["x"])
    owned = migrate(COMM, dec, local_share(full))
    offsets, ranks = dec.ranks_near(owned["x"], 0.1)
    _, route = send_to_ranks(COMM, ranks, owned, offsets=offsets)
    rows = route.n_recv + (1 if COMM.rank == COMM.size - 1 else 0)
    with pytest.raises(ValueError, match=rf"not so on rank\(s\) \[{COMM.size - 1}\]"):
        return_to_owner(route, {"f": np.ones(rows)})
    back = return_to_owner(route, {"f": np.ones(route.n_recv)}, check=False)
    assert np.array_equal(back["f"], np.diff(offsets).astype(float))


@pytest.mark.parametrize("check", [True, False])
def test_send_to_boxes_reaches_every_rank_with_a_point_in_reach(check):
    """Items (the coupling's virtual particles) reach every rank owning a target (a real
    particle) within their radius; the per-copy values come back summed."""
    targets = migrate(COMM, rcb_decompose(COMM, local_share(global_set(400, 2))["x"]),
                      local_share(global_set(400, 2)))
    items = local_share(global_set(90, 2, seed=5))
    radius = 0.02 + 0.1 * items["h"]
    lo, hi = owned_bounding_boxes(COMM, targets["x"])
    received, route = send_to_boxes(COMM, items, radius, lo, hi, check=check)
    # brute force: pairs (item gid, target owner rank) within the radius
    all_items = gather_sorted(items)
    all_x = np.concatenate(COMM.allgather(targets["x"]))
    owner = np.repeat(np.arange(COMM.size), COMM.allgather(len(targets["x"])))
    r_all = 0.02 + 0.1 * all_items["h"]
    dist = np.linalg.norm(all_items["x"][:, None, :] - all_x[None, :, :], axis=2)
    need = {(int(g), int(owner[j])) for g, j in zip(*np.nonzero(dist <= r_all[:, None]))}
    got = set()
    for rank, gids in enumerate(COMM.allgather(received["gid"])):
        got.update((int(g), rank) for g in gids)
    assert need <= got
    assert need  # the test reaches some rank at all
    back = return_to_owner(route, {"one": np.ones(route.n_recv)})
    assert np.array_equal(back["one"], np.diff(route_offsets(route, len(items["x"]))))


def route_offsets(route, n):
    """Copies per local item of a route, as CSR offsets."""
    return np.concatenate(([0], np.cumsum(np.bincount(route.send_index, minlength=n))))


def test_send_to_boxes_rejects_a_bad_radius_on_every_rank():
    items = local_share(global_set(30, 2))
    lo, hi = owned_bounding_boxes(COMM, items["x"])
    radius = np.full(len(items["x"]), 0.1)
    if COMM.rank == COMM.size - 1 and len(radius):
        radius[0] = -1.0
    with pytest.raises(ValueError, match="radius"):
        send_to_boxes(COMM, items, radius, lo, hi)


def test_nan_positions_raise_on_every_rank():
    full = global_set(100, 2)
    mine = local_share(full)
    if COMM.rank == COMM.size - 1:
        mine["x"][0, 1] = np.nan
    message = rf"1 particle position\(s\) are NaN or infinite, on rank\(s\) \[{COMM.size - 1}\]"
    with pytest.raises(ValueError, match="rcb_decompose: " + message):
        rcb_decompose(COMM, mine["x"])
    dec = rcb_decompose(COMM, local_share(full)["x"])
    with pytest.raises(ValueError, match="migrate: 1 particle position"):
        migrate(COMM, dec, mine)
    with pytest.raises(ValueError, match="ghost_exchange: 1 particle position"):
        ghost_exchange(COMM, mine, 0.1)


def test_empty_regions_raise():
    n = COMM.size - 1
    x = np.random.default_rng(0).random((n, 2)) if COMM.rank == 0 else np.zeros((0, 2))
    message = rf"rcb_decompose: {n} particle\(s\) cannot give each of the {COMM.size} ranks"
    with pytest.raises(ValueError, match=message):
        rcb_decompose(COMM, x)
    if COMM.size > 1:
        same = np.full((50, 2), 0.5)
        message = r"cannot be cut into non-empty regions \(coincident positions\?\)"
        with pytest.raises(ValueError, match=message):
            rcb_decompose(COMM, same)
    with pytest.raises(ValueError, match="weights must be"):
        rcb_decompose(COMM, np.random.default_rng(0).random((10, 2)), weights=-np.ones(10))
    with pytest.raises(ValueError, match="threshold must be"):
        needs_rebalance(COMM, 10, threshold=0.9)


def test_mismatched_fields_raise():
    full = global_set(100, 2)
    mine = local_share(full)
    dec = rcb_decompose(COMM, mine["x"])
    short = dict(mine, h=mine["h"][:-1])
    message = r"migrate: field arrays shorter than the particle count on rank\(s\) \[0"
    with pytest.raises(ValueError, match=message):
        migrate(COMM, dec, short)
    if COMM.size > 1:
        if COMM.rank == 1:
            mine["h"] = mine["h"].astype(np.float32)
        message = r"migrate: field names, dtypes or shapes differ from rank 0's on rank\(s\)"
        with pytest.raises(ValueError, match=message):
            migrate(COMM, dec, mine)
