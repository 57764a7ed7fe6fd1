"""ParticleSet: the structure of arrays of an SPH particle cloud (owned first, then ghosts).

The material arrays (``rho, e, S, p, c, eps_p, T, damage, burn, mat``) follow the
material-point contract of docs/architecture.md, so
:func:`dolfinx_sph.materials.update_points` runs on them (or on their owned slices)
directly.
"""

import logging

import numpy as np

from ..constants import ROOM_TEMPERATURE

logger = logging.getLogger(__name__)

#: Flag bit: the particle's velocity is prescribed (wall particle, fixed or moving); it is
#: not accelerated but moves with its own velocity and keeps its density/stress updates.
FLAG_FIXED = 1

#: Field name -> (per-particle shape given dim, dtype). Order = order of fields().
_FIELD_SPECS = (
    ("x", "vec", np.float64),
    ("v", "vec", np.float64),
    ("m", "scalar", np.float64),
    ("rho", "scalar", np.float64),
    ("h", "scalar", np.float64),
    ("e", "scalar", np.float64),
    ("S", "tensor", np.float64),
    ("p", "scalar", np.float64),
    ("c", "scalar", np.float64),
    ("eps_p", "scalar", np.float64),
    ("T", "scalar", np.float64),
    ("damage", "scalar", np.float64),
    ("burn", "scalar", np.float64),
    ("mat", "scalar", np.int32),
    ("flags", "scalar", np.int32),
    ("gid", "scalar", np.int64),
    ("body", "scalar", np.int32),
)
FIELD_NAMES = tuple(name for name, _, _ in _FIELD_SPECS)


def _field_shape(kind, n, dim):
    if kind == "vec":
        return (n, dim)
    if kind == "tensor":
        return (n, 3, 3)
    return (n,)


class ParticleSet:
    """Particles as a structure of arrays; owned particles first, ghosts after.

    Attributes:
        dim: spatial dimension (1, 2 or 3).
        n_owned: number of owned particles (indices 0 .. n_owned-1).
        n_ghost: number of ghost particles (indices n_owned .. n-1).
        eta: h / dx ratio the particles were generated with.
        x, v: (N, dim) position (m) and velocity (m/s).
        m, rho, h, e: (N,) mass (kg), density (kg/m^3), smoothing length (m), specific
            internal energy (J/kg).
        S: (N, 3, 3) deviatoric Cauchy stress, Pa (2-D: plane strain, S_zz kept).
        p, c: (N,) pressure (Pa) and bulk sound speed (m/s).
        eps_p, T, damage, burn: (N,) material state (see docs/architecture.md).
        mat: (N,) int32 material id; flags: (N,) int32 (FLAG_FIXED); gid: (N,) int64 global
            id; body: (N,) int32 body id.

    Args:
        dim: 1, 2 or 3.
        n: number of (owned) particles to allocate, all fields zero.
        eta: h / dx ratio (kept for the artificial stress reference spacing).
    """

    def __init__(self, dim, n=0, *, eta=1.3):
        if dim not in (1, 2, 3):
            raise ValueError(f"ParticleSet: dim must be 1, 2 or 3, got {dim!r}")
        self.dim = int(dim)
        self.eta = float(eta)
        self.n_owned = int(n)
        self.n_ghost = 0
        for name, kind, dtype in _FIELD_SPECS:
            setattr(self, name, np.zeros(_field_shape(kind, n, dim), dtype=dtype))

    def __len__(self):
        return self.n_owned + self.n_ghost

    @property
    def n(self):
        """Total number of particles (owned + ghosts)."""
        return self.n_owned + self.n_ghost

    def fields(self):
        """All per-particle arrays, name -> array (first axis = particle), owned then ghosts.

        The arrays are the set's own (no copy): slice them to send a subset.
        """
        return {name: getattr(self, name) for name in FIELD_NAMES}

    def material_arrays(self, stop=None):
        """(rho, e, S, p, c, eps_p, T, damage, burn) views of the first ``stop`` particles."""
        stop = self.n if stop is None else stop
        return (self.rho[:stop], self.e[:stop], self.S[:stop], self.p[:stop],
                self.c[:stop], self.eps_p[:stop], self.T[:stop], self.damage[:stop],
                self.burn[:stop])

    @classmethod
    def from_fields(cls, fields, *, dim=None, n_owned=None, eta=1.3):
        """Build a set from a dict name -> array (as made by :meth:`fields`).

        Args:
            fields: dict with every name of FIELD_NAMES, equal first-axis lengths.
            dim: spatial dimension (default: from the shape of ``fields['x']``).
            n_owned: how many leading particles are owned (default all); the rest are
                ghosts.
            eta: h / dx ratio.
        """
        missing = [name for name in FIELD_NAMES if name not in fields]
        if missing:
            raise ValueError(f"ParticleSet.from_fields: missing fields {missing}; pass the "
                             f"dict of ParticleSet.fields()")
        x = np.asarray(fields["x"])
        dim = x.shape[1] if dim is None else dim
        ps = cls(dim, 0, eta=eta)
        ps.set_fields(fields, n_owned=n_owned)
        return ps

    def set_fields(self, fields, *, n_owned=None):
        """Replace every array by a copy of ``fields[name]`` (resizes the set)."""
        n = np.asarray(fields["x"]).shape[0]
        for name, kind, dtype in _FIELD_SPECS:
            arr = np.ascontiguousarray(fields[name], dtype=dtype)
            shape = _field_shape(kind, n, self.dim)
            if arr.shape != shape:
                raise ValueError(f"ParticleSet: field {name!r} has shape {arr.shape}, "
                                 f"expected {shape}")
            setattr(self, name, arr.copy())
        self.n_owned = n if n_owned is None else int(n_owned)
        if not 0 <= self.n_owned <= n:
            raise ValueError(f"ParticleSet: n_owned = {self.n_owned} outside 0..{n}")
        self.n_ghost = n - self.n_owned

    def set_ghosts(self, fields):
        """Replace the ghosts by the particles of ``fields`` (dict as from fields()).

        Owned particles are kept; ``fields`` may be empty (length 0) to drop all ghosts.
        """
        own = {name: arr[: self.n_owned] for name, arr in self.fields().items()}
        merged = {name: np.concatenate([own[name], np.asarray(fields[name])])
                  for name in FIELD_NAMES}
        self.set_fields(merged, n_owned=self.n_owned)

    def select(self, index, *, n_owned=None):
        """New set holding the particles ``index`` (int array or bool mask), copied."""
        ps = ParticleSet(self.dim, 0, eta=self.eta)
        ps.set_fields({name: arr[index] for name, arr in self.fields().items()},
                      n_owned=n_owned)
        return ps

    def permute(self, order):
        """Reorder all particles in place by ``order`` (must keep owned before ghosts)."""
        for name in FIELD_NAMES:
            setattr(self, name, np.ascontiguousarray(getattr(self, name)[order]))

    def copy(self):
        """Deep copy."""
        ps = ParticleSet(self.dim, 0, eta=self.eta)
        ps.set_fields(self.fields(), n_owned=self.n_owned)
        return ps

    def validate(self):
        """Check the owned particles; raise ValueError with a one-line fix on bad input."""
        n = self.n_owned
        if n == 0:
            raise ValueError("ParticleSet is empty: create particles (box(), sphere(), ring(), "
                             "...) before building a solver")
        bad = ~(np.isfinite(self.x[:n]).all(axis=1) & np.isfinite(self.v[:n]).all(axis=1)
                & np.isfinite(self.m[:n]) & np.isfinite(self.rho[:n])
                & np.isfinite(self.h[:n]) & np.isfinite(self.e[:n]))
        if bad.any():
            raise ValueError(f"ParticleSet: {int(bad.sum())} particles have NaN or infinite "
                             f"position, velocity, mass, density, h or energy (first index "
                             f"{int(np.argmax(bad))}); remove or re-initialise them")
        for name, what in (("m", "mass"), ("rho", "density"), ("h", "smoothing length")):
            arr = getattr(self, name)[:n]
            nbad = int((arr <= 0.0).sum())
            if nbad:
                raise ValueError(f"ParticleSet: {nbad} particles have non-positive {what} "
                                 f"({name} <= 0); give every particle {name} > 0")


def merge(*sets):
    """One set holding the owned particles of all ``sets``; global ids renumbered 0..N-1.

    Raises:
        ValueError: for sets of different dimension or no set.
    """
    sets = [s for s in sets if s is not None]
    if not sets:
        raise ValueError("merge: give at least one ParticleSet")
    dims = {s.dim for s in sets}
    if len(dims) != 1:
        raise ValueError(f"merge: all sets must have the same dimension, got {sorted(dims)}")
    out = ParticleSet(sets[0].dim, 0, eta=sets[0].eta)
    out.set_fields({name: np.concatenate([getattr(s, name)[: s.n_owned] for s in sets])
                    for name in FIELD_NAMES})
    out.gid[:] = np.arange(out.n_owned)
    return out


def from_points(x, dx, rho0, *, eta=1.3, velocity=None, material=0, body=0, e0=0.0,
                T0=ROOM_TEMPERATURE, mass=None, flags=0):
    """Particles at given points with spacing dx: mass = rho0 dx^d, h = eta dx.

    Args:
        x: (N, dim) positions, m.
        dx: particle spacing, m.
        rho0: initial density, kg/m^3.
        eta: h / dx.
        velocity: initial velocity (dim,) or (N, dim), m/s; default 0.
        material: material id (MaterialTable index).
        body: body id.
        e0: initial specific internal energy, J/kg.
        T0: initial temperature, K.
        mass: per-particle mass (scalar or (N,)), kg; default rho0 dx^d.
        flags: particle flags (e.g. FLAG_FIXED for wall particles).
    """
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    n, dim = x.shape
    if dx <= 0.0 or eta <= 0.0 or rho0 <= 0.0:
        raise ValueError(f"particle generator: dx, eta and rho0 must be > 0, got dx={dx:g}, "
                         f"eta={eta:g}, rho0={rho0:g}")
    ps = ParticleSet(dim, n, eta=eta)
    ps.x[:] = x
    if velocity is not None:
        ps.v[:] = np.asarray(velocity, dtype=np.float64)
    ps.m[:] = rho0 * dx**dim if mass is None else mass
    ps.rho[:] = rho0
    ps.h[:] = eta * dx
    ps.e[:] = e0
    ps.T[:] = T0
    ps.burn[:] = 1.0
    ps.mat[:] = material
    ps.body[:] = body
    ps.flags[:] = flags
    ps.gid[:] = np.arange(n)
    return ps


def lattice_points(lo, hi, dx):
    """Cell centres of a Cartesian lattice of spacing dx filling the box [lo, hi]."""
    lo = np.atleast_1d(np.asarray(lo, dtype=np.float64))
    hi = np.atleast_1d(np.asarray(hi, dtype=np.float64))
    counts = np.maximum(np.round((hi - lo) / dx).astype(int), 0)
    axes = [lo[a] + (np.arange(counts[a]) + 0.5) * dx for a in range(lo.shape[0])]
    grids = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=1)


def box(lo, hi, dx, rho0, **options):
    """Particles on a lattice of spacing dx filling the box [lo, hi] (1, 2 or 3-D).

    Keyword options are those of :func:`from_points`.
    """
    return from_points(lattice_points(lo, hi, dx), dx, rho0, **options)


def sphere(centre, radius, dx, rho0, **options):
    """Particles on a lattice inside a sphere (3-D), disk (2-D) or segment (1-D)."""
    centre = np.atleast_1d(np.asarray(centre, dtype=np.float64))
    pts = lattice_points(centre - radius, centre + radius, dx)
    keep = np.linalg.norm(pts - centre, axis=1) <= radius
    return from_points(pts[keep], dx, rho0, **options)


def disk(centre, radius, dx, rho0, **options):
    """2-D disk: same as :func:`sphere` with a 2-D centre."""
    if len(centre) != 2:
        raise ValueError("disk: centre must have 2 coordinates; use sphere() in 3-D")
    return sphere(centre, radius, dx, rho0, **options)


def cylinder(centre, radius, length, dx, rho0, *, axis=2, **options):
    """3-D cylinder of given radius and length along coordinate ``axis``, centred at centre."""
    centre = np.asarray(centre, dtype=np.float64)
    half = np.full(3, radius)
    half[axis] = 0.5 * length
    pts = lattice_points(centre - half, centre + half, dx)
    radial = [a for a in range(3) if a != axis]
    keep = np.linalg.norm(pts[:, radial] - centre[radial], axis=1) <= radius
    return from_points(pts[keep], dx, rho0, **options)


def _layer_radii(name, r_inner, r_outer, dx):
    """Radii r_inner + (k + 1/2) dx of the concentric layers of ``ring`` and ``shells``
    (at least one), after checking the arguments."""
    if not 0.0 <= r_inner < r_outer:
        raise ValueError(f"{name}: need 0 <= r_inner < r_outer, got {r_inner:g}, {r_outer:g}")
    if not dx > 0.0:
        raise ValueError(f"{name}: dx must be > 0 (the particle spacing, m), got {dx:g}")
    nlayer = max(int(round((r_outer - r_inner) / dx)), 1)
    return r_inner + (np.arange(nlayer) + 0.5) * dx


def ring(centre, r_inner, r_outer, dx, rho0, *, sector=2.0 * np.pi, **options):
    """2-D ring (annulus) of concentric particle circles of spacing dx.

    Circle k has radius ``r_inner + (k + 1/2) dx`` and ``round(sector r / dx)`` equally
    spaced particles; each particle's mass is rho0 times its share of the circle's band
    area (about rho0 dx^2), so that the ring's mass is exact.

    Args:
        sector: the angle the ring spans from the first axis, rad (the whole ring by
            default). A part of the ring keeps its particles half a spacing off its two
            edges, so that a sector of pi/2 between two symmetry planes is a whole ring.
    """
    if not 0.0 < sector <= 2.0 * np.pi:
        raise ValueError(f"ring: sector must be in (0, 2 pi] rad, got {sector:g}")
    radii = _layer_radii("ring", r_inner, r_outer, dx)
    centre = np.asarray(centre, dtype=np.float64)
    whole = sector == 2.0 * np.pi
    pts, mass = [], []
    for k, r in enumerate(radii):
        count = max(int(round(sector * r / dx)), 1)
        # a whole ring's circles alternate their phase; a part keeps off its edges
        phi = sector * (np.arange(count) + (0.5 * (k % 2) if whole else 0.5)) / count
        pts.append(centre + r * np.stack([np.cos(phi), np.sin(phi)], axis=1))
        mass.append(np.full(count, rho0 * sector * r * dx / count))
    return from_points(np.concatenate(pts), dx, rho0, mass=np.concatenate(mass), **options)


def shells(centre, r_inner, r_outer, dx, rho0, *, axis=2, **options):
    """3-D ball or spherical shell of concentric particle shells of spacing dx: a smooth
    surface (a lattice ball is flat over a radius of about sqrt(R dx) at its poles).

    Shell k has radius ``r_inner + (k + 1/2) dx`` and ``round(4 pi r^2 / dx^2)`` particles
    on a Fibonacci spiral about ``axis`` whose first and last points are the poles (so a
    particle lies on the axis at ``centre - r e_axis``); each particle's mass is rho0 times
    its share of the shell's band volume, so that the ball's mass is exact.
    """
    radii = _layer_radii("shells", r_inner, r_outer, dx)
    if axis not in (0, 1, 2):
        raise ValueError(f"shells: axis must be 0, 1 or 2, got {axis!r}")
    centre = np.asarray(centre, dtype=np.float64)
    golden = np.pi * (3.0 - np.sqrt(5.0))
    pts, mass = [], []
    for k, r in enumerate(radii):
        count = max(int(round(4.0 * np.pi * r * r / (dx * dx))), 2)
        along = -1.0 + 2.0 * np.arange(count) / (count - 1)
        phi = golden * (np.arange(count) + k)
        across = np.sqrt(np.clip(1.0 - along * along, 0.0, 1.0))
        unit = np.empty((count, 3))
        unit[:, axis] = along
        unit[:, (axis + 1) % 3] = across * np.cos(phi)
        unit[:, (axis + 2) % 3] = across * np.sin(phi)
        pts.append(centre + r * unit)
        band = 4.0 / 3.0 * np.pi * ((r + 0.5 * dx) ** 3 - (r - 0.5 * dx) ** 3)
        mass.append(np.full(count, rho0 * band / count))
    return from_points(np.concatenate(pts), dx, rho0, mass=np.concatenate(mass), **options)


# Vertex tuples splitting reference quads and hexes into simplices (DOLFINx's tensor
# vertex order: quad v0(0,0) v1(1,0) v2(0,1) v3(1,1); hex adds z). The hex split is the
# Kuhn triangulation along the diagonal v0-v7.
_QUAD_SPLIT = ((0, 1, 3), (0, 3, 2))
_HEX_SPLIT = ((0, 1, 3, 7), (0, 1, 5, 7), (0, 2, 3, 7), (0, 2, 6, 7), (0, 4, 5, 7),
              (0, 4, 6, 7))


def _inside_simplices(points, simplices, tol):
    """Mask of points inside any simplex (array (ns, d+1, d)) by barycentric coordinates."""
    inside = np.zeros(points.shape[0], dtype=bool)
    for verts in simplices:
        x0 = verts[0]
        A = (verts[1:] - x0).T
        lam = np.linalg.solve(A, (points - x0).T).T
        bary = np.concatenate([1.0 - lam.sum(axis=1, keepdims=True), lam], axis=1)
        inside |= (bary >= -tol).all(axis=1)
    return inside


def in_mesh(mesh, dx, rho0, *, cell_tags=None, tags=None, **options):
    """Particles on a lattice of spacing dx inside the local cells of a DOLFINx mesh.

    Each lattice point is kept if it lies in a cell (barycentric test on the cell's
    vertices; quads and hexes are split into simplices, so curved or non-planar cells are
    approximated by them). Points on shared faces are kept once.

    Args:
        mesh: dolfinx.mesh.Mesh (simplices, quadrilaterals or hexahedra).
        dx: lattice spacing, m.
        rho0: density, kg/m^3.
        cell_tags: optional dolfinx MeshTags on cells; with ``tags`` only those cells fill.
        tags: tag value or sequence of values to fill (needs cell_tags).
        **options: as for :func:`from_points`.
    """
    from .. import _compat

    gdim = mesh.geometry.dim
    tdim = mesh.topology.dim
    if tdim != gdim:
        raise ValueError("in_mesh: the mesh must have topological dimension = geometric "
                         "dimension (fill a volume mesh, not a surface)")
    ncells = mesh.topology.index_map(tdim).size_local
    cells = np.arange(ncells, dtype=np.int32)
    if cell_tags is not None:
        values = np.atleast_1d(tags) if tags is not None else np.unique(cell_tags.values)
        cells = cell_tags.indices[np.isin(cell_tags.values, values)]
        cells = cells[cells < ncells]
    dofmap = _compat.geometry_dofmap(mesh)
    coords = mesh.geometry.x[:, :gdim]
    name = mesh.topology.cell_type.name
    nvert = {"interval": 2, "triangle": 3, "tetrahedron": 4, "quadrilateral": 4,
             "hexahedron": 8}[name]
    split = {"quadrilateral": _QUAD_SPLIT, "hexahedron": _HEX_SPLIT}.get(
        name, (tuple(range(nvert)),))
    keys = []
    tol = 1e-10
    for cell in cells:
        verts = coords[dofmap[cell, :nvert]]
        lo = np.floor(verts.min(axis=0) / dx - 0.5).astype(np.int64)
        hi = np.ceil(verts.max(axis=0) / dx - 0.5).astype(np.int64)
        axes = [np.arange(lo[a], hi[a] + 1) for a in range(gdim)]
        idx = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
        pts = (idx + 0.5) * dx
        simplices = np.array([verts[list(s)] for s in split])
        keys.append(idx[_inside_simplices(pts, simplices, tol)])
    if keys:
        idx = np.unique(np.concatenate(keys), axis=0)
    else:
        idx = np.zeros((0, gdim), dtype=np.int64)
    logger.info("in_mesh: %d particles in %d cells", idx.shape[0], len(cells))
    return from_points((idx + 0.5) * dx, dx, rho0, **options)


def from_meshio(source, dx, rho0, *, dim=None, **options):
    """Particles at the points of a meshio mesh or file (mass rho0 dx^d, h = eta dx).

    Args:
        source: a meshio.Mesh or a file name meshio can read.
        dx: particle spacing the points represent, m.
        rho0: density, kg/m^3.
        dim: keep the first ``dim`` coordinates (default: 3, or 2 if all z are 0).
        **options: as for :func:`from_points`.
    """
    import meshio

    mesh = meshio.read(source) if not isinstance(source, meshio.Mesh) else source
    pts = np.asarray(mesh.points, dtype=np.float64)
    if dim is None:
        dim = 2 if pts.shape[1] == 2 or np.all(pts[:, 2] == 0.0) else 3
    return from_points(pts[:, :dim], dx, rho0, **options)
