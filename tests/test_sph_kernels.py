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


def test_verlet_list_rebuilds_only_past_half_skin():
    rng = np.random.default_rng(3)
    x = rng.random((400, 2))
    h = np.full(400, 0.05)
    vl = VerletList(skin_factor=0.4)
    assert vl.update(x, h, 400)
    assert vl.n_builds == 1
    skin = vl.skin
    # every particle moves by less than skin/2: the list stays, and still holds every pair
    step = 0.45 * skin * rng.standard_normal((400, 2)) / np.sqrt(2.0)
    step *= np.minimum(1.0, 0.49 * skin / np.linalg.norm(step, axis=1))[:, None]
    x2 = x + step
    assert not vl.update(x2, h, 400)
    assert _brute(x2, h, x2, h, True) <= _pairs(vl.offsets, vl.indices)
    # one particle moving past skin/2 triggers a rebuild
    x2[0] += 0.6 * skin
    assert vl.update(x2, h, 400)
    assert vl.n_builds == 2
