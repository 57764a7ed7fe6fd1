"""Coupling kernels: the binned facet searches give what a scan of every facet gives."""

import numpy as np
import pytest

from dolfinx_sph.coupling import kernels


def _scan_nearest(points, centre):
    """Nearest centre of each point by a scan of all of them (lowest index of equals)."""
    r2 = ((points[:, None, :] - centre[None, :, :]) ** 2).sum(axis=2)
    return np.argmin(r2, axis=1)  # the first of equal minima


def _surface_centres(dim, n, rng, jitter):
    """Centres of an n (x n) facet surface on the plane y = 0, spacing 1, jittered."""
    axes = [np.arange(n, dtype=float)] * (dim - 1)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dim - 1)
    centre = np.insert(grid, 1, 0.0, axis=1) if dim == 3 else np.column_stack(
        [grid[:, 0], np.zeros(len(grid))])
    return centre + jitter * rng.uniform(-0.5, 0.5, centre.shape)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("jitter", [0.0, 0.3], ids=["lattice", "jittered"])
def test_nearest_centre_equals_the_scan(dim, jitter):
    """Points near and far from a surface of 1000 (2-D) or 900 (3-D) facet centres, on
    the lattice (many exact ties: points midway between centres) and jittered: the
    binned search returns the scan's index for every point, also for bins smaller and
    larger than the spacing."""
    rng = np.random.default_rng(3)
    n = 1000 if dim == 2 else 30
    centre = _surface_centres(dim, n, rng, jitter)
    span = centre.max(axis=0) - centre.min(axis=0)
    near = centre.min(axis=0) + rng.uniform(-0.1, 1.1, (2000, dim)) * np.maximum(span, 3.0)
    near[:, 1] = rng.uniform(-3.0, 0.5, len(near))
    ties = centre[:-1] + 0.5 * (centre[1:] - centre[:-1])  # midway: equal distances
    far = rng.uniform(-50.0, 50.0, (200, dim)) * np.maximum(span, 1.0)
    points = np.ascontiguousarray(np.vstack([near, ties, far]))
    expected = _scan_nearest(points, centre)
    for bin_size in (0.3, 1.0, 4.0):
        out = np.empty(len(points), dtype=np.int64)
        kernels.nearest_centre(points, centre, bin_size, out)
        assert np.array_equal(out, expected), bin_size


@pytest.mark.parametrize("facets", [900, 300], ids=["binned", "scanned"])
def test_reached_cells_equals_the_scan(facets):
    """reached_cells: the largest eps of the facets whose bounding sphere plus depth holds
    a node of each cell, as a numpy scan over all facets gives, for 900 facets (binned)
    and 300 (scanned) of three eps levels over 2000 random triangles; no facet, no eps."""
    rng = np.random.default_rng(5)
    centre = _surface_centres(3, 30, rng, 0.2)[:facets] * 1e-3
    radius = rng.uniform(0.4e-3, 0.8e-3, len(centre))
    depth = rng.uniform(0.5e-3, 2e-3, len(centre))
    facet_eps = rng.integers(1, 4, len(centre))
    x = np.column_stack([rng.uniform(-2e-3, 32e-3, 6000), rng.uniform(-4e-3, 1e-3, 6000),
                         rng.uniform(-2e-3, 32e-3, 6000)])
    cells = np.arange(6000, dtype=np.int64).reshape(2000, 3)
    candidates = np.arange(2000, dtype=np.int64)
    out = np.empty(2000, dtype=np.int64)
    kernels.reached_cells(x, cells, candidates, centre, radius, depth, facet_eps, out)
    r2 = ((x[cells][:, :, None, :] - centre[None, None, :, :]) ** 2).sum(axis=3)
    reached = (r2 < ((radius + depth) ** 2)[None, None, :]).any(axis=1)  # (cells, facets)
    expected = np.where(reached, facet_eps[None, :], 0).max(axis=1)
    assert np.array_equal(out, expected)
    assert 0 < np.count_nonzero(expected) < len(expected)  # both kinds of cell are there
    none = np.zeros(0)
    kernels.reached_cells(x, cells, candidates, np.zeros((0, 3)), none, none,
                          np.zeros(0, dtype=np.int64), out)
    assert not out.any()


def test_nearest_centre_of_coincident_centres_takes_the_first():
    """Centres all at one point (one bin): every point gets index 0, as from a scan."""
    centre = np.zeros((600, 3))
    points = np.random.default_rng(2).uniform(-5.0, 5.0, (50, 3))
    out = np.full(50, -1, dtype=np.int64)
    kernels.nearest_centre(points, centre, 1.0, out)
    assert (out == 0).all()
