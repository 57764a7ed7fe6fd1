"""The tagged coupling facets of a solid and what every coupling needs from the FE side."""

import numpy as np
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph import _compat
from dolfinx_sph.coupling import kernels
from dolfinx_sph.coupling.subcells import is_simplex
from dolfinx_sph.sph import SUPPORT, cross_pairs


def _tag_list(tags):
    return [tags] if np.isscalar(tags) else list(tags)


def reach_lists(centre, reach, x):
    """For each facet, the points of x within its reach of its centre (CSR).

    The search (:func:`~dolfinx_sph.sph.cross_pairs`) takes only the facets whose reach
    meets the points' box and the points in the box of those facets' reaches, so the
    far-field facets of a graded mesh set neither the work nor the cell size.

    Args:
        centre: (F, dim) facet centres.
        reach: (F,) distances, m.
        x: (N, dim) points.

    Returns:
        (offsets, points): the points of facet f are ``points[offsets[f]:offsets[f + 1]]``,
        indices into x.
    """
    # cross_pairs' criterion r < SUPPORT (h_q + h_s) / 2 with h_s = 0 is r < reach
    return cross_pairs(centre, 2.0 * np.asarray(reach) / SUPPORT, x, np.zeros(len(x)))


def reach_pairs(centre, reach, x):
    """The pairs of :func:`reach_lists` as two arrays (facet, point): per pair, the
    indices into centre and into x."""
    offsets, points = reach_lists(centre, reach, x)
    return np.repeat(np.arange(len(centre)), np.diff(offsets)), points


class CouplingSurface:
    """Boundary facets of a solid that carry the given tags, in the solid's node numbering.

    Each rank keeps the facets it owns; :meth:`geometry` gathers those of all ranks, so
    every rank sees the whole coupling surface (a surface, small next to the volume).

    Args:
        solid: The :class:`~dolfinx_sph.fe.ExplicitSolid`.
        facet_tags: Facet meshtags of the solid's mesh.
        tags: One tag or a sequence of tags of exterior facets.

    Raises:
        ValueError: a tag marks no facet, or some tagged facet is an interior facet.
    """

    def __init__(self, solid, facet_tags, tags):
        mesh = solid.mesh
        tdim = mesh.topology.dim
        fdim = tdim - 1
        # validates the meshtags' dimension and that every tag marks some facet
        self.nodes = solid.facet_nodes(facet_tags, tags)
        self.tags = _tag_list(tags)
        self.comm = solid.comm
        facets = facet_tags.indices[np.isin(facet_tags.values, self.tags)]
        mesh.topology.create_connectivity(fdim, tdim)
        mesh.topology.create_connectivity(fdim, 0)
        mesh.topology.create_connectivity(tdim, 0)
        exterior = dolfinx.mesh.exterior_facet_indices(mesh.topology)
        interior = self.comm.allreduce(int(np.count_nonzero(~np.isin(facets, exterior))),
                                       op=MPI.SUM)
        if interior:
            raise ValueError(f"{interior} facets with tags {self.tags} are interior facets: "
                             "tag only facets on the boundary of the mesh")
        facets = np.unique(facets[facets < mesh.topology.index_map(fdim).size_local])
        f2c = mesh.topology.connectivity(fdim, tdim)
        f2v = mesh.topology.connectivity(fdim, 0)
        c2v = mesh.topology.connectivity(tdim, 0)
        all_cells = _compat.cell_dofs(solid.V)
        nv = all_cells.shape[1]
        num_vertices = mesh.topology.index_map(0).size_local + mesh.topology.index_map(0).num_ghosts
        vertex_node = np.empty(num_vertices, dtype=np.int64)
        vertex_node[c2v.array.reshape(-1, nv)] = all_cells
        nfv = {"triangle": 2, "quadrilateral": 2, "tetrahedron": 3,
               "hexahedron": 4}[solid.cell_name]
        self.facet_nodes = np.ascontiguousarray(
            vertex_node[f2v.array.reshape(-1, nfv)[facets]].reshape(-1, nfv))
        cell = np.array([f2c.links(f)[0] for f in facets], dtype=np.int64)
        self.inner_nodes = np.ascontiguousarray(all_cells[cell].reshape(-1, nv), dtype=np.int64)
        self.edges = kernels.FACET_EDGES[nfv]
        self.dim = solid.gdim
        self.num_local = len(facets)
        #: (comm.size + 1,) range of each rank's facets in the gathered (rank-order) numbering
        self.offsets = np.concatenate(
            ([0], np.cumsum(self.comm.allgather(self.num_local)))).astype(np.int64)
        self.num_global = int(self.offsets[-1])
        self.simplex = is_simplex(solid.cell_name)
        #: (F, nfv) where each facet's nodes stand among its cell's (:attr:`inner_nodes`),
        #: over the facets of all ranks
        local_vertices = np.argmax(self.inner_nodes[:, :, None] == self.facet_nodes[:, None, :],
                                   axis=1).reshape(-1, nfv)
        self.facet_vertices = (local_vertices if self.comm.size == 1
                               else np.vstack(self.comm.allgather(local_vertices)))

    def geometry(self, x):
        """Current centre, size, radius and outward normal of every coupling facet.

        Args:
            x: (num_nodes, gdim) current nodal positions (owned then ghost).

        Returns:
            (centre (F, gdim), size (F,), radius (F,), normal (F, gdim)) over the facets of
            all ranks, in rank order (every rank gets the same arrays).
        """
        n, dim = self.num_local, self.dim
        centre, normal = np.empty((n, dim)), np.empty((n, dim))
        size, radius = np.empty(n), np.empty(n)
        kernels.facet_geometry(x, self.facet_nodes, self.edges, self.inner_nodes, centre,
                               size, radius, normal)
        if self.comm.size == 1:
            return centre, size, radius, normal
        packed = np.hstack([centre, size[:, None], radius[:, None], normal])
        packed = np.vstack(self.comm.allgather(packed))
        return (packed[:, :dim].copy(), packed[:, dim].copy(), packed[:, dim + 1].copy(),
                packed[:, dim + 2:].copy())

    def owner(self, facet):
        """Rank owning each facet of the gathered numbering, and its index there.

        Args:
            facet: (n,) int indices into the arrays of :meth:`geometry`.

        Returns:
            ((n,) int64 ranks, (n,) int64 rows of those ranks' :attr:`facet_nodes`).
        """
        facet = np.asarray(facet, dtype=np.int64)
        rank = np.searchsorted(self.offsets, facet, side="right") - 1
        return rank, facet - self.offsets[rank]

    def facet_coordinates(self, x):
        """Nodal vectors (coordinates, velocities) at the nodes of every coupling facet
        (collective).

        Args:
            x: (num_nodes, gdim) nodal values (owned then ghost), e.g. current positions.

        Returns:
            (F, nfv, gdim) over the facets of all ranks, in the order of :meth:`geometry`.
        """
        return self._gathered(x, self.facet_nodes)

    def cell_coordinates(self, x):
        """Nodal vectors at the nodes of every coupling facet's cell (collective).

        Returns:
            (F, nv, gdim) over the facets of all ranks, each cell's nodes in its vertex
            order (:attr:`inner_nodes`).
        """
        return self._gathered(x, self.inner_nodes)

    def _gathered(self, x, nodes):
        local = np.ascontiguousarray(x[nodes])
        if self.comm.size == 1:
            return local
        count = nodes.shape[1]
        width = count * self.dim
        counts = (np.diff(self.offsets) * width).tolist()
        displs = (self.offsets[:-1] * width).tolist()
        out = np.empty((self.num_global, count, self.dim))
        self.comm.Allgatherv(local, [out, (counts, displs), MPI.DOUBLE])
        return out
