"""numba kernels of the coupling, on plain arrays (no DOLFINx objects)."""

import math

import numpy as np
from numba import njit

from dolfinx_sph.fe.kernels import determinant
from dolfinx_sph.sph.kernels import kernel_value
from dolfinx_sph.sph.neighbours import set_components, widen
from dolfinx_sph.sph.solver import reference_spacing

# Edges of a facet whose longest one is the facet size L_n, as local vertex pairs:
# 2-D facet (segment); 3-D triangle; 3-D quadrilateral face in DOLFINx's tensor order.
FACET_EDGES = {2: np.array([[0, 1]]), 3: np.array([[0, 1], [1, 2], [2, 0]]),
               4: np.array([[0, 1], [0, 2], [1, 3], [2, 3]])}

# Split of each cell into simplices for the point-in-cell test (DOLFINx vertex order).
CELL_SIMPLICES = {
    "triangle": np.array([[0, 1, 2]]),
    "quadrilateral": np.array([[0, 1, 3], [0, 3, 2]]),
    "tetrahedron": np.array([[0, 1, 2, 3]]),
    # Kuhn split of the cube along the diagonal 0-7: one tetrahedron per axis order.
    "hexahedron": np.array([[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7], [0, 2, 6, 7],
                            [0, 4, 5, 7], [0, 4, 6, 7]]),
}


@njit(cache=True)
def facet_geometry(x, facet_nodes, edges, inner_nodes, centre, size, radius, normal):
    """Centre, size (longest edge), radius (largest centre-vertex distance) and outward
    unit normal of each facet; the normal points away from the centroid of inner_nodes
    (the nodes of the cell behind the facet)."""
    nf, nfv = facet_nodes.shape
    dim = x.shape[1]
    for f in range(nf):
        for d in range(dim):
            s = 0.0
            for a in range(nfv):
                s += x[facet_nodes[f, a], d]
            centre[f, d] = s / nfv
        longest = 0.0
        for e in range(edges.shape[0]):
            r2 = 0.0
            for d in range(dim):
                t = x[facet_nodes[f, edges[e, 1]], d] - x[facet_nodes[f, edges[e, 0]], d]
                r2 += t * t
            longest = max(longest, r2)
        size[f] = math.sqrt(longest)
        far = 0.0
        for a in range(nfv):
            r2 = 0.0
            for d in range(dim):
                t = x[facet_nodes[f, a], d] - centre[f, d]
                r2 += t * t
            far = max(far, r2)
        radius[f] = math.sqrt(far)
        p0 = facet_nodes[f, 0]
        if dim == 2:
            n0 = -(x[facet_nodes[f, 1], 1] - x[p0, 1])
            n1 = x[facet_nodes[f, 1], 0] - x[p0, 0]
            n2 = 0.0
        else:
            # diagonals of a quadrilateral face, two edges of a triangle
            q = facet_nodes[f, nfv - 1]
            a0 = x[q, 0] - x[p0, 0]
            a1 = x[q, 1] - x[p0, 1]
            a2 = x[q, 2] - x[p0, 2]
            b = facet_nodes[f, 1]
            c = facet_nodes[f, 2]
            b0 = x[c, 0] - x[b, 0]
            b1 = x[c, 1] - x[b, 1]
            b2 = x[c, 2] - x[b, 2]
            n0 = a1 * b2 - a2 * b1
            n1 = a2 * b0 - a0 * b2
            n2 = a0 * b1 - a1 * b0
        length = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        side = 0.0
        nin = inner_nodes.shape[1]
        for d in range(dim):
            s = 0.0
            for a in range(nin):
                s += x[inner_nodes[f, a], d]
            nd = n0 if d == 0 else (n1 if d == 1 else n2)
            side += (s / nin - centre[f, d]) * nd
        sign = -1.0 if side > 0.0 else 1.0
        normal[f, 0] = sign * n0 / length
        normal[f, 1] = sign * n1 / length
        if dim == 3:
            normal[f, 2] = sign * n2 / length


@njit(cache=True)
def facet_reach_sums(offsets, points, h, x, m, mat, params, centre, radius, normal,
                     contact_reach, sums):
    """Per facet f, over the points of its reach list ``points[offsets[f]:offsets[f + 1]]``
    (:func:`~dolfinx_sph.coupling.surface.reach_lists`): sums[f] = (their number, the sum
    of their h, how many touch the facet). A point touches when it is less than
    ``contact_reach`` spacings in front of the facet's plane and less than the facet's
    radius + half a spacing from its centre along the plane, its spacing the
    :func:`~dolfinx_sph.sph.solver.reference_spacing` of its m, mat and the materials'
    params; an empty m skips the touch count (tied mode). One pass instead of bincounts,
    gathers and norms: facet_degrees took 0.56 -> 0.41 ms a step on the Hertz contact's
    324 facets.
    """
    dim = x.shape[1]
    touch = m.shape[0] > 0
    for f in range(offsets.shape[0] - 1):
        number = 0.0
        h_sum = 0.0
        touching = 0.0
        for k in range(offsets[f], offsets[f + 1]):
            p = points[k]
            number += 1.0
            h_sum += h[p]
            if touch:
                spacing = reference_spacing(m, mat, params, p, dim)
                height = 0.0
                r2 = 0.0
                for d in range(dim):
                    t = x[p, d] - centre[f, d]
                    height += t * normal[f, d]
                    r2 += t * t
                # the normal is a unit vector: |t - (t.n) n|^2 = |t|^2 - (t.n)^2
                lateral = math.sqrt(max(r2 - height * height, 0.0))
                if height < contact_reach * spacing and lateral < radius[f] + 0.5 * spacing:
                    touching += 1.0
        sums[f, 0] = number
        sums[f, 1] = h_sum
        sums[f, 2] = touching


@njit(cache=True)
def spheres_box(centre, rows, radius):
    """(lo, hi) (dim,): the box of the spheres around centre[rows[k]] of radius[k]
    (rows not empty)."""
    dim = centre.shape[1]
    lo, hi = np.full(dim, np.inf), np.full(dim, -np.inf)
    for k in range(rows.shape[0]):
        for d in range(dim):
            lo[d] = min(lo[d], centre[rows[k], d] - radius[k])
            hi[d] = max(hi[d], centre[rows[k], d] + radius[k])
    return lo, hi


@njit(cache=True)
def cells_in_box(x, cells, lo, hi):
    """Indices of the cells whose bounding box overlaps the open box (lo, hi), in order.

    One pass over the connectivity, without the (cells, nodes, dim) array of coordinates
    that a vectorised test would gather every step.
    """
    dim = lo.shape[0]
    keep = np.empty(cells.shape[0], dtype=np.int64)
    found = 0
    for c in range(cells.shape[0]):
        overlaps = True
        for a in range(dim):
            cmin = np.inf
            cmax = -np.inf
            for k in range(cells.shape[1]):
                value = x[cells[c, k], a]
                cmin = min(cmin, value)
                cmax = max(cmax, value)
            if not (cmax > lo[a] and cmin < hi[a]):
                overlaps = False
                break
        if overlaps:
            keep[found] = c
            found += 1
    return keep[:found]


@njit(cache=True)
def cells_bounds(x, cells, lo, hi):
    """lo, hi (dim,) out: the bounding box of the nodes of the given cells."""
    dim = lo.shape[0]
    lo0 = lo1 = lo2 = np.inf
    hi0 = hi1 = hi2 = -np.inf
    for c in range(cells.shape[0]):
        for k in range(cells.shape[1]):
            lo0, lo1, lo2, hi0, hi1, hi2 = widen(x, cells[c, k], dim, lo0, lo1, lo2, hi0,
                                                 hi1, hi2)
    set_components(lo, dim, lo0, lo1, lo2)
    set_components(hi, dim, hi0, hi1, hi2)


@njit(cache=True)
def _cell_within(x, cells, c, centre, f, reach2):
    """True when a node of cell c lies within sqrt(reach2) of centre f (indices, not
    rows: a row view per test would cost more than the test)."""
    for a in range(cells.shape[1]):
        r2 = 0.0
        for d in range(x.shape[1]):
            t = x[cells[c, a], d] - centre[f, d]
            r2 += t * t
        if r2 < reach2:
            return True
    return False


@njit(cache=True)
def reached_cells(x, cells, candidates, centre, radius, depth, facet_eps, cell_eps):
    """Largest eps over the active facets that reach each candidate cell (0: none).

    A facet reaches a cell when a node of the cell lies within ``depth`` of the facet's
    bounding sphere (centre, radius): every cell behind the facet down to the depth, and
    the one touching it, are taken. Beyond :data:`_ALL_CENTRES` facets they are binned by
    centre with bins of the largest reach, and a cell meets only the facets of the bins
    around its nodes.
    """
    nv = cells.shape[1]
    count = centre.shape[0]
    if count == 0:
        cell_eps[:] = 0
        return
    reach = radius + depth
    binned = count > _ALL_CENTRES
    # (one bin and no room when scanning: the same types either way)
    grid = centre_grid(centre, reach.max() if binned else np.inf)
    point = np.zeros(3)
    found = np.empty(nv * count if binned else 0, dtype=np.int64)  # once per node
    for k in range(candidates.shape[0]):
        c = candidates[k]
        near = count
        if binned:
            near = 0
            for a in range(nv):
                for d in range(x.shape[1]):
                    point[d] = x[cells[c, a], d]
                near = grid_ring(grid, point, 1, found, near)
        best = 0
        for m in range(near):
            f = found[m] if binned else m
            if facet_eps[f] > best and _cell_within(x, cells, c, centre, f, reach[f] ** 2):
                best = facet_eps[f]
        cell_eps[k] = best


@njit(inline="always")
def _jacobian_determinant(xc, dN, s, nv, dim, J):
    """det J of the map x = sum_a x_a N_a at sub-cell s, with the cell's nodes gathered in
    xc (zero past dim); J is (3, 3) scratch. The sums run in scalars and J is written once:
    summed in the array, its entries went through memory at every addition and took
    three quarters of virtual_kinematics' time."""
    j00 = j01 = j02 = j10 = j11 = j12 = j20 = j21 = j22 = 0.0
    for a in range(nv):
        g0 = dN[s, a, 0]
        g1 = dN[s, a, 1]
        g2 = dN[s, a, 2] if dim == 3 else 0.0
        x0, x1, x2 = xc[a, 0], xc[a, 1], xc[a, 2]
        j00 += x0 * g0
        j01 += x0 * g1
        j02 += x0 * g2
        j10 += x1 * g0
        j11 += x1 * g1
        j12 += x1 * g2
        j20 += x2 * g0
        j21 += x2 * g1
        j22 += x2 * g2
    J[0, 0], J[0, 1], J[0, 2] = j00, j01, j02
    J[1, 0], J[1, 1], J[1, 2] = j10, j11, j12
    J[2, 0], J[2, 1], J[2, 2] = j20, j21, j22
    return determinant(J, dim)


@njit(cache=True)
def virtual_kinematics(x, v, cells, selected, N, dN, simplex, out_x, out_v, weight, start):
    """Positions and velocities of the sub-cell virtual particles of the selected cells
    (x_vp = N x_nodes, v_vp = N v_nodes) and, if weight has room, each sub-cell's share of
    its cell's volume (|det J| at the sub-cell centroid, normalised per cell). A cell's
    nodes are gathered once for its sub-cells."""
    ns, nv = N.shape
    dim = x.shape[1]
    with_weight = weight.shape[0] > 0
    xc = np.zeros((nv, 3))
    vc = np.zeros((nv, 3))
    J = np.zeros((3, 3))
    for k in range(selected.shape[0]):
        c = selected[k]
        for a in range(nv):
            for d in range(dim):
                xc[a, d] = x[cells[c, a], d]
                vc[a, d] = v[cells[c, a], d]
        total = 0.0
        for s in range(ns):
            i = start + k * ns + s
            for d in range(dim):
                px = 0.0
                pv = 0.0
                for a in range(nv):
                    px += N[s, a] * xc[a, d]
                    pv += N[s, a] * vc[a, d]
                out_x[i, d] = px
                out_v[i, d] = pv
            if with_weight:
                weight[i] = 1.0 if simplex else abs(_jacobian_determinant(xc, dN, s, nv, dim, J))
                total += weight[i]
        if with_weight:
            for s in range(ns):
                weight[start + k * ns + s] /= total


@njit(cache=True)
def pulled_cells(cell, x, force, centre, normal, bin_size, pulled):
    """Marks the virtual particles of the cells that the particles pull out of the solid:
    the net reaction on a cell's virtual particles points along the outward normal of the
    coupling facet whose centre is nearest to their mean position.

    Args:
        cell: (n,) the cell of each virtual particle; a cell's are consecutive rows.
        x, force: (n, dim) their positions and reactions.
        centre, normal: (F, dim) the coupling facets' centres and outward unit normals.
        bin_size: the facets' size (:func:`nearest_centre`'s bins).
        pulled: (n,) bool output.
    """
    n, dim = x.shape
    runs = 0
    for i in range(n):
        if i == 0 or cell[i] != cell[i - 1]:
            runs += 1
    start = np.empty(runs + 1, dtype=np.int64)
    where = np.zeros((runs, dim))
    net = np.zeros((runs, dim))
    b = -1
    for i in range(n):
        if i == 0 or cell[i] != cell[i - 1]:
            b += 1
            start[b] = i
        for d in range(dim):
            where[b, d] += x[i, d]
            net[b, d] += force[i, d]
    start[runs] = n
    for b in range(runs):
        for d in range(dim):
            where[b, d] /= start[b + 1] - start[b]
    nearest = np.empty(runs, dtype=np.int64)
    nearest_centre(where, centre, bin_size, nearest)
    for b in range(runs):
        outward = 0.0
        for d in range(dim):
            outward += net[b, d] * normal[nearest[b], d]
        for i in range(start[b], start[b + 1]):
            pulled[i] = outward > 0.0


@njit(cache=True)
def spread_forces(cells, selected, N, force, start, f_nodes):
    """f_nodes += N^T f_vp for the virtual particles of the selected cells (serial: a node
    is shared by several cells)."""
    ns, nv = N.shape
    dim = f_nodes.shape[1]
    for k in range(selected.shape[0]):
        c = selected[k]
        for s in range(ns):
            i = start + k * ns + s
            for a in range(nv):
                w = N[s, a]
                node = cells[c, a]
                for d in range(dim):
                    f_nodes[node, d] += w * force[i, d]


@njit(cache=True)
def spread_weighted(node, weight, force, f_nodes):
    """f_nodes[node[i, a]] += weight[i, a] force[i]: each row's force to its transfer
    point's nodes (serial: rows share nodes; numpy's ``add.at`` took 0.4 ms a step for
    the 1 500 virtual particles of the Hertz contact at 12 across)."""
    dim = f_nodes.shape[1]
    for i in range(node.shape[0]):
        for a in range(node.shape[1]):
            w = weight[i, a]
            n = node[i, a]
            for d in range(dim):
                f_nodes[n, d] += w * force[i, d]


@njit(cache=True)
def gather_weighted(node, weight, values):
    """Row i: sum_a weight[i, a] values[node[i, a]] (the transpose of
    :func:`spread_weighted`: the nodes' velocity at each transfer point, one pass
    without numpy's (n, nodes, dim) gather)."""
    out = np.zeros((node.shape[0], values.shape[1]))
    for i in range(node.shape[0]):
        for a in range(node.shape[1]):
            w = weight[i, a]
            n = node[i, a]
            for d in range(values.shape[1]):
                out[i, d] += w * values[n, d]
    return out


@njit(cache=True)
def _inside_simplex(p, x, nodes, tol):
    """Barycentric test: p strictly inside the simplex with the given nodes (Cramer's rule
    on the edge vectors: no allocation, no LAPACK call per test)."""
    o = nodes[0]
    if p.shape[0] == 2:
        a0 = x[nodes[1], 0] - x[o, 0]
        a1 = x[nodes[1], 1] - x[o, 1]
        b0 = x[nodes[2], 0] - x[o, 0]
        b1 = x[nodes[2], 1] - x[o, 1]
        r0 = p[0] - x[o, 0]
        r1 = p[1] - x[o, 1]
        det = a0 * b1 - a1 * b0
        if det == 0.0:
            return False
        l1 = (r0 * b1 - r1 * b0) / det
        l2 = (a0 * r1 - a1 * r0) / det
        return l1 > tol and l2 > tol and 1.0 - l1 - l2 > tol
    # edges a, b, c from node 0: det = a . (b x c), lambda_1 = r . (b x c) / det,
    # lambda_2 = a . (r x c) / det, lambda_3 = a . (b x r) / det
    a0, a1, a2 = x[nodes[1], 0] - x[o, 0], x[nodes[1], 1] - x[o, 1], x[nodes[1], 2] - x[o, 2]
    b0, b1, b2 = x[nodes[2], 0] - x[o, 0], x[nodes[2], 1] - x[o, 1], x[nodes[2], 2] - x[o, 2]
    c0, c1, c2 = x[nodes[3], 0] - x[o, 0], x[nodes[3], 1] - x[o, 1], x[nodes[3], 2] - x[o, 2]
    r0, r1, r2 = p[0] - x[o, 0], p[1] - x[o, 1], p[2] - x[o, 2]
    bc0, bc1, bc2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    det = a0 * bc0 + a1 * bc1 + a2 * bc2
    if det == 0.0:
        return False
    l1 = (r0 * bc0 + r1 * bc1 + r2 * bc2) / det
    l2 = (a0 * (r1 * c2 - r2 * c1) + a1 * (r2 * c0 - r0 * c2) + a2 * (r0 * c1 - r1 * c0)) / det
    l3 = (a0 * (b1 * r2 - b2 * r1) + a1 * (b2 * r0 - b0 * r2) + a2 * (b0 * r1 - b1 * r0)) / det
    return l1 > tol and l2 > tol and l3 > tol and 1.0 - l1 - l2 - l3 > tol


@njit(cache=True)
def points_inside_cells(points, x, cells, candidates, simplices, tol, inside):
    """Flag the points that lie strictly inside one of the candidate cells.

    The candidates are binned by the centres of their bounding boxes in bins as large as
    the largest box: a point inside a box is less than half a bin from its centre, so
    each point tests only the cells of the 3^d bins around its own (O(points + cells),
    where a scan of every candidate was O(points x cells): a whole ball over a plate
    each step).
    """
    dim = x.shape[1]
    nv = cells.shape[1]
    n_cand = candidates.shape[0]
    if n_cand == 0:
        inside[:] = False
        return
    lo = np.empty((n_cand, dim))
    hi = np.empty((n_cand, dim))
    centre = np.empty((n_cand, dim))
    extent = 0.0
    for k in range(n_cand):
        for d in range(dim):
            lo[k, d] = np.inf
            hi[k, d] = -np.inf
            for a in range(nv):
                lo[k, d] = min(lo[k, d], x[cells[candidates[k], a], d])
                hi[k, d] = max(hi[k, d], x[cells[candidates[k], a], d])
            centre[k, d] = 0.5 * (lo[k, d] + hi[k, d])
            extent = max(extent, hi[k, d] - lo[k, d])
    grid = centre_grid(centre, extent)
    near = np.empty(n_cand, dtype=np.int64)
    point = np.zeros(3)
    local = np.empty(dim + 1, dtype=np.int64)
    for i in range(points.shape[0]):
        for d in range(dim):
            point[d] = points[i, d]
        count = grid_ring(grid, point, 1, near, 0)
        found = False
        for m in range(count):
            k = near[m]
            out = False
            for d in range(dim):
                if points[i, d] <= lo[k, d] or points[i, d] >= hi[k, d]:
                    out = True
                    break
            if out:
                continue
            c = candidates[k]
            for t in range(simplices.shape[0]):
                for a in range(dim + 1):
                    local[a] = cells[c, simplices[t, a]]
                if _inside_simplex(points[i], x, local, tol):
                    found = True
                    break
            if found:
                break
        inside[i] = found


@njit(cache=True)
def projection_coordinates(p, x, nodes):
    """Coordinates (s, t) of the orthogonal projection of point p on the line of the
    segment (2 nodes; t = 0) or the plane of the triangle (3 nodes) ``nodes`` of x: the
    projection is x_a + s (x_b - x_a) + t (x_c - x_a). Not clamped to the facet."""
    a = nodes[0]
    if nodes.shape[0] == 2:
        ee, pe = 0.0, 0.0
        for d in range(x.shape[1]):
            e = x[nodes[1], d] - x[a, d]
            ee += e * e
            pe += (p[d] - x[a, d]) * e
        return pe / ee, 0.0
    # the 2 x 2 Gram system of the triangle's edges
    a00, a01, a11, b0, b1 = 0.0, 0.0, 0.0, 0.0, 0.0
    for d in range(x.shape[1]):
        e1 = x[nodes[1], d] - x[a, d]
        e2 = x[nodes[2], d] - x[a, d]
        r = p[d] - x[a, d]
        a00 += e1 * e1
        a01 += e1 * e2
        a11 += e2 * e2
        b0 += e1 * r
        b1 += e2 * r
    return _solve_gram(a00, a01, a11, b0, b1)


@njit(inline="always")
def _solve_gram(a00, a01, a11, b0, b1):
    """(s, t) solving the symmetric 2 x 2 system [[a00, a01], [a01, a11]] (s, t) = (b0, b1)."""
    det = a00 * a11 - a01 * a01
    return (a11 * b0 - a01 * b1) / det, (a00 * b1 - a01 * b0) / det


#: Gauss-Newton iterations of a projection on a bilinear face at most, and the change of
#: its coordinates (u, w in [0, 1]) below which it has converged (it stops there: 2 to 8
#: iterations on the Hertz block's faces, where all 8 were run before).
_PROJECTION_ITERATIONS = 8
_PROJECTION_TOL = 1e-13


@njit(cache=True)
def _bilinear_projection(xv, i, x, nodes):
    """(u, w) in [0, 1]^2 of the point of the bilinear face X = sum N_a x_a, N = ((1-u)
    (1-w), u (1-w), (1-u) w, u w) nearest to xv[i]: Gauss-Newton, clamped to the face."""
    u, w = 0.5, 0.5
    for _ in range(_PROJECTION_ITERATIONS):
        g00, g01, g11, r0, r1 = 0.0, 0.0, 0.0, 0.0, 0.0
        for d in range(x.shape[1]):
            xa = x[nodes[0], d]
            xb = x[nodes[1], d]
            xc = x[nodes[2], d]
            xd = x[nodes[3], d]
            X = ((1 - u) * (1 - w) * xa + u * (1 - w) * xb + (1 - u) * w * xc
                 + u * w * xd)
            du = (1 - w) * (xb - xa) + w * (xd - xc)
            dw = (1 - u) * (xc - xa) + u * (xd - xb)
            res = xv[i, d] - X
            g00 += du * du
            g01 += du * dw
            g11 += dw * dw
            r0 += du * res
            r1 += dw * res
        step_u, step_w = _solve_gram(g00, g01, g11, r0, r1)
        u_new = min(1.0, max(0.0, u + step_u))
        w_new = min(1.0, max(0.0, w + step_w))
        converged = abs(u_new - u) < _PROJECTION_TOL and abs(w_new - w) < _PROJECTION_TOL
        u, w = u_new, w_new
        if converged:
            break
    return u, w


@njit(cache=True)
def facet_transfer(xv, x, facet_nodes, facet, weight, node):
    """Transfer point of each virtual particle on the coupling surface: its projection on
    its facet (the nearest active one by centre, :func:`nearest_centre`), as facet-node
    weights (the facet's own P1/Q1 shape functions at the projection, clipped to the
    facet) and node ids.

    Args:
        xv: (n, dim) virtual-particle positions.
        x: (num_nodes, dim) nodal positions.
        facet_nodes: (F, nfv) nodes of every coupling facet (2: segment, 3: triangle,
            4: quadrilateral in DOLFINx tensor order).
        facet: (n,) the facet of each virtual particle.
        weight, node: (n, nfv) outputs.
    """
    n, dim = xv.shape
    nfv = facet_nodes.shape[1]
    for i in range(n):
        f = facet[i]
        for a in range(nfv):
            node[i, a] = facet_nodes[f, a]
        if nfv == 2:
            t = min(1.0, max(0.0, projection_coordinates(xv[i], x, facet_nodes[f])[0]))
            weight[i, 0] = 1.0 - t
            weight[i, 1] = t
        elif nfv == 3:
            l1, l2 = projection_coordinates(xv[i], x, facet_nodes[f])
            l1 = max(0.0, l1)
            l2 = max(0.0, l2)
            s = l1 + l2
            if s > 1.0:
                l1 /= s
                l2 /= s
            weight[i, 0] = 1.0 - l1 - l2
            weight[i, 1] = l1
            weight[i, 2] = l2
        else:
            u, w = _bilinear_projection(xv, i, x, facet_nodes[f])
            weight[i, 0] = (1 - u) * (1 - w)
            weight[i, 1] = u * (1 - w)
            weight[i, 2] = (1 - u) * w
            weight[i, 3] = u * w


#: Centres up to which a nearest-centre query scans every one: below it the bins do not
#: pay (benchmarks/coupling_search.py: a binned query costs about what a scan of 500
#: centres does).
_ALL_CENTRES = 512
#: Bins per axis of a centre grid at most.
_MAX_BINS = 100_000


@njit(cache=True)
def centre_grid(centre, bin_size):
    """Sparse bins of side bin_size over points (a surface's facet centres fill few of
    the bins of its bounding box, so only the filled ones are kept).

    Returns:
        (lo (3,), n (3,) bins per axis, bin_size, keys (B,) sorted ids of the filled bins,
        starts (B + 1,), order (F,): the points of bin keys[b] are
        order[starts[b]:starts[b + 1]], in increasing index).
    """
    count, dim = centre.shape
    lo = np.zeros(3)
    n = np.ones(3, dtype=np.int64)
    extent = 0.0
    for d in range(dim):
        lo[d] = centre[:, d].min()
        extent = max(extent, centre[:, d].max() - lo[d])
    # at most _MAX_BINS per axis: the bin ids stay within int64
    size = max(bin_size, extent / _MAX_BINS, 1e-300)
    for d in range(dim):
        n[d] = int((centre[:, d].max() - lo[d]) / size) + 1
    key = np.empty(count, dtype=np.int64)
    for f in range(count):
        b = 0
        for d in range(3):
            i = min(int((centre[f, d] - lo[d]) / size), n[d] - 1) if d < dim else 0
            b = b * n[d] + i
        key[f] = b
    order = np.argsort(key, kind="mergesort")  # stable: a bin's points by index
    keys = np.empty(count, dtype=np.int64)
    starts = np.empty(count + 1, dtype=np.int64)
    filled = 0
    for k in range(count):
        if k == 0 or key[order[k]] != keys[filled - 1]:
            keys[filled] = key[order[k]]
            starts[filled] = k
            filled += 1
    starts[filled] = count
    return lo, n, size, keys[:filled], starts[:filled + 1], order


@njit(cache=True)
def grid_ring(grid, point, ring, found, start):
    """The points in the bins ``ring`` bins or fewer (per axis) from the bin of point
    (clamped into the grid), written to found[start:count]; returns count. point: (3,)
    with zeros past the dimension; found: room for them."""
    lo, n, size, keys, starts, order = grid
    home = np.empty(3, dtype=np.int64)
    for d in range(3):
        home[d] = min(max(int(math.floor((point[d] - lo[d]) / size)), 0), n[d] - 1)
    count = start
    for i0 in range(max(home[0] - ring, 0), min(home[0] + ring, n[0] - 1) + 1):
        for i1 in range(max(home[1] - ring, 0), min(home[1] + ring, n[1] - 1) + 1):
            for i2 in range(max(home[2] - ring, 0), min(home[2] + ring, n[2] - 1) + 1):
                b = (i0 * n[1] + i1) * n[2] + i2
                k = np.searchsorted(keys, b)
                if k < keys.shape[0] and keys[k] == b:
                    for m in range(starts[k], starts[k + 1]):
                        found[count] = order[m]
                        count += 1
    return count


@njit(cache=True)
def scan_nearest_centre(points, centre, out):
    """:func:`nearest_centre` by a scan of every centre: O(F) per point."""
    for i in range(points.shape[0]):
        best, best_r2 = 0, np.inf
        for f in range(centre.shape[0]):
            r2 = 0.0
            for d in range(centre.shape[1]):
                t = points[i, d] - centre[f, d]
                r2 += t * t
            if r2 < best_r2:
                best, best_r2 = f, r2
        out[i] = best


@njit(cache=True)
def nearest_centre(points, centre, bin_size, out):
    """Index (into centre) of the nearest centre of each point; of equally near ones the
    lowest index (as a scan of all of them would give).

    Beyond :data:`_ALL_CENTRES` centres they are binned (:func:`centre_grid`, bins of
    bin_size: the facets' size) and each point looks at the bins in rings around its
    own until no bin further out can hold a nearer centre: O(1) per point on a surface,
    instead of O(F) (a large 3-D contact surface has 1e4 facets and more).
    """
    count, dim = centre.shape
    if count <= _ALL_CENTRES:
        scan_nearest_centre(points, centre, out)
        return
    grid = centre_grid(centre, bin_size)
    size, n = grid[2], grid[1]
    spread = 0  # axes with more than one bin
    for d in range(3):
        spread += n[d] > 1
    if spread == 0:  # one bin holds them all
        scan_nearest_centre(points, centre, out)
        return
    point = np.zeros(3)
    found = np.empty(count, dtype=np.int64)
    for i in range(points.shape[0]):
        for d in range(dim):
            point[d] = points[i, d]
        best, best_r2 = -1, np.inf
        ring = 0
        looked = 0  # bins looked up so far for this point
        while True:
            looked += (2 * ring + 1) ** spread
            if looked > count:
                # a point far from the surface: its rings would cost more than a scan
                scan_nearest_centre(points[i:i + 1], centre, out[i:i + 1])
                best = out[i]
                break
            # rings are searched whole again (a few bins; no bookkeeping of the inner ones)
            for m in range(grid_ring(grid, point, ring, found, 0)):
                f = found[m]
                r2 = 0.0
                for d in range(dim):
                    t = points[i, d] - centre[f, d]
                    r2 += t * t
                if r2 < best_r2 or (r2 == best_r2 and f < best):
                    best, best_r2 = f, r2
            # a centre outside the searched bins is at least ring bins away
            if best >= 0 and best_r2 < (ring * size) ** 2:
                break
            ring += 1
        out[i] = best


@njit(cache=True)
def kernel_weighted_sums(kind, offsets, indices, xq, hq, xn, hn, values, out):
    """Shepard sums at query points: out[i, 0] += sum_j W_ij and out[i, 1:] += sum_j W_ij
    values[j] over the listed neighbours j of each query point i (h_ij the mean of the two
    smoothing lengths, as in the pair sums)."""
    dim = xq.shape[1]
    for i in range(xq.shape[0]):
        for k in range(offsets[i], offsets[i + 1]):
            j = indices[k]
            r2 = 0.0
            for d in range(dim):
                t = xq[i, d] - xn[j, d]
                r2 += t * t
            w = kernel_value(kind, dim, math.sqrt(r2), 0.5 * (hq[i] + hn[j]))
            out[i, 0] += w
            for c in range(values.shape[1]):
                out[i, c + 1] += w * values[j, c]
