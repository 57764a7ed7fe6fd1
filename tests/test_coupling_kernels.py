"""Coupling kernels against numpy scans: the binned facet searches, the facet reach sums, the
sub-cell virtual particles and the cells pulled out."""

import numpy as np
import pytest

from dolfinx_sph.coupling import kernels
from dolfinx_sph.materials.layout import NPARAM, P_RHO0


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


def _inside_scan(points, x, cells, candidates):
    """Which points lie strictly inside one of the candidate simplex cells: barycentric
    coordinates of every point in every candidate (numpy)."""
    nodes = x[cells[candidates]]  # (C, dim + 1, dim)
    A = np.transpose(nodes[:, 1:, :] - nodes[:, :1, :], (0, 2, 1))  # (C, dim, dim)
    rhs = points[None, :, :] - nodes[:, :1, :]  # (C, P, dim)
    lam = np.linalg.solve(A[:, None, :, :], rhs[..., None])[..., 0]  # (C, P, dim)
    inside = (lam > 0.0).all(axis=2) & (lam.sum(axis=2) < 1.0)
    return inside.any(axis=0)


@pytest.mark.parametrize("dim", [2, 3])
def test_points_inside_cells_equals_the_scan(dim):
    """The binned point-in-cell test flags the points that a scan of every candidate
    flags: 3000 random points over 1500 random simplices of sizes from 0.02 to 1 (the
    bins follow the largest), candidates a random half of the cells."""
    rng = np.random.default_rng(11)
    n_cells = 1500
    span = 10.0 if dim == 2 else 2.0  # cells cover a few % of the box
    corner = rng.uniform(0.0, span, (n_cells, 1, dim))
    size = np.exp(rng.uniform(np.log(0.02), 0.0, (n_cells, 1, 1)))
    x = (corner + size * rng.uniform(0.0, 1.0, (n_cells, dim + 1, dim))).reshape(-1, dim)
    cells = np.arange(len(x), dtype=np.int64).reshape(n_cells, dim + 1)
    candidates = np.sort(rng.choice(n_cells, n_cells // 2, replace=False)).astype(np.int64)
    points = rng.uniform(-0.1 * span, 1.1 * span, (3000, dim))
    simplices = np.arange(dim + 1, dtype=np.int64)[None, :]
    out = np.zeros(len(points), dtype=np.bool_)
    kernels.points_inside_cells(points, x, cells, candidates, simplices, 0.0, out)
    expected = _inside_scan(points, x, cells, candidates)
    assert 50 < np.count_nonzero(expected) < len(points)  # both kinds of point are there
    assert np.array_equal(out, expected)
    kernels.points_inside_cells(points, x, cells, np.zeros(0, dtype=np.int64), simplices,
                                0.0, out)
    assert not out.any()


@pytest.mark.parametrize("dim", [2, 3])
def test_facet_reach_sums_equal_the_scan(dim):
    """facet_reach_sums over surface.reach_lists: per facet the number of points within
    its reach, the sum of their h and how many touch it (less than CONTACT_REACH spacing
    in front of its plane, less than radius + spacing / 2 from its centre along it), as
    a numpy scan of every facet-point pair gives, with each point's spacing (m / rho0)^(1/dim)
    from its material; an empty m counts no touch."""
    from dolfinx_sph.coupling.matching import CONTACT_REACH
    from dolfinx_sph.coupling.surface import reach_lists

    rng = np.random.default_rng(11)
    centre = np.ascontiguousarray(_surface_centres(dim, 30 if dim == 2 else 12, rng, 0.2))
    normal = np.zeros_like(centre)
    normal[:, 1] = 1.0
    tilt = rng.uniform(-0.3, 0.3, len(centre))  # unit normals off the axis
    normal[:, 0] = np.sin(tilt)
    normal[:, 1] = np.cos(tilt)
    radius = rng.uniform(0.4, 0.8, len(centre))
    reach = rng.uniform(0.8, 2.0, len(centre))
    x = np.column_stack([rng.uniform(-2.0, 32.0 if dim == 2 else 14.0, 3000),
                         rng.uniform(-1.0, 2.5, 3000)]
                        + ([rng.uniform(-2.0, 14.0, 3000)] if dim == 3 else []))
    h = rng.uniform(0.2, 0.4, len(x))
    # two materials: the spacing (m / rho0)^(1/dim) of each point
    params = np.zeros((2, NPARAM))
    params[:, P_RHO0] = [2700.0, 7850.0]
    mat = rng.integers(0, 2, len(x)).astype(np.int32)
    m = params[mat, P_RHO0] * rng.uniform(0.2, 0.6, len(x)) ** dim
    spacing_of = (m / params[mat, P_RHO0]) ** (1.0 / dim)
    offsets, points = reach_lists(centre, reach, x)
    sums = np.zeros((len(centre), 3))
    kernels.facet_reach_sums(offsets, points, h, x, m, mat, params, centre, radius, normal,
                             CONTACT_REACH, sums)
    t = x[None, :, :] - centre[:, None, :]
    within = (t ** 2).sum(axis=2) < reach[:, None] ** 2
    height = np.einsum("fpd,fd->fp", t, normal)
    lateral = np.linalg.norm(t - height[:, :, None] * normal[:, None, :], axis=2)
    touches = within & (height < CONTACT_REACH * spacing_of) & (
        lateral < radius[:, None] + 0.5 * spacing_of)
    assert within.sum() > 500 and touches.sum() > 50  # the test has pairs of both kinds
    assert np.array_equal(sums[:, 0], within.sum(axis=1))
    assert np.allclose(sums[:, 1], (within * h).sum(axis=1), rtol=1e-13, atol=0.0)
    assert np.array_equal(sums[:, 2], touches.sum(axis=1))
    kernels.facet_reach_sums(offsets, points, h, x, np.zeros(0), mat, params, centre, radius,
                             normal, CONTACT_REACH, sums)
    assert not sums[:, 2].any() and np.array_equal(sums[:, 0], within.sum(axis=1))


@pytest.mark.parametrize("cell_name", ["quadrilateral", "hexahedron", "triangle"])
@pytest.mark.parametrize("eps", [1, 3])
def test_virtual_kinematics_of_distorted_cells(cell_name, eps):
    """virtual_kinematics on randomly distorted cells: positions and velocities N x and
    N v at the sub-cell centroids, and volume shares |det J| normalised per cell (1 on
    simplices), as numpy's einsum and det give them; the shares sum to 1 per cell."""
    from dolfinx_sph.coupling.subcells import is_simplex, subcell_table

    rng = np.random.default_rng(4)
    tdim = 3 if cell_name == "hexahedron" else 2
    nv = {"quadrilateral": 4, "hexahedron": 8, "triangle": 3}[cell_name]
    ref = np.array([[(a >> d) & 1 for d in range(tdim)] for a in range(nv)], dtype=float)
    if cell_name == "triangle":
        ref = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    n_cells = 40
    x = (ref[None] + 0.25 * rng.uniform(-1, 1, (n_cells, nv, tdim))
         + rng.uniform(0, 10, (n_cells, 1, tdim))).reshape(-1, tdim)
    v = rng.standard_normal(x.shape)
    cells = np.arange(len(x), dtype=np.int32).reshape(n_cells, nv)
    selected = np.arange(0, n_cells, 2, dtype=np.int64)  # every other cell
    N, dN = subcell_table(cell_name, eps)
    ns = N.shape[0]
    start = 5
    n = start + len(selected) * ns
    out_x, out_v, weight = np.zeros((n, tdim)), np.zeros((n, tdim)), np.zeros(n)
    kernels.virtual_kinematics(x, v, cells, selected, N, dN, is_simplex(cell_name), out_x,
                               out_v, weight, start)
    xc, vc = x[cells[selected]], v[cells[selected]]  # (cells, nv, tdim)
    assert np.allclose(out_x[start:], np.einsum("sa,cad->csd", N, xc).reshape(-1, tdim),
                       rtol=0.0, atol=1e-13)
    assert np.allclose(out_v[start:], np.einsum("sa,cad->csd", N, vc).reshape(-1, tdim),
                       rtol=0.0, atol=1e-13)
    if is_simplex(cell_name):
        det = np.ones((len(selected), ns))
    else:
        det = np.abs(np.linalg.det(np.einsum("cad,sae->csde", xc, dN)))
    share = (det / det.sum(axis=1, keepdims=True)).ravel()
    assert np.allclose(weight[start:], share, rtol=1e-12, atol=0.0)
    assert np.allclose(weight[start:].reshape(-1, ns).sum(axis=1), 1.0, rtol=1e-14)
    if not is_simplex(cell_name) and eps > 1:
        assert share.std() > 1e-3  # distorted cells: unequal shares, the test can see them
    assert not weight[:start].any()  # rows before start untouched


def test_pulled_cells_equal_numpy():
    """pulled_cells marks every virtual particle of a cell whose net reaction has a positive
    component along the normal of the facet nearest to the cell's mean virtual-particle
    position, as numpy's per-cell sums and a scan of the facets give; cells of one to
    eight rows, some pulled and some pushed."""
    rng = np.random.default_rng(2)
    counts = rng.integers(1, 9, 40)
    cell = np.repeat(rng.permutation(1000)[:40], counts).astype(np.int64)
    x = rng.uniform(0.0, 10.0, (len(cell), 2))
    force = rng.standard_normal((len(cell), 2))
    centre = np.column_stack([np.linspace(0.0, 10.0, 21), np.zeros(21)])
    normal = np.column_stack([rng.uniform(-0.5, 0.5, 21), np.ones(21)])
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    pulled = np.zeros(len(cell), dtype=bool)
    kernels.pulled_cells(cell, x, force, centre, normal, 0.5, pulled)
    bounds = np.concatenate([[0], np.cumsum(counts)])
    expected = np.zeros(len(cell), dtype=bool)
    for a, b in zip(bounds[:-1], bounds[1:]):
        mean = x[a:b].mean(axis=0)
        f = np.argmin(((centre - mean) ** 2).sum(axis=1))
        expected[a:b] = force[a:b].sum(axis=0) @ normal[f] > 0.0
    assert 0 < expected.sum() < len(cell)  # both kinds of cell
    assert np.array_equal(pulled, expected)


def test_gather_weighted_is_the_transpose_of_spread_weighted():
    """gather_weighted gives numpy's weighted gather, and it is the transpose of
    spread_weighted: sum f_nodes . v = sum f . gather(v) to round-off (the power balance
    of the surface transfer rests on it)."""
    rng = np.random.default_rng(8)
    node = rng.integers(0, 30, (200, 4))
    weight = rng.uniform(0.0, 1.0, (200, 4))
    values = rng.standard_normal((30, 3))
    force = rng.standard_normal((200, 3))
    gathered = kernels.gather_weighted(node, weight, values)
    assert np.allclose(gathered, np.einsum("ia,iad->id", weight, values[node]), rtol=1e-13,
                       atol=1e-14)
    f_nodes = np.zeros((30, 3))
    kernels.spread_weighted(node, weight, force, f_nodes)
    assert np.sum(f_nodes * values) == pytest.approx(np.sum(force * gathered), rel=1e-13)
