"""SPH kernels and neighbour search: normalisation, moment identity, brute-force pairs."""

import numpy as np
import pytest

from dolfinx_sph.sph import (CUBIC_SPLINE, SUPPORT, WENDLAND_C2, VerletList, box,
                             cross_pairs, kernel_gradient_factor, kernel_value,
                             neighbour_pairs)
from dolfinx_sph.sph.equations import moment_matrix, summation_density
from dolfinx_sph.sph import neighbours
from dolfinx_sph.sph.kernels import kernel_code

KERNELS = [CUBIC_SPLINE, WENDLAND_C2]
#: h/dx of the lattice sums: the discrete identities converge to the continuum ones as
#: h/dx grows (about 1e-2 at h/dx = 1.3, below 1e-3 from h/dx = 3 for both kernels).
ETA_IDENTITY = 3.0


@pytest.mark.parametrize("kind", KERNELS)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_kernel_normalisation_and_gradient(kind, dim):
    h = 1.0
    # radial quadrature of the integral of W over space
    r = np.linspace(0.0, SUPPORT * h, 200001)
    w = np.array([kernel_value(kind, dim, ri, h) for ri in r[::100]])
    rr = r[::100]
    measure = {1: 2.0, 2: 2.0 * np.pi * rr, 3: 4.0 * np.pi * rr**2}[dim]
    f = measure * w
    # the trapezoidal rule written out (numpy 2 renamed np.trapz)
    assert np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(rr)) == pytest.approx(1.0, abs=1e-3)
    assert kernel_value(kind, dim, SUPPORT * h, h) == 0.0
    # gradient factor against a central difference of W
    for ri in (0.3, 0.9, 1.1, 1.7):
        eps = 1e-6
        dw = (kernel_value(kind, dim, ri + eps, h) - kernel_value(kind, dim, ri - eps, h)) / (
            2 * eps)
        assert kernel_gradient_factor(kind, dim, ri, h) * ri == pytest.approx(dw, rel=1e-6)


@pytest.mark.parametrize("kind", KERNELS)
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_lattice_sums(kind, dim):
    """sum_j m_j W_ij = rho and sum_j V_j (x_j - x_i) (x) grad_i W_ij = I, to 1e-3."""
    dx = 1.0 / {1: 64, 2: 40, 3: 20}[dim]
    ps = box([0.0] * dim, [1.0] * dim, dx, 1.0, eta=ETA_IDENTITY)
    off, ind = neighbour_pairs(ps.x, ps.h)
    inner = np.all(np.abs(ps.x - 0.5) < 0.5 - SUPPORT * ps.h[0] - dx, axis=1)
    assert inner.sum() > 0
    M = np.zeros((ps.n, dim, dim))
    moment_matrix(kind, dim, ps.n, off, ind, ps.x, ps.m, ps.rho, ps.h, M)
    rho = np.zeros(ps.n)
    summation_density(kind, dim, ps.n, off, ind, ps.x, ps.m, ps.h, rho)
    assert np.abs(M[inner] - np.eye(dim)).max() < 1e-3
    assert np.abs(rho[inner] - 1.0).max() < 1e-3


def test_kernel_code():
    assert kernel_code("wendland_c2") == WENDLAND_C2
    with pytest.raises(ValueError, match="unknown SPH kernel"):
        kernel_code("gaussian")


def _brute(xq, hq, xs, hs, self_exclude):
    d = np.linalg.norm(xq[:, None, :] - xs[None, :, :], axis=-1)
    inside = d < 0.5 * SUPPORT * (hq[:, None] + hs[None, :])
    if self_exclude:
        np.fill_diagonal(inside, False)
    return set(zip(*np.nonzero(inside)))


def _pairs(off, ind):
    return {(i, int(j)) for i in range(off.shape[0] - 1) for j in ind[off[i]:off[i + 1]]}


def _clouds(dim, rng):
    n = 600
    yield "random", rng.random((n, dim))
    centres = rng.random((5, dim))
    yield "clustered", (centres[rng.integers(0, 5, n)] + 0.02 * rng.standard_normal((n, dim)))
    m = {1: 300, 2: 20, 3: 8}[dim]
    yield "lattice", box([0.0] * dim, [1.0] * dim, 1.0 / m, 1.0).x


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("variable_h", [False, True])
def test_pairs_match_brute_force(dim, variable_h):
    rng = np.random.default_rng(dim + 10 * variable_h)
    for name, x in _clouds(dim, rng):
        n = x.shape[0]
        h0 = 1.3 * n ** (-1.0 / dim)
        h = h0 * (0.5 + rng.random(n)) if variable_h else np.full(n, h0)
        off, ind = neighbour_pairs(x, h)
        assert _pairs(off, ind) == _brute(x, h, x, h, True), name
        # the pair set is symmetric
        pairs = _pairs(off, ind)
        assert all((j, i) in pairs for i, j in pairs)
        xq = rng.random((50, dim))
        hq = np.full(50, h0)
        off, ind = cross_pairs(xq, hq, x, h)
        assert _pairs(off, ind) == _brute(xq, hq, x, h, False), name


@pytest.mark.parametrize("dim", [1, 2, 3])
@pytest.mark.parametrize("n_query", [60, 900])
def test_cross_pairs_of_distant_sets_match_brute_force(dim, n_query):
    # queries mostly far from the sources (the box filters drop them), a few with a large
    # h that reach in from afar, and sources beyond every query's reach; below and above
    # the one-thread size
    rng = np.random.default_rng(dim + n_query)
    xs = rng.random((400, dim))
    hs = 0.05 * (0.5 + rng.random(400))
    xs[:100, 0] += 3.0  # out of every query's reach
    xq = rng.random((n_query, dim))
    xq[:, 0] -= 1.2 * rng.random(n_query)
    hq = np.full(n_query, 0.04)
    hq[:5] = 1.0
    xq[1:5, 0] = -0.9
    # query 0 reaches the first source only through that source's own h
    j = 100 + int(np.argmin(xs[100:, 0]))
    xq[0] = xs[j]
    xq[0, 0] -= 0.5 * SUPPORT * (1.0 + hs[j]) - 1e-4
    off, ind = cross_pairs(xq, hq, xs, hs)
    expected = _brute(xq, hq, xs, hs, False)
    assert _pairs(off, ind) == expected
    assert (0, j) in expected and not any(j < 100 for _, j in expected)
    # no source within reach, the queries outside the sources' box or in an empty middle
    # of it (two clusters): every row empty
    ends = xs.copy()
    ends[:, 0] = 0.1 * rng.random(400) + 0.9 * (rng.random(400) < 0.5)
    for shift, sources in ((-10.0, xs), (0.0, ends)):
        far = xq.copy()
        far[:, 0] = 0.5 + shift
        off, ind = cross_pairs(far, np.full(n_query, 0.04), sources, hs)
        assert off.shape == (n_query + 1,) and not off.any() and ind.shape == (0,)


def test_cross_pairs_over_a_sparse_grid_match_brute_force():
    # two small clusters far apart: the grid over both has 13e6 cells for 400 sources, so
    # rows are found by binary search in the sorted keys, not from dense cell starts
    rng = np.random.default_rng(11)
    xs = np.concatenate([0.02 * rng.random((200, 3)), 1.0 + 0.02 * rng.random((200, 3))])
    hs = 0.004 * (0.5 + rng.random(400))
    xq = xs[::3] + 0.003 * rng.standard_normal((134, 3))
    hq = np.full(134, 0.005)
    off, ind = cross_pairs(xq, hq, xs, hs)
    expected = _brute(xq, hq, xs, hs, False)
    assert len(expected) > 1000
    assert _pairs(off, ind) == expected


def test_cross_pairs_reject_a_grid_past_the_key_range():
    xs = np.array([[0.0, 0.0, 0.0], [1e7, 1e7, 1e7]])
    with pytest.raises(ValueError, match="spans too many cells"):
        cross_pairs(xs, np.full(2, 1e-3), xs, np.full(2, 1e-3))


@pytest.mark.parametrize("one_pass_slots", [0, 2**25])
def test_both_list_builds_match_brute_force(monkeypatch, one_pass_slots):
    # the list over more candidates than the one-pass slots is built in two distance passes
    monkeypatch.setattr(neighbours, "_ONE_PASS_SLOTS", one_pass_slots)
    rng = np.random.default_rng(7)
    x = rng.random((700, 3))
    h = 0.08 * (0.5 + rng.random(700))
    off, ind = neighbour_pairs(x, h)
    assert _pairs(off, ind) == _brute(x, h, x, h, True)


def _holds_every_pair(vl, x, h):
    """Both lists of vl hold every pair within the support at x, h (the half list once)."""
    pairs = _brute(x, h, x, h, True)
    upper = {(i, j) for i, j in pairs if j > i}
    return pairs <= _pairs(vl.offsets, vl.indices) \
        and upper <= _pairs(vl.half_offsets, vl.half_indices)


@pytest.mark.parametrize("speed, standalone_filters", [(0.01, True), (0.1, False)])
def test_verlet_lists_hold_every_pair_as_particles_drift(speed, standalone_filters):
    """Particles drifting at `speed` skins per step (each its own direction): after every
    step both lists hold every pair. Slowly, the half list gets a skin of its own, much
    smaller, and is filtered between rebuilds; fast, it keeps the whole skin and only
    rebuilds come (one every skin / (2 speed) steps or later)."""
    rng = np.random.default_rng(3)
    x = rng.random((400, 2))
    h = np.full(400, 0.05)
    vl = VerletList(skin_factor=0.4)
    assert vl.update(x, h, 400)
    skin = vl.skin
    direction = rng.standard_normal((400, 2))
    velocity = speed * skin * direction / np.linalg.norm(direction, axis=1)[:, None]
    steps = 60
    smaller = 0
    for _ in range(steps):
        x = x + velocity
        vl.update(x, h, 400)
        assert _holds_every_pair(vl, x, h)
        smaller += vl.half_indices.shape[0] < vl.upper_indices.shape[0]
    assert vl.n_builds - 1 <= steps * 2 * speed  # no rebuild before the skin is used up
    if standalone_filters:
        assert vl.n_filters > 2 * vl.n_builds
        assert vl.half_skin < 0.5 * skin and smaller > steps - 5
    else:
        assert vl.n_filters == vl.n_builds and vl.half_skin == skin and smaller == 0
    with pytest.raises(ValueError, match="steps_per_filter must be >= 0"):
        VerletList(steps_per_filter=-1)


def test_verlet_list_ignores_a_common_motion():
    """A pair's distance changes by at most |u_i - u_j|: a translated set keeps its list,
    and an impactor closing on a target at rest is rebuilt after one skin, not half."""
    rng = np.random.default_rng(5)
    target = rng.random((300, 3)) * [1.0, 1.0, 0.5]
    impactor = rng.random((300, 3)) * [1.0, 1.0, 0.5] + [0.0, 0.0, 0.52]
    x = np.vstack([target, impactor])
    h = np.full(600, 0.06)
    vl = VerletList(skin_factor=0.4, steps_per_filter=0)  # one skin: the half list's too
    vl.update(x, h, 600)
    skin = vl.skin
    jitter = 0.05 * skin * rng.uniform(-1.0, 1.0, (600, 3)) / np.sqrt(3.0)
    # 20 skins of translation (and a little jitter): the same lists, every pair in them
    moved = x + [3.0 * skin, -20.0 * skin, 1.0 * skin] + jitter
    assert vl.action(moved, h, 600) is None
    assert _holds_every_pair(vl, moved, h)
    assert vl.drift(moved, h) == pytest.approx(np.ptp(jitter, axis=0).dot(
        np.ptp(jitter, axis=0)) ** 0.5, rel=1e-12)
    # the impactor closes by 0.95 skin (the 2 max|u| bound rebuilt past 0.5): the same
    # lists, and they hold every pair, those formed across the gap too
    closing = x.copy()
    closing[300:, 2] -= 0.95 * skin
    assert vl.action(closing, h, 600) is None
    assert _brute(closing, h, closing, h, True) - _brute(x, h, x, h, True)
    assert _holds_every_pair(vl, closing, h)
    closing[300:, 2] -= 0.1 * skin
    assert vl.update(closing, h, 600)
    assert _holds_every_pair(vl, closing, h)


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_drift_bound_in_claimed_chunks_equals_numpy(dim):
    """The drift bound min(2 max|u|, diagonal of the box around all u) plus the support's
    growth, against numpy, for the one-thread build and the threaded one in 1 to 37
    chunks (each a chunk's share: more chunks than points leaves some empty)."""
    import numba
    rng = np.random.default_rng(11)
    n = 301
    x_ref = rng.random((n, dim))
    u = 1e-3 * rng.standard_normal((n, dim)) + 0.2  # a common motion and a spread
    h_ref = np.full(n, 0.05)
    h = h_ref * (1.0 + 0.01 * rng.random(n))
    x = x_ref + u
    u = x - x_ref
    box = np.ptp(u, axis=0)
    diagonal = np.sqrt(box @ box)
    assert diagonal < 2.0 * np.linalg.norm(u, axis=1).max()  # the common motion is out
    expected = neighbours._drift_bound_serial(1, 1, x, x_ref, h, h_ref, n)
    assert expected == (pytest.approx(diagonal, rel=1e-15), np.max(h - h_ref))
    for threads in range(1, numba.get_num_threads() + 1):
        for n_chunks in (1, 7, 37, n + 5):
            got = neighbours._drift_bound_threads(threads, n_chunks, x, x_ref, h, h_ref, n)
            assert got == expected, (threads, n_chunks)
    assert neighbours._drift(x, x_ref, h, h_ref) == expected[0] + SUPPORT * expected[1]
    # a translation alone: 2 max|u| is the larger bound, the box's diagonal 0
    assert neighbours._drift_bound_threads(2, 5, x_ref + 0.3, x_ref, h_ref, h_ref, n) == \
        (pytest.approx(0.0, abs=1e-15), 0.0)
    # no points: no drift
    empty = np.zeros((0, dim))
    assert neighbours._drift_bound_threads(2, 4, empty, empty, np.zeros(0), np.zeros(0),
                                           0) == (0.0, 0.0)
