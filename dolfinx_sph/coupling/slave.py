"""Master-slave contact: slave points that crossed tagged master facets are pushed back.

Each step, after the drift (``Simulation`` calls :meth:`correct`), every slave point (an SPH
particle, or a node of the slave facets of the solid) found behind a master facet, inside
the body, is moved back onto the facet by a normal impulse J that is applied as -J to the
facet's nodes with the facet shape functions: momentum is conserved to round-off and the
contact is frictionless (docs/coupling.md, "Master-slave contact").
"""

import logging
import math

import numpy as np
from numba import njit

from dolfinx_sph.coupling.surface import CouplingSurface

logger = logging.getLogger(__name__)

#: Gap below which a slave counts as penetrated, in facet lengths (round-off margin).
GAP_TOL = 1e-12
#: Largest number of correction sweeps per step (a sweep moves facet nodes, which can push
#: a neighbouring slave behind a facet; the sweeps stop when none is left).
MAX_SWEEPS = 20


@njit(cache=True)
def push_back(xs, vs, ms, slaves, own, xm, vm, mm, facet_nodes, outward, depth, dt, apply):
    """One sweep over the slaves against 2-D master facets (segments).

    Slave k is point ``slaves[k]`` of (xs, vs, ms); a facet holding node ``own[k]`` of the
    master arrays is skipped (-1: none). The slave is behind facet f when its projection
    falls on the segment and its gap g along the outward normal lies in (-depth[f],
    -GAP_TOL L_f); the facet with the largest such gap is taken. With ``apply``, the
    normal impulse J = -g / (dt (1/m_s + sum_a N_a^2 / M_a)) closes the gap: the slave gets
    dv = J n / m_s, facet node a gets -N_a J n / M_a, and both move by dt dv. The slave and
    master arrays may be the same (FE-FE contact on one mesh).

    Returns:
        (number of penetrated slaves, sum of J over them).
    """
    count = 0
    total = 0.0
    for k in range(slaves.shape[0]):
        i = slaves[k]
        best = -1
        best_gap = -np.inf
        best_s = 0.0
        bnx = 0.0
        bny = 0.0
        for f in range(facet_nodes.shape[0]):
            a = facet_nodes[f, 0]
            b = facet_nodes[f, 1]
            if own[k] == a or own[k] == b:
                continue
            tx = xm[b, 0] - xm[a, 0]
            ty = xm[b, 1] - xm[a, 1]
            length = math.sqrt(tx * tx + ty * ty)
            rx = xs[i, 0] - xm[a, 0]
            ry = xs[i, 1] - xm[a, 1]
            s = (rx * tx + ry * ty) / (length * length)
            if s < 0.0 or s > 1.0:
                continue
            nx = -ty / length
            ny = tx / length
            if nx * outward[f, 0] + ny * outward[f, 1] < 0.0:
                nx, ny = -nx, -ny
            gap = rx * nx + ry * ny
            if -depth[f] < gap < -GAP_TOL * length and gap > best_gap:
                best, best_gap, best_s, bnx, bny = f, gap, s, nx, ny
        if best < 0:
            continue
        count += 1
        if not apply:
            continue
        a = facet_nodes[best, 0]
        b = facet_nodes[best, 1]
        na = 1.0 - best_s
        nb = best_s
        impulse = -best_gap / (dt * (1.0 / ms[i] + na * na / mm[a] + nb * nb / mm[b]))
        total += impulse
        for d in range(2):
            n_d = bnx if d == 0 else bny
            dv = impulse * n_d / ms[i]
            vs[i, d] += dv
            xs[i, d] += dt * dv
            dv = impulse * n_d * na / mm[a]
            vm[a, d] -= dv
            xm[a, d] -= dt * dv
            dv = impulse * n_d * nb / mm[b]
            vm[b, d] -= dv
            xm[b, d] -= dt * dv
    return count, total


class _SlaveContact:
    """Slave points of given arrays against the tagged master facets of a solid."""

    def __init__(self, solid, facet_tags, master_tags):
        if solid.comm.size > 1:
            raise NotImplementedError("master-slave contact runs on one rank only so far: run "
                                      "contact scenes serially")
        if solid.gdim != 2:
            raise NotImplementedError(f"master-slave contact is written for 2-D meshes, got a "
                                      f"{solid.gdim}-D mesh: use a 2-D mesh")
        self.solid = solid
        self.surface = CouplingSurface(solid, facet_tags, master_tags)
        self.diagnostics = {}

    def _slaves(self):
        """(x, v, m, slave indices, own master node per slave) of the slave points."""
        raise NotImplementedError

    def _sweep(self, dt, apply):
        solid = self.solid
        x, v, m, slaves, own = self._slaves()
        _, size, _, normal = self.surface.geometry(solid.x)
        return push_back(x, v, m, slaves, own, solid.x, solid.v, solid.mass,
                         self.surface.facet_nodes, normal, size, dt, apply)

    def penetrations(self):
        """Number of slave points behind a master facet (within one facet length)."""
        return self._sweep(1.0, False)[0]

    def correct(self, dt):
        """Push the penetrated slaves back onto the master facets (after the drift).

        Diagnostics: ``penetrations`` (count before the correction), ``sweeps``,
        ``remaining`` (count after it, 0 unless MAX_SWEEPS ran out) and ``impulse`` (sum
        of the normal impulses, N s).
        """
        before, impulse, sweeps = None, 0.0, 0
        count = 1
        while count and sweeps < MAX_SWEEPS:
            count, j = self._sweep(dt, True)
            before = count if before is None else before
            impulse += j
            sweeps += 1
        remaining = self.penetrations() if count else 0
        if remaining:
            logger.warning("%d slaves still behind master facets after %d sweeps at t = %.4e s",
                           remaining, sweeps, self.solid.t)
        self.diagnostics = {"penetrations": before, "sweeps": sweeps, "remaining": remaining,
                            "impulse": impulse}


class MasterSlaveCoupling(_SlaveContact):
    """Baseline FE-SPH coupling: SPH particles as slaves against the tagged facets.

    No force passes between particles and mesh; a particle found behind a tagged facet
    after the drift is pushed back onto it by a normal impulse, the opposite impulse going
    to the facet's nodes (frictionless, momentum exact).

    Args:
        solid: The :class:`~dolfinx_sph.fe.ExplicitSolid` (2-D, serial).
        particles: The :class:`~dolfinx_sph.sph.SPHSolver`.
        facet_tags: Facet meshtags of the solid's mesh.
        tags: Tag or tags of the exterior facets the particles may hit.

    Raises:
        ValueError: a tag marks no facet, or tagged facets are interior ones.
        NotImplementedError: under MPI or on a 3-D mesh.
    """

    def __init__(self, solid, particles, facet_tags, tags):
        super().__init__(solid, facet_tags, tags)
        self.particles = particles
        self._solver = getattr(particles, "solver", particles)

    def _slaves(self):
        ps = self._solver.ps
        n = ps.n_owned
        return (ps.x, ps.v, ps.m, np.arange(n, dtype=np.int64),
                np.full(n, -1, dtype=np.int64))


class FacetContact(_SlaveContact):
    """Frictionless node-to-facet contact between two tagged surfaces of one mesh.

    The nodes of the slave facets are the slaves; the master facets may belong to the same
    body or to another body of the same mesh (``Simulation`` drives one solid). For a
    symmetric contact pass a second instance with the roles swapped.

    Args:
        solid: The :class:`~dolfinx_sph.fe.ExplicitSolid` (2-D, serial).
        facet_tags: Facet meshtags of the solid's mesh.
        slave_tags: Tag or tags of the facets whose nodes are the slaves.
        master_tags: Tag or tags of the exterior facets they must not cross.

    Raises:
        ValueError: a tag marks no facet, or tagged master facets are interior ones.
        NotImplementedError: under MPI or on a 3-D mesh.
    """

    def __init__(self, solid, facet_tags, slave_tags, master_tags):
        super().__init__(solid, facet_tags, master_tags)
        self.slave_nodes = np.ascontiguousarray(solid.facet_nodes(facet_tags, slave_tags),
                                                dtype=np.int64)

    def _slaves(self):
        s = self.solid
        return s.x, s.v, s.mass, self.slave_nodes, self.slave_nodes
