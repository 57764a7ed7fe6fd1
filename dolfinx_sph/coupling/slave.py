"""Master-slave contact: slave points that crossed tagged master facets are pushed back.

Each step, after the drift (``Simulation`` calls :meth:`correct`), every slave point (an SPH
particle, or a node of the slave facets of the solid) found behind a master facet, inside
the body, is moved back onto the facet by a normal impulse J that is applied as -J to the
facet's nodes with the facet shape functions: momentum is conserved to round-off and the
contact is frictionless (docs/coupling.md, "Master-slave contact").

On several ranks every rank gathers the master surface's nodes (:class:`ContactNodes`) and
the slaves near it, runs the same sweeps on the same data (slaves in global-id order, so
one rank gives the same result as many) and writes the result into its own copies.
"""

import logging
import math

import numpy as np
from mpi4py import MPI
from numba import njit

from dolfinx_sph.coupling.kernels import projection_coordinates
from dolfinx_sph.coupling.surface import CouplingSurface, reach_pairs
from dolfinx_sph.sph.solver import coulomb_coefficient

logger = logging.getLogger(__name__)

#: Gap below which a slave counts as penetrated, in facet lengths (round-off margin).
GAP_TOL = 1e-12
#: A corrected slave is put this far outside its facet, in facet lengths: clear of the
#: round-off tolerance of the inside-a-cell tests (1e-12), so that it counts as outside.
PUSH_MARGIN = 1e-9
#: Slack of the "projection falls on the facet" test, in facet coordinates: a slave on the
#: edge between two facets, or behind a slightly convex edge (where the normal projections
#: on both sides miss their facets), must be caught by one of them.
EDGE_TOL = 1e-2
#: Largest number of correction sweeps per step (a sweep moves facet nodes, which can push
#: a neighbouring slave behind a facet; the sweeps stop when none is left).
MAX_SWEEPS = 20


@njit(cache=True)
def _behind(p, xm, nodes, outward, weights, normal):
    """Gap of point p along the outward normal of the simplex facet ``nodes`` (a segment
    in 2-D, a triangle in 3-D) and the facet shape functions at its projection (written
    to ``weights``; ``normal`` is scratch); +inf when the projection falls outside the
    facet."""
    s, t = projection_coordinates(p, xm, nodes)
    if s < -EDGE_TOL or t < -EDGE_TOL or s + t > 1.0 + EDGE_TOL:
        return np.inf
    s = max(s, 0.0)
    t = max(t, 0.0)
    if s + t > 1.0:
        s, t = s / (s + t), t / (s + t)
    _facet_normal(xm, nodes, outward, normal)
    gap = 0.0
    for d in range(xm.shape[1]):
        gap += (p[d] - xm[nodes[0], d]) * normal[d]
    if nodes.shape[0] == 2:
        weights[0] = 1.0 - s
        weights[1] = s
    else:
        weights[0] = 1.0 - s - t
        weights[1] = s
        weights[2] = t
    return gap


@njit(cache=True)
def _grown_boxes(xm, simplices, simplex_facet, depth):
    """Bounding box of each simplex grown by its facet's depth: the cheap first test."""
    dim = xm.shape[1]
    lo = np.empty((simplices.shape[0], dim))
    hi = np.empty((simplices.shape[0], dim))
    for j in range(simplices.shape[0]):
        grow = depth[simplex_facet[j]]
        for d in range(dim):
            lo[j, d] = np.inf
            hi[j, d] = -np.inf
            for q in range(simplices.shape[1]):
                lo[j, d] = min(lo[j, d], xm[simplices[j, q], d])
                hi[j, d] = max(hi[j, d], xm[simplices[j, q], d])
            lo[j, d] -= grow
            hi[j, d] += grow
    return lo, hi


@njit(cache=True)
def _deepest(p, own, xm, simplices, simplex_facet, outward, depth, tol, lo, hi, weights,
             best_w, normal):
    """The master simplex point p is most deeply behind: gap in (-depth, -tol depth), the
    largest such; simplices holding node ``own`` are skipped. Returns (simplex or -1, gap)
    and leaves its facet shape functions in best_w."""
    best = -1
    best_gap = -np.inf
    for j in range(simplices.shape[0]):
        near = True
        for d in range(xm.shape[1]):
            if p[d] < lo[j, d] or p[d] > hi[j, d]:
                near = False
        if not near:
            continue
        skip = False
        for q in range(simplices.shape[1]):
            if simplices[j, q] == own:
                skip = True
        if skip:
            continue
        f = simplex_facet[j]
        gap = _behind(p, xm, simplices[j], outward[f], weights, normal)
        if -depth[f] < gap < -tol * depth[f] and gap > best_gap:
            best, best_gap = j, gap
            best_w[:] = weights
    return best, best_gap


@njit(cache=True)
def _relative_motion(v_slave, m_slave, vm, mm, nodes, weights, normal, rel):
    """A slave against its facet point (facet shape-function weights on the nodes):
    (w = 1 / m_s + sum_a N_a^2 / M_a, the relative normal velocity u_n, the sliding speed
    |u_t|); rel <- u_t, the relative velocity less its normal part."""
    inv_mass = 1.0 / m_slave
    for q in range(nodes.shape[0]):
        inv_mass += weights[q] * weights[q] / mm[nodes[q]]
    approach = 0.0
    for d in range(rel.shape[0]):
        rel[d] = v_slave[d]
        for q in range(nodes.shape[0]):
            rel[d] -= weights[q] * vm[nodes[q], d]
        approach += rel[d] * normal[d]
    slide = 0.0
    for d in range(rel.shape[0]):
        rel[d] -= approach * normal[d]
        slide += rel[d] * rel[d]
    return inv_mass, approach, math.sqrt(slide)


@njit(cache=True)
def _coulomb(rel, slide, limit, stop):
    """rel (the sliding velocity u_t, |u_t| = slide) <- Coulomb's impulse or force against
    it, of size min(limit, stop): mu times the normal one, but no more than the one that
    stops the sliding. Returns that size."""
    size = min(limit, stop) if slide > 0.0 else 0.0
    for d in range(rel.shape[0]):
        rel[d] *= -size / slide if size > 0.0 else 0.0
    return size


@njit(cache=True)
def push_back(xs, vs, ms, slaves, own, xm, vm, mm, simplices, simplex_facet, outward, depth,
              dt, apply, friction=0.0):
    """One sweep over the slaves against the master facets, split into simplices.

    Slave k is point ``slaves[k]`` of (xs, vs, ms); a simplex holding node ``own[k]`` of the
    master arrays is skipped (-1: none). Simplex j (nodes ``simplices[j]``: segments in
    2-D, triangles in 3-D) belongs to facet ``simplex_facet[j]``. The slave is behind it
    when its projection falls on the simplex and its gap g along the outward normal lies
    in (-depth[f], -GAP_TOL depth[f]); the largest such gap is taken. The slave and master
    arrays may be the same (FE-FE contact on one mesh).

    With ``apply``, with w = 1/m_s + sum_a N_a^2 / M_a (N_a the facet shape functions at
    the projection, M_a the nodal masses):

    - the gap closes: the slave moves by -g' n / (w m_s), node a of the simplex by
      g' N_a n / (w M_a) (the centre of mass stays), g' = g - PUSH_MARGIN depth[f];
    - a normal impulse J = min(-g / dt, max(0, -u_n)) / w (u_n the slave's normal velocity
      relative to the facet point): the slave gets J n / m_s, node a -N_a J n / M_a;
    - with ``friction`` mu > 0, Coulomb's tangential impulse J_t = min(mu J, |u_t| / w)
      against the relative tangential velocity u_t, applied the same way: sliding takes
      mu J, and no more than stops the sliding (w is the same in every direction), so
      it too never adds kinetic energy.

    J = -g / (dt w) is the impulse whose drift would have landed the slave on the facet:
    for a slave that reached the facet in this drift (the usual case) it is the one taken,
    and x = x_old + dt v holds. It is bounded by the impulse that stops the approach, so
    a slave already moving out (a facet that moved onto it, the second facet of a corner)
    gets none and a correction never adds kinetic energy: unbounded, it did, and the
    cycling sweeps at the corner of a detonation wall inverted its cells
    (docs/detonation.md).

    Returns:
        (number of penetrated slaves, sum of J over them, sum of J_t over them).
    """
    dim = xm.shape[1]
    nsv = simplices.shape[1]
    count = 0
    total = 0.0
    total_t = 0.0
    weights = np.empty(nsv)
    best_w = np.empty(nsv)
    normal = np.empty(dim)
    rel = np.empty(dim)
    lo, hi = _grown_boxes(xm, simplices, simplex_facet, depth)
    # the simplices whose grown box meets the slaves' box: every slave's candidates
    box_lo = np.full(dim, np.inf)
    box_hi = np.full(dim, -np.inf)
    for k in range(slaves.shape[0]):
        for d in range(dim):
            box_lo[d] = min(box_lo[d], xs[slaves[k], d])
            box_hi[d] = max(box_hi[d], xs[slaves[k], d])
    near = np.ones(simplices.shape[0], dtype=np.bool_)
    for j in range(simplices.shape[0]):
        for d in range(dim):
            if hi[j, d] < box_lo[d] or lo[j, d] > box_hi[d]:
                near[j] = False
    candidates = np.flatnonzero(near)
    near_simplices = simplices[candidates]
    near_facet = simplex_facet[candidates]
    near_lo = lo[candidates]
    near_hi = hi[candidates]
    for k in range(slaves.shape[0]):
        i = slaves[k]
        best, best_gap = _deepest(xs[i], own[k], xm, near_simplices, near_facet, outward,
                                  depth, GAP_TOL, near_lo, near_hi, weights, best_w, normal)
        if best < 0:
            continue
        best = candidates[best]
        count += 1
        if not apply:
            continue
        nodes = simplices[best]
        # the normal of the chosen simplex (recomputed: it is not kept per candidate)
        _facet_normal(xm, nodes, outward[simplex_facet[best]], normal)
        inv_mass, approach, slide = _relative_motion(vs[i], ms[i], vm, mm, nodes, best_w,
                                                     normal, rel)
        # the impulse that lands the slave on the facet at this drift, but no more than
        # stops the approach
        impulse = min(-best_gap / dt, max(0.0, -approach)) / inv_mass
        shift = (PUSH_MARGIN * depth[simplex_facet[best]] - best_gap) / inv_mass
        total += impulse
        total_t += _coulomb(rel, slide, friction * impulse, slide / inv_mass)
        for d in range(dim):
            kick = impulse * normal[d] + rel[d]
            vs[i, d] += kick / ms[i]
            xs[i, d] += shift * normal[d] / ms[i]
            for q in range(nsv):
                a = nodes[q]
                vm[a, d] -= kick * best_w[q] / mm[a]
                xm[a, d] -= shift * normal[d] * best_w[q] / mm[a]
    return count, total, total_t


@njit(cache=True)
def _facet_normal(xm, nodes, outward, normal):
    """Unit normal of a simplex facet, on the side of ``outward``."""
    a = nodes[0]
    if xm.shape[1] == 2:
        b = nodes[1]
        normal[0] = -(xm[b, 1] - xm[a, 1])
        normal[1] = xm[b, 0] - xm[a, 0]
    else:
        b = nodes[1]
        c = nodes[2]
        e1 = xm[b] - xm[a]
        e2 = xm[c] - xm[a]
        normal[0] = e1[1] * e2[2] - e1[2] * e2[1]
        normal[1] = e1[2] * e2[0] - e1[0] * e2[2]
        normal[2] = e1[0] * e2[1] - e1[1] * e2[0]
    norm = math.sqrt((normal * normal).sum())
    if (normal * outward).sum() < 0.0:
        norm = -norm
    for d in range(normal.shape[0]):
        normal[d] /= norm


#: Split of a facet into simplices, by the facet's vertex count (DOLFINx vertex order).
FACET_SIMPLICES = {2: np.array([[0, 1]]), 3: np.array([[0, 1, 2]]),
                   4: np.array([[0, 1, 3], [0, 3, 2]])}
#: Both splits of a quadrilateral facet (along 0-3 and along 1-2): the push-back of
#: particles against hexahedra puts a slave outside both, as a warped facet (a bulging
#: tube) is split by its cell's tetrahedra along either diagonal, depending on the vertex
#: order (DOLFINx 0.9 left 87 particles inside the cells that 0.5.2 did not).
FACET_ENVELOPE = {4: np.array([[0, 1, 3], [0, 3, 2], [0, 1, 2], [1, 3, 2]])}


class ContactNodes:
    """Nodes of a solid, by global index, that every rank sees with the same values: the
    nodes of a contact surface, whose correction every rank computes alike.

    Args:
        solid: The :class:`~dolfinx_sph.fe.ExplicitSolid`.
        local: Local node indices (owned or ghost) on this rank; the set is their union
            over the ranks.

    Attributes:
        gid: (N,) sorted global indices of the set's nodes.
        local: (N,) each node's local index on this rank, -1 where the rank has no copy.
        owned: (N,) bool: this rank owns the node (exactly one rank does).
    """

    def __init__(self, solid, local):
        self.comm = solid.comm
        self._node_gid = solid.V.dofmap.index_map.local_to_global(
            np.arange(solid.num_nodes, dtype=np.int32)).astype(np.int64)
        mine = self._node_gid[np.asarray(local, dtype=np.int64)]
        self.gid = np.unique(np.concatenate(self.comm.allgather(mine)))
        order = np.argsort(self._node_gid)
        pos = np.minimum(np.searchsorted(self._node_gid, self.gid, sorter=order),
                         max(len(order) - 1, 0))
        found = self._node_gid[order[pos]] == self.gid
        self.local = np.where(found, order[pos], -1)
        self.owned = found & (self.local < solid.num_owned_nodes)

    def index(self, local):
        """Positions in the set of the given local nodes of this rank."""
        return np.searchsorted(self.gid, self._node_gid[np.asarray(local, dtype=np.int64)])

    def gather(self, values):
        """(N, ...) values of the set's nodes from their owners (collective).

        Args:
            values: (num_nodes, ...) local nodal array (owned then ghost).
        """
        values = np.asarray(values, dtype=np.float64)
        out = np.zeros((len(self.gid),) + values.shape[1:])
        out[self.owned] = values[self.local[self.owned]]
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, out, op=MPI.SUM)
        return out

    def scatter(self, set_values, values):
        """Write (N, ...) set values into every local copy (owned and ghost) of the nodes."""
        here = self.local >= 0
        values[self.local[here]] = set_values[here]


def _gathered_facets(surface, nodes):
    """Every rank's master facets (rank order, as ``surface.geometry``) in set positions."""
    mine = nodes.index(surface.facet_nodes.ravel()).reshape(surface.facet_nodes.shape)
    return np.ascontiguousarray(np.vstack(surface.comm.allgather(mine)))


class _SlaveContact:
    """Slave points against the tagged master facets of a solid, on any number of ranks.

    Every rank holds the whole master surface and every slave near it, and runs the same
    sweeps on the same data (slaves in global-id order), so all ranks reach the same result
    and write it back into their own copies.
    """

    #: Split quadrilateral facets along both diagonals (:data:`FACET_ENVELOPE`).
    envelope = False

    def __init__(self, solid, facet_tags, master_tags, slave_nodes=(), *, friction=0.0):
        self.friction = coulomb_coefficient(friction)
        self.solid = solid
        self.surface = CouplingSurface(solid, facet_tags, master_tags)
        slave_nodes = np.asarray(slave_nodes, dtype=np.int64)
        self.nodes = ContactNodes(solid, np.concatenate([self.surface.facet_nodes.ravel(),
                                                         slave_nodes]))
        facets = _gathered_facets(self.surface, self.nodes)
        split = FACET_SIMPLICES[facets.shape[1]]
        if self.envelope:
            split = FACET_ENVELOPE.get(facets.shape[1], split)
        self._simplices = np.ascontiguousarray(facets[:, split].reshape(-1, split.shape[1]))
        self._simplex_facet = np.repeat(np.arange(len(facets)), len(split))
        self._mass = self.nodes.gather(solid.mass)
        #: positions in the node set of the slave nodes of all ranks (sorted)
        self._slave_index = np.unique(np.concatenate(
            solid.comm.allgather(self.nodes.index(slave_nodes))))
        self.diagnostics = {}

    def _slaves(self, xm, vm, centre, reach, normal, radius):
        """Slave points for one sweep, given the set's nodal x and v, the master facets'
        centres, the distance from them within which a slave may be behind one, their
        outward normals and radii.

        Returns:
            (x, v, m, slave indices, own master node per slave or -1, write_back), where
            ``write_back(x, v)`` returns the swept slaves to their owners.
        """
        raise NotImplementedError

    def _sweep(self, dt, apply):
        """One sweep (collective): (count, normal impulse, tangential impulse), the same
        on every rank."""
        solid = self.solid
        centre, size, radius, normal = self.surface.geometry(solid.x)
        xm, vm = self.nodes.gather(solid.x), self.nodes.gather(solid.v)
        # behind a facet by less than its size, over it within the edge slack
        reach = radius + (1.0 + EDGE_TOL) * size
        xs, vs, ms, slaves, own, write_back = self._slaves(xm, vm, centre, reach, normal,
                                                           radius)
        count, impulse, tangential = push_back(
            xs, vs, ms, slaves, own, xm, vm, self._mass, self._simplices,
            self._simplex_facet, normal, size, dt, apply, self.friction)
        if apply and count:
            self.nodes.scatter(xm, solid.x)
            self.nodes.scatter(vm, solid.v)
            write_back(xs, vs)
        return count, impulse, tangential

    def penetrations(self):
        """Number of slave points behind a master facet (within one facet size)."""
        return self._sweep(1.0, False)[0]

    def correct(self, dt):
        """Push the penetrated slaves back onto the master facets (after the drift of a
        step dt).

        Diagnostics: ``penetrations`` (count before the correction), ``sweeps``,
        ``remaining`` (count after it, 0 unless MAX_SWEEPS ran out), ``impulse`` (sum
        of the normal impulses, N s) and ``friction_impulse`` (sum of the tangential
        ones).
        """
        before, impulse, friction_impulse, sweeps = None, 0.0, 0.0, 0
        count = 1
        while count and sweeps < MAX_SWEEPS:
            count, j, jt = self._sweep(dt, True)
            before = count if before is None else before
            impulse += j
            friction_impulse += jt
            sweeps += 1
        remaining = self.penetrations() if count else 0
        if remaining and self.solid.comm.rank == 0:
            logger.warning("%d slaves still behind master facets after %d sweeps at t = %.4e s",
                           remaining, sweeps, self.solid.t)
        self.diagnostics = {"penetrations": before, "sweeps": sweeps, "remaining": remaining,
                            "impulse": impulse, "friction_impulse": friction_impulse}


class MasterSlaveCoupling(_SlaveContact):
    """Baseline FE-SPH coupling: SPH particles as slaves against the tagged facets.

    No force passes between particles and mesh; a particle found behind a tagged facet
    after the drift is pushed back onto it by a normal impulse, the opposite impulse going
    to the facet's nodes (momentum exact; with ``friction``, Coulomb's tangential impulse
    besides, :func:`push_back`). Under MPI the particles near the surface are gathered on
    every rank each sweep (:class:`_SlaveContact`).

    Args:
        solid: The :class:`~dolfinx_sph.fe.ExplicitSolid`.
        particles: The :class:`~dolfinx_sph.sph.SPHSolver`, or a
            :class:`~dolfinx_sph.parallel.DistributedSPH` on the solid's communicator.
        facet_tags: Facet meshtags of the solid's mesh.
        tags: Tag or tags of the exterior facets the particles may hit.
        friction: Coulomb coefficient mu >= 0 of the contact (0: frictionless).

    Raises:
        ValueError: a tag marks no facet, tagged facets are interior ones, the solid
            is distributed and the particles are not, or friction is negative or not
            finite.
    """

    envelope = True

    def __init__(self, solid, particles, facet_tags, tags, *, friction=0.0):
        if solid.comm.size > 1 and getattr(particles, "comm", None) is None:
            raise ValueError("the solid is distributed over "
                             f"{solid.comm.size} ranks but the particles are not: wrap "
                             "them in dolfinx_sph.parallel.DistributedSPH on the "
                             "solid's communicator")
        super().__init__(solid, facet_tags, tags, friction=friction)
        self.particles = particles
        self._solver = getattr(particles, "solver", particles)

    def _near(self, ps, centre, reach, normal, radius):
        """The owned particles that may be behind a facet: within reach of its centre (a
        charge inside a shell lies wholly inside the surface's box: only a layer is
        gathered) and less than its radius in front of its centre's plane (a warped facet
        leaves that plane by less), not the body above a large far-field facet."""
        rows, points = reach_pairs(centre, reach, ps.x[:ps.n_owned])
        height = np.einsum("ij,ij->i", ps.x[points] - centre[rows], normal[rows])
        return np.unique(points[height < radius[rows]])

    def _slaves(self, xm, vm, centre, reach, normal, radius):
        ps = self._solver.ps
        comm = self.solid.comm
        near = self._near(ps, centre, reach, normal, radius)
        dim = ps.dim
        packed = np.hstack([ps.gid[near, None].astype(np.float64), ps.x[near], ps.v[near],
                            ps.m[near, None]])
        pieces = comm.allgather(packed) if comm.size > 1 else [packed]
        every = np.vstack(pieces)
        order = np.argsort(every[:, 0], kind="stable")
        every = every[order]
        xs = np.ascontiguousarray(every[:, 1:1 + dim])
        vs = np.ascontiguousarray(every[:, 1 + dim:1 + 2 * dim])
        ms = np.ascontiguousarray(every[:, 1 + 2 * dim])
        # this rank's rows of the gathered, sorted set
        start = sum(len(piece) for piece in pieces[:comm.rank])
        rows = np.empty(len(order), dtype=np.int64)
        rows[order] = np.arange(len(order))
        mine = rows[start:start + len(near)]

        def write_back(x, v):
            ps.x[near] = x[mine]
            ps.v[near] = v[mine]
            layer = getattr(self.particles, "layer", None)
            if layer is not None:
                layer.update_ghosts(["x", "v"])  # the ghosts of the moved particles

        count = len(every)
        return (xs, vs, ms, np.arange(count, dtype=np.int64), np.full(count, -1, np.int64),
                write_back)


class FacetContact(_SlaveContact):
    """Node-to-facet contact between two tagged surfaces of one mesh, frictionless by
    default.

    The nodes of the slave facets are the slaves; the master facets may belong to the same
    body or to another body of the same mesh (``Simulation`` drives one solid). For a
    symmetric contact pass a second instance with the roles swapped.

    Args:
        solid: The :class:`~dolfinx_sph.fe.ExplicitSolid`.
        facet_tags: Facet meshtags of the solid's mesh.
        slave_tags: Tag or tags of the facets whose nodes are the slaves.
        master_tags: Tag or tags of the exterior facets they must not cross.
        friction: Coulomb coefficient mu >= 0 (:func:`push_back`; 0: frictionless).

    Raises:
        ValueError: a tag marks no facet, tagged master facets are interior ones, or
            friction is negative or not finite.
    """

    def __init__(self, solid, facet_tags, slave_tags, master_tags, *, friction=0.0):
        super().__init__(solid, facet_tags, master_tags,
                         slave_nodes=solid.facet_nodes(facet_tags, slave_tags),
                         friction=friction)

    def _slaves(self, xm, vm, centre, reach, normal, radius):
        # the slaves are nodes of the set: one array, the node itself is never its master
        index = self._slave_index
        return xm, vm, self._mass, index, index, lambda x, v: None


#: Penalty stiffness of :class:`PenaltyFacetContact` per slave node, as k = scale m / dt^2
#: (m the node's mass, dt the solid's stable step before the CFL factor): the contact
#: spring's own step limit is then 2 / sqrt(scale) dt, far above dt. 0.1 is the usual
#: penalty scale of explicit codes (LS-DYNA's SLSFAC default).
DEFAULT_PENALTY = 0.1


@njit(cache=True)
def penalty_forces(x, v, mass, slaves, k, simplices, simplex_facet, outward, depth,
                   friction, dt, f):
    """Add the penalty contact forces into f: slave i behind simplex j (as in
    :func:`push_back`) gets k_i |g| n, the simplex's nodes -N_a k_i |g| n.

    With ``friction`` mu > 0, Coulomb's force against the relative tangential velocity
    u_t of the slave and its facet point, F_t = min(mu k_i |g|, |u_t| / (w dt)) (w as in
    :func:`push_back`, from the nodal masses ``mass``), applied as the normal force: over
    a kick no longer than dt it stops the sliding at most, never reverses it.

    Returns:
        (number of penetrated slaves, elastic energy sum k g^2 / 2, sum of F_t).
    """
    dim = x.shape[1]
    nsv = simplices.shape[1]
    weights = np.empty(nsv)
    best_w = np.empty(nsv)
    normal = np.empty(dim)
    rel = np.empty(dim)
    count = 0
    energy = 0.0
    total_t = 0.0
    lo, hi = _grown_boxes(x, simplices, simplex_facet, depth)
    for m in range(slaves.shape[0]):
        i = slaves[m]
        best, best_gap = _deepest(x[i], i, x, simplices, simplex_facet, outward, depth, 0.0,
                                  lo, hi, weights, best_w, normal)
        if best < 0:
            continue
        count += 1
        nodes = simplices[best]
        _facet_normal(x, nodes, outward[simplex_facet[best]], normal)
        push = -k[m] * best_gap
        energy += 0.5 * k[m] * best_gap * best_gap
        rel[:] = 0.0
        if friction > 0.0:
            inv_mass, _, slide = _relative_motion(v[i], mass[i], v, mass, nodes, best_w,
                                                  normal, rel)
            total_t += _coulomb(rel, slide, friction * push, slide / (inv_mass * dt))
        for d in range(dim):
            force = push * normal[d] + rel[d]
            f[i, d] += force
            for q in range(nsv):
                f[nodes[q], d] -= best_w[q] * force
    return count, energy, total_t


class PenaltyFacetContact:
    """Elastic node-to-facet contact between two tagged surfaces of one mesh, frictionless
    by default: a penetrated slave node and the master facet are pushed apart by a linear
    spring on the gap, with no damping (the slip line of an elastic contact).

    The forces go into the solid's external force before the kick
    (``Simulation`` calls :meth:`add_forces`), so the spring's energy is accounted as
    external work; momentum is conserved to round-off. Unlike :class:`FacetContact`, the
    contact gives back the energy it stores: an elastic impact rebounds.

    Args:
        solid: The :class:`~dolfinx_sph.fe.ExplicitSolid`.
        facet_tags: Facet meshtags of the solid's mesh.
        slave_tags: Tag or tags of the facets whose nodes are the slaves.
        master_tags: Tag or tags of the exterior facets they must not cross.
        scale: Penalty scale: k = scale m / dt^2 per slave node (:data:`DEFAULT_PENALTY`).
        friction: Coulomb coefficient mu >= 0 (:func:`penalty_forces`; 0: frictionless).
            Its force is external work in the energy account, as the spring's.

    Raises:
        ValueError: a tag marks no facet, tagged master facets are interior ones, scale
            is not in (0, 1], or friction is negative or not finite.
    """

    def __init__(self, solid, facet_tags, slave_tags, master_tags, *, scale=DEFAULT_PENALTY,
                 friction=0.0):
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"scale = {scale}: the penalty scale must be in (0, 1] "
                             f"(default {DEFAULT_PENALTY})")
        self._geometry = FacetContact(solid, facet_tags, slave_tags, master_tags,
                                      friction=friction)
        self.friction = self._geometry.friction
        self.solid = solid
        self.surface = self._geometry.surface
        # the solid's stable step: the spring's stiffness, and the friction's time scale
        # (a kick of the CFL-scaled step never reverses a sliding)
        self._dt = solid.stable_time_step()
        g = self._geometry
        self.stiffness = scale * g._mass[g._slave_index] / self._dt ** 2
        self.diagnostics = {}

    def add_forces(self):
        """Add this step's contact forces to the solid's external force (collective)."""
        g = self._geometry
        solid = self.solid
        _, size, _, normal = self.surface.geometry(solid.x)
        x = g.nodes.gather(solid.x)
        v = g.nodes.gather(solid.v) if self.friction > 0.0 else x
        f = np.zeros_like(x)
        count, energy, friction_force = penalty_forces(
            x, v, g._mass, g._slave_index, self.stiffness, g._simplices, g._simplex_facet,
            normal, size, self.friction, self._dt, f)
        # each node's force once, on its owner: the kick sums ghost entries into owners
        owned = g.nodes.owned
        solid.external_force()[g.nodes.local[owned]] += f[owned]
        self.diagnostics = {"penetrations": count, "spring_energy": energy,
                            "friction_force": friction_force}

    def penetrations(self):
        """Number of slave nodes behind a master facet (within one facet size)."""
        return self._geometry.penetrations()
