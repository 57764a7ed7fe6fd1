"""Structured meshes of the usual impact and blast bodies: disc, ring, tube, ball, box.

Each shape exists as geometry arrays (``*_geometry``: nodes and cells, DOLFINx vertex
order) and as a DOLFINx mesh (same name without the suffix). Several bodies become one
mesh with :func:`from_pieces` (e.g. a ball above a target for FE-FE contact: the bodies
share no node).

Discs and balls are O-grids (a square or cube core and blocks that blend its faces into
the circle or sphere), so no cell has an angle near 180 degrees, as a square mapped onto
a disc would at its four corners.
"""

import numpy as np

from dolfinx_sph import _compat

#: Core of a disc or ball: half-width of the square/cube core over the radius.
CORE_FRACTION = 0.5
#: Round-off scale (relative to the body size) below which two generated nodes are one.
MERGE_TOL = 1e-9

_VERTICES = {"triangle": 3, "quadrilateral": 4, "tetrahedron": 4, "hexahedron": 8}


def _check_count(name, value, minimum=1):
    if int(value) != value or value < minimum:
        raise ValueError(f"{name} = {value} must be an integer >= {minimum}")


def _merge_nodes(x, cells, scale):
    """Nodes closer than MERGE_TOL * scale become one (blocks generated separately)."""
    key = np.round(x / (MERGE_TOL * scale)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return x[first], inverse.reshape(-1)[cells]


def _orient(x, cells, cell_name):
    """Reorder vertices of cells with a negative Jacobian at the centre (right-handed)."""
    xc = x[cells]
    if cell_name == "triangle":
        a, b = xc[:, 1] - xc[:, 0], xc[:, 2] - xc[:, 0]
        flip = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0
        swap = [0, 2, 1]
    elif cell_name == "quadrilateral":
        a = xc[:, 1] + xc[:, 3] - xc[:, 0] - xc[:, 2]
        b = xc[:, 2] + xc[:, 3] - xc[:, 0] - xc[:, 1]
        flip = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0
        swap = [1, 0, 3, 2]
    else:
        lo, hi = xc[:, [0, 2, 4, 6]].sum(axis=1), xc[:, [1, 3, 5, 7]].sum(axis=1)
        a = hi - lo
        b = xc[:, [2, 3, 6, 7]].sum(axis=1) - xc[:, [0, 1, 4, 5]].sum(axis=1)
        c = xc[:, [4, 5, 6, 7]].sum(axis=1) - xc[:, [0, 1, 2, 3]].sum(axis=1)
        flip = np.einsum("ij,ij->i", np.cross(a, b), c) < 0
        swap = [1, 0, 3, 2, 5, 4, 7, 6]
    cells = cells.copy()
    cells[flip] = cells[flip][:, swap]
    return cells


def _grid_cells(shape):
    """Cells of a structured block of nodes with the given shape (lexicographic, first axis
    fastest in DOLFINx's tensor vertex order)."""
    index = np.arange(np.prod(shape)).reshape(shape[::-1]).T
    if len(shape) == 2:
        c = index[:-1, :-1]
        return np.stack([c, index[1:, :-1], index[:-1, 1:], index[1:, 1:]], axis=-1) \
            .reshape(-1, 4)
    corners = [index[i:i + index.shape[0] - 1, j:j + index.shape[1] - 1,
                     k:k + index.shape[2] - 1]
               for k in (0, 1) for j in (0, 1) for i in (0, 1)]
    return np.stack(corners, axis=-1).reshape(-1, 8)


def _split_quads(cells):
    """Two triangles per quadrilateral (along the 0-3 diagonal)."""
    return np.concatenate([cells[:, [0, 1, 3]], cells[:, [0, 3, 2]]])


def _finish(x, cells, cell, scale):
    x, cells = _merge_nodes(x, cells, scale)
    if cell == "triangle":
        cells = _split_quads(cells)
    elif cell != ("quadrilateral" if x.shape[1] == 2 else "hexahedron"):
        raise ValueError(f"cell = {cell!r} is not available for this shape: pass "
                         f"{'quadrilateral or triangle' if x.shape[1] == 2 else 'hexahedron'}")
    return x, _orient(x, cells, cell)


def box_geometry(lo, hi, n, *, cell=None):
    """Nodes and cells of an axis-aligned box split into n[0] x n[1] (x n[2]) cells.

    Args:
        lo, hi: Opposite corners, m.
        n: Cells per direction.
        cell: "quadrilateral"/"triangle" in 2-D, "hexahedron" in 3-D (default tensor cells).
    """
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if lo.shape != hi.shape or len(lo) not in (2, 3) or len(n) != len(lo):
        raise ValueError("lo, hi and n must all have 2 or 3 entries (one per direction)")
    if np.any(hi <= lo):
        raise ValueError(f"hi = {hi.tolist()} must exceed lo = {lo.tolist()} in every direction")
    for count in n:
        _check_count("cells per direction", count)
    return tensor_geometry([np.linspace(a, b, m + 1) for a, b, m in zip(lo, hi, n)],
                           cell=cell)


def tensor_geometry(axes, *, cell=None):
    """Nodes and cells of a box whose node planes lie at the given coordinates (a graded
    box: fine cells where the action is, coarse ones in the far field).

    Args:
        axes: 2 or 3 strictly increasing arrays of node coordinates, one per direction, m.
        cell: as in :func:`box_geometry`.
    """
    axes = [np.asarray(a, dtype=np.float64) for a in axes]
    if len(axes) not in (2, 3) or any(a.ndim != 1 or a.size < 2 or np.any(np.diff(a) <= 0)
                                      for a in axes):
        raise ValueError("tensor_geometry: give 2 or 3 strictly increasing arrays of at "
                         "least 2 node coordinates, one per direction")
    grid = np.meshgrid(*axes, indexing="ij")
    x = np.stack([g.reshape(-1, order="F") for g in grid], axis=1)
    cell = cell or ("quadrilateral" if len(axes) == 2 else "hexahedron")
    return _finish(x, _grid_cells([a.size for a in axes]), cell,
                   float(max(a[-1] - a[0] for a in axes)))


def graded_axis(length, cell, core, growth):
    """Node coordinates from 0 to length: steps of ``cell`` up to ``core``, then each step
    ``growth`` times the last, the last one stretched to end at length.

    Raises:
        ValueError: non-positive sizes, or growth below 1.
    """
    if not (length > 0 and cell > 0 and core >= 0 and growth >= 1.0):
        raise ValueError(f"graded_axis: length = {length}, cell = {cell}, core = {core} "
                         f"and growth = {growth}: sizes must be > 0 (core >= 0), growth >= 1")
    nodes = [0.0]
    step = cell
    while nodes[-1] + step < length - 0.5 * step:
        nodes.append(nodes[-1] + step)
        if nodes[-1] >= core - 1e-9 * cell:
            step *= growth
    nodes.append(length)
    return np.array(nodes)


def disc_geometry(centre, radius, n, *, cell="quadrilateral"):
    """Nodes and cells of an O-grid disc with about n cells across its diameter."""
    _check_count("n (cells across the diameter)", n, 4)
    if not radius > 0:
        raise ValueError(f"radius = {radius} must be > 0")
    m = max(2, int(round(n * CORE_FRACTION)))           # cells along a core edge
    k = max(1, int(round(0.5 * n * (1.0 - CORE_FRACTION))))  # radial layers
    a = CORE_FRACTION * radius
    s = np.linspace(-1.0, 1.0, m + 1)
    xs, ys = np.meshgrid(s, s, indexing="ij")
    pieces = [(a * np.stack([xs.reshape(-1, order="F"), ys.reshape(-1, order="F")], axis=1),
               _grid_cells([m + 1, m + 1]))]
    t = np.linspace(0.0, 1.0, k + 1)
    for rot in range(4):
        c, sn = np.cos(0.5 * np.pi * rot), np.sin(0.5 * np.pi * rot)
        edge = np.stack([np.ones_like(s), s], axis=1)   # the core's x = +1 edge
        inner = a * edge
        outer = radius * edge / np.linalg.norm(edge, axis=1)[:, None]
        pts = inner[:, None, :] + t[None, :, None] * (outer - inner)[:, None, :]
        pts = pts.transpose(1, 0, 2).reshape(-1, 2)     # edge index fastest
        pts = pts @ np.array([[c, sn], [-sn, c]])
        pieces.append((pts, _grid_cells([m + 1, k + 1])))
    x, cells = _stack(pieces)
    return _finish(x + np.asarray(centre, dtype=np.float64), cells, cell, radius)


def annulus_geometry(r_inner, r_outer, n_radial, n_around, *, centre=(0.0, 0.0),
                     cell="quadrilateral"):
    """Nodes and cells of a ring: n_radial cells through the wall, n_around around it."""
    if not 0.0 < r_inner < r_outer:
        raise ValueError(f"radii {r_inner}, {r_outer}: need 0 < r_inner < r_outer")
    _check_count("n_radial", n_radial)
    _check_count("n_around", n_around, 3)
    r = np.linspace(r_inner, r_outer, n_radial + 1)
    theta = np.linspace(0.0, 2.0 * np.pi, n_around + 1)
    rr, tt = np.meshgrid(r, theta, indexing="ij")
    x = np.stack([(rr * np.cos(tt)).reshape(-1, order="F"),
                  (rr * np.sin(tt)).reshape(-1, order="F")], axis=1)
    return _finish(x + np.asarray(centre, dtype=np.float64),
                   _grid_cells([n_radial + 1, n_around + 1]), cell, r_outer)


def tube_geometry(r_inner, r_outer, length, n_radial, n_around, n_axial):
    """Nodes and hexahedra of a tube along z from 0 to ``length``: the ring of
    :func:`annulus_geometry` extruded in ``n_axial`` layers."""
    if not length > 0:
        raise ValueError(f"length = {length} must be > 0")
    _check_count("n_axial", n_axial)
    ring, quads = annulus_geometry(r_inner, r_outer, n_radial, n_around)
    z = np.linspace(0.0, length, n_axial + 1)
    x = np.concatenate([np.hstack([ring, np.full((len(ring), 1), zk)]) for zk in z])
    layers = [np.hstack([quads + k * len(ring), quads + (k + 1) * len(ring)])
              for k in range(n_axial)]
    return x, _orient(x, np.concatenate(layers), "hexahedron")


def ball_geometry(centre, radius, n):
    """Nodes and hexahedra of an O-grid ball with about n cells across its diameter."""
    _check_count("n (cells across the diameter)", n, 4)
    if not radius > 0:
        raise ValueError(f"radius = {radius} must be > 0")
    m = max(2, int(round(n * CORE_FRACTION)))
    k = max(1, int(round(0.5 * n * (1.0 - CORE_FRACTION))))
    a = CORE_FRACTION * radius
    s = np.linspace(-1.0, 1.0, m + 1)
    grid = np.meshgrid(s, s, s, indexing="ij")
    pieces = [(a * np.stack([g.reshape(-1, order="F") for g in grid], axis=1),
               _grid_cells([m + 1] * 3))]
    t = np.linspace(0.0, 1.0, k + 1)
    u, v = np.meshgrid(s, s, indexing="ij")
    u, v = u.reshape(-1, order="F"), v.reshape(-1, order="F")
    for axis in range(3):
        for sign in (-1.0, 1.0):
            face = np.empty((len(u), 3))
            face[:, axis] = sign
            face[:, (axis + 1) % 3] = u
            face[:, (axis + 2) % 3] = v
            inner = a * face
            outer = radius * face / np.linalg.norm(face, axis=1)[:, None]
            pts = inner[None, :, :] + t[:, None, None] * (outer - inner)[None, :, :]
            pieces.append((pts.reshape(-1, 3), _grid_cells([m + 1, m + 1, k + 1])))
    x, cells = _stack(pieces)
    return _finish(x + np.asarray(centre, dtype=np.float64), cells, "hexahedron", radius)


def _stack(pieces):
    xs, cells, offset = [], [], 0
    for x, c in pieces:
        xs.append(x)
        cells.append(c + offset)
        offset += len(x)
    return np.concatenate(xs), np.concatenate(cells)


def from_pieces(comm, pieces):
    """One DOLFINx mesh from several bodies' (nodes, cells) of one cell type.

    Args:
        comm: MPI communicator (the mesh is partitioned over it).
        pieces: Sequence of (x, cells) from the ``*_geometry`` functions.
    """
    if not pieces:
        raise ValueError("from_pieces needs at least one (x, cells) piece")
    gdim = {x.shape[1] for x, _ in pieces}
    nv = {c.shape[1] for _, c in pieces}
    if len(gdim) != 1 or len(nv) != 1:
        raise ValueError("pieces mix dimensions or cell types: give every piece the same "
                         "cell type")
    gdim, nv = gdim.pop(), nv.pop()
    names = [name for name, count in _VERTICES.items()
             if count == nv and (name in ("triangle", "quadrilateral")) == (gdim == 2)]
    x, cells = _stack(pieces)
    if comm.rank != 0:
        x, cells = np.zeros((0, gdim)), np.zeros((0, nv), dtype=np.int64)
    return _compat.create_mesh(comm, cells, x, names[0])


def box(comm, lo, hi, n, *, cell=None):
    """DOLFINx mesh of :func:`box_geometry`."""
    return from_pieces(comm, [box_geometry(lo, hi, n, cell=cell)])


def disc(comm, centre, radius, n, *, cell="quadrilateral"):
    """DOLFINx mesh of :func:`disc_geometry`."""
    return from_pieces(comm, [disc_geometry(centre, radius, n, cell=cell)])


def annulus(comm, r_inner, r_outer, n_radial, n_around, *, centre=(0.0, 0.0),
            cell="quadrilateral"):
    """DOLFINx mesh of :func:`annulus_geometry`."""
    return from_pieces(comm, [annulus_geometry(r_inner, r_outer, n_radial, n_around,
                                               centre=centre, cell=cell)])


def ball(comm, centre, radius, n):
    """DOLFINx mesh of :func:`ball_geometry`."""
    return from_pieces(comm, [ball_geometry(centre, radius, n)])


def tube(comm, r_inner, r_outer, length, n_radial, n_around, n_axial):
    """DOLFINx mesh of :func:`tube_geometry`."""
    return from_pieces(comm, [tube_geometry(r_inner, r_outer, length, n_radial, n_around,
                                            n_axial)])


__all__ = ["annulus", "annulus_geometry", "ball", "ball_geometry", "box", "box_geometry",
           "disc", "disc_geometry", "from_pieces", "tube", "tube_geometry"]
