"""Mesh-particle matching-degree coupling (and the plain hybrid baseline, eps = 1).

Per step (docs/coupling.md): the active coupling facets and their matching degree eps_n
from the real particles near them; the cells behind them turned into eps^d virtual
particles each; the SPH pass returns the exact reaction on every virtual particle; the
reaction goes back to the cell's nodes with the transpose of the velocity interpolation.
"""

import logging
import math

import numpy as np
from mpi4py import MPI

from dolfinx_sph.coupling import kernels
from dolfinx_sph.coupling.subcells import subcell_table
from dolfinx_sph.coupling.surface import CouplingSurface
from dolfinx_sph.sph import SUPPORT, Sources, cross_pairs

logger = logging.getLogger(__name__)

#: Kernel support in units of h (cubic spline and Wendland C2): the depth of the cells
#: behind an active facet that are turned into virtual particles.
KAPPA = SUPPORT
#: Interface modes.
MODES = ("tied", "contact")
#: Where the reactions on the virtual particles reach the mesh.
TRANSFERS = ("surface", "volume")


def _check_transfer(transfer):
    if transfer not in TRANSFERS:
        raise ValueError(f"transfer = {transfer!r} is not one of {TRANSFERS}: pass "
                         "transfer='surface' (default) or transfer='volume'")


def _check_options(k, beta, mode, friction):
    if not 1.0 <= k <= 2.0:
        raise ValueError(f"k = {k} is outside [1, 2]: pass k in [1, 2] (default 1.5), the "
                         "search radius around each facet in facet sizes")
    if not beta > 0.0:
        raise ValueError(f"beta = {beta} must be > 0 (default 1.0)")
    if mode not in MODES:
        raise ValueError(f"mode = {mode!r} is not one of {MODES}: pass mode='tied' or "
                         "mode='contact'")
    if friction != 0.0:
        raise ValueError(f"friction = {friction}: friction is not implemented; pass "
                         "friction=0.0 (pair shear passes in both modes)")


class MatchingDegreeCoupling:
    """FE-SPH coupling through virtual particles of matching degree on tagged facets.

    Args:
        solid: The :class:`~dolfinx_sph.fe.ExplicitSolid`.
        particles: The :class:`~dolfinx_sph.sph.SPHSolver` (serial) or
            :class:`~dolfinx_sph.parallel.DistributedSPH`.
        facet_tags: Facet meshtags of the solid's mesh.
        tags: Tag or tags of the exterior facets that couple to the particles.
        k: Search radius around each facet centre, in facet sizes, in [1, 2].
        beta: eps_n = max(1, ceil(L_n / (beta h_n))).
        mode: "tied" (tension and shear pass) or "contact" (virtual particles that the
            particles pull towards them are dropped for the step, so the sides separate).
        friction: Must be 0 (not implemented).
        count_penetrations: Count real particles inside FE cells every step (diagnostic).
        transfer: "surface" (default): each virtual particle's reaction reaches the mesh at
            its projection on the nearest active coupling facet (facet shape functions),
            so a uniform stress is an equilibrium of the coupled FE nodes; "volume": at the
            virtual particle itself (N^T f, exactly the power of the virtual particles,
            but the force is spread over a kernel depth of the FE: reflections of 5-15 %,
            docs/coupling.md).

    Raises:
        ValueError: on bad options or tags, or when particles start inside FE cells.
    """

    #: eps forced on every active facet (None: the matching degree).
    fixed_eps = None
    #: Where the reactions reach the mesh: "surface" (transfer points on the facets) or
    #: "volume" (N^T at the virtual particles).
    transfer = "surface"

    def __init__(self, solid, particles, facet_tags, tags, *, k=1.5, beta=1.0, mode="tied",
                 friction=0.0, count_penetrations=False, transfer=None):
        _check_options(k, beta, mode, friction)
        if transfer is not None:
            _check_transfer(transfer)
            self.transfer = transfer
        self.solid = solid
        self.particles = particles
        self._solver = getattr(particles, "solver", particles)
        self.k, self.beta, self.mode = float(k), float(beta), mode
        self.count_penetrations = bool(count_penetrations)
        self.comm = solid.comm
        if self.comm.size > 1:
            raise NotImplementedError("the FE-SPH coupling runs on one rank only so far (the "
                                      "virtual-particle exchange is not written): run coupled "
                                      "scenes serially")
        self.surface = CouplingSurface(solid, facet_tags, tags)
        self.dim = solid.gdim
        if self._solver.ps.dim != self.dim:
            raise ValueError(f"particles are {self._solver.ps.dim}-D and the mesh "
                             f"{self.dim}-D: use particles of the mesh's dimension")
        self._simplices = kernels.CELL_SIMPLICES[solid.cell_name]
        self._groups = []
        self._vp_cell = np.zeros(0, dtype=np.int64)
        self._vp_v = np.zeros((0, self.dim))
        self._sources = None
        self._f_nodes = np.zeros_like(solid.x)
        self.diagnostics = {}
        inside = self.penetrations()
        if inside:
            raise ValueError(f"{inside} particles start inside FE cells: generate the "
                             "particles outside the mesh (or move the mesh)")

    # -- the matching degree --------------------------------------------------------------
    def facet_degrees(self):
        """eps_n (0: inactive) and mean h of the particles near each coupling facet.

        Returns:
            (eps (F,) int64, h_mean (F,), centre, size, radius, normal), F facets of all ranks.
        """
        centre, size, radius, normal = self.surface.geometry(self.solid.x)
        ps = self._solver.ps
        xp, hp = ps.x[:ps.n_owned], ps.h[:ps.n_owned]
        # k L_n alone misses every particle when facets are much smaller than the particle
        # spacing (k L_n < dx / 2 at L/dx = 0.25): the radius is at least k h_max
        h_max = float(hp.max(initial=0.0))
        if self.comm.size > 1:
            h_max = self.comm.allreduce(h_max, op=MPI.MAX)
        reach = self.k * np.maximum(size, h_max)
        count, hsum = np.zeros(len(size)), np.zeros(len(size))
        if len(size) and len(xp):
            lo = (centre - reach[:, None]).min(axis=0)
            hi = (centre + reach[:, None]).max(axis=0)
            near = np.flatnonzero(np.all((xp > lo) & (xp < hi), axis=1))
            # cross_pairs' criterion r < SUPPORT (h_q + h_s) / 2 with h_s = 0 is r < reach
            off, ind = cross_pairs(centre, 2.0 * reach / SUPPORT, xp[near], np.zeros(len(near)))
            rows = np.repeat(np.arange(len(size)), np.diff(off))
            count = np.bincount(rows, minlength=len(size)).astype(np.float64)
            hsum = np.bincount(rows, weights=hp[near][ind], minlength=len(size))
        if self.comm.size > 1:
            both = np.concatenate([count, hsum])
            self.comm.Allreduce(MPI.IN_PLACE, both, op=MPI.SUM)
            count, hsum = both[:len(size)], both[len(size):]
        active = count > 0
        h_mean = np.where(active, hsum / np.where(active, count, 1.0), 0.0)
        eps = np.zeros(len(size), dtype=np.int64)
        if self.fixed_eps is not None:
            eps[active] = self.fixed_eps
        else:
            ratio = size[active] / (self.beta * h_mean[active])
            eps[active] = np.maximum(1, np.ceil(ratio - 1e-9)).astype(np.int64)
        return eps, h_mean, centre, size, radius, normal

    # -- virtual particles ----------------------------------------------------------------
    def make_sources(self):
        """Virtual particles from the current FE state (x_n, v_{n-1/2}, stress at n).

        Returns:
            :class:`~dolfinx_sph.sph.Sources`, or None when no facet is active.
        """
        solid = self.solid
        eps, h_mean, centre, size, radius, normal = self.facet_degrees()
        active = np.flatnonzero(eps > 0)
        self._groups = []
        self._sources = None
        self._active = active
        self._facet_eps = eps
        if len(active) == 0:
            self._vp_cell = np.zeros(0, dtype=np.int64)
            self._vp_v = np.zeros((0, self.dim))
            return None
        depth = KAPPA * h_mean[active]
        reach = radius[active] + depth
        lo = (centre[active] - reach[:, None]).min(axis=0)
        hi = (centre[active] + reach[:, None]).max(axis=0)
        xc = solid.x[solid.cells]
        candidates = np.flatnonzero(np.all((xc.max(axis=1) > lo) & (xc.min(axis=1) < hi), axis=1))
        cell_eps = np.zeros(len(candidates), dtype=np.int64)
        kernels.reached_cells(solid.x, solid.cells, candidates, centre[active], radius[active],
                              depth, eps[active], cell_eps)
        levels = np.unique(cell_eps[cell_eps > 0])
        counts = [np.count_nonzero(cell_eps == e) * int(e) ** self.dim for e in levels]
        n = int(sum(counts))
        x, v, weight = np.empty((n, self.dim)), np.empty((n, self.dim)), np.empty(n)
        cells, start = [], 0
        for e, count in zip(levels, counts):
            selected = np.ascontiguousarray(candidates[cell_eps == e])
            N, dN = subcell_table(solid.cell_name, int(e))
            kernels.virtual_kinematics(solid.x, solid.v, solid.cells, selected, N, dN,
                                       self.surface.simplex, x, v, weight, start)
            self._groups.append((selected, N, dN, start))
            cells.append(np.repeat(selected, N.shape[0]))
            start += count
        cell = np.concatenate(cells)
        self._vp_cell = cell
        self._vp_v = v
        st = solid.state
        # the smoothing length of the real particles near the nearest active facet: a
        # real particle whose neighbours on the two sides of the interface have different
        # h loses the zeroth-order consistency of its kernel sum (a net force in a uniform
        # stress; measured R = 0.076 at L/dx = 0.5 with h = eta x sub-cell size)
        nearest = np.empty(n, dtype=np.int64)
        kernels.nearest_centre(x, np.ascontiguousarray(centre[active]), nearest)
        h = h_mean[active][nearest]
        self._sources = Sources(x, v, solid.cell_mass[cell] * weight, st.rho[cell], h,
                                st.c[cell], st.p[cell] + solid.q[cell], st.S[cell])
        return self._sources

    def kinematic_sources(self):
        """The step's virtual particles moved with the mesh: x_{n+1}, v_{n+1/2}.

        The particles' density rate and velocity gradient read these (same particles,
        same masses, positions and velocities interpolated from the updated nodes).
        """
        if self._sources is None:
            return None
        s = self._sources
        x, v = np.empty_like(s.x), np.empty_like(s.v)
        no_weight = np.zeros(0)
        solid = self.solid
        for selected, N, dN, start in self._groups:
            kernels.virtual_kinematics(solid.x, solid.v, solid.cells, selected, N, dN,
                                       self.surface.simplex, x, v, no_weight, start)
        return Sources(x, v, s.m, s.rho, s.h, s.c, s.p, s.S)

    def tensile(self, force):
        """Virtual particles that the particles pull towards them (contact mode drops them).

        Args:
            force: (n_virtual, dim) reaction on each virtual particle.

        Returns:
            Boolean mask, or None in tied mode.
        """
        if self.mode != "contact" or self._sources is None:
            return None
        return _pulled_out(self._sources.x, force, self.solid, self)

    def keep_only(self, mask):
        """Drop the virtual particles outside mask for this step; returns the new Sources."""
        groups = []
        for selected, N, dN, start in self._groups:
            ns = N.shape[0]
            rows = np.arange(start, start + len(selected) * ns).reshape(len(selected), ns)
            whole = mask[rows].all(axis=1)
            groups.append((selected[whole], N, dN, rows[whole].ravel()))
        # cells are kept or dropped whole so that the groups stay blocks of whole cells
        keep = np.concatenate([g[3] for g in groups])
        starts = np.cumsum([0] + [len(g[3]) for g in groups])[:-1]
        self._groups = [(sel, N, dN, int(st)) for (sel, N, dN, _), st in zip(groups, starts)]
        s = self._sources
        self._vp_cell, self._vp_v = self._vp_cell[keep], self._vp_v[keep]
        self._sources = Sources(s.x[keep], s.v[keep], s.m[keep], s.rho[keep], s.h[keep],
                                s.c[keep], s.p[keep], s.S[keep])
        return self._sources

    # -- force back to the mesh -----------------------------------------------------------
    def return_forces(self, force):
        """f_nodes = N^T f_vp into the solid's external force, and the step's diagnostics.

        Args:
            force: (n_virtual, dim) reaction on each virtual particle (None: none made).
        """
        solid = self.solid
        f_nodes = self._f_nodes
        f_nodes[:] = 0.0
        n = len(self._vp_cell)
        if n:
            power = np.einsum("id,id->i", force, self._vp_v)
            if self.transfer == "surface":
                weight, node = self._transfer_points()
                np.add.at(f_nodes, node.ravel(),
                          (weight[:, :, None] * force[:, None, :]).reshape(-1, self.dim))
                v_transfer = np.einsum("ia,iad->id", weight, solid.v[node])
                power_transfer = np.einsum("id,id->i", force, v_transfer)
            else:
                for selected, N, _, start in self._groups:
                    kernels.spread_forces(solid.cells, selected, N, force, start, f_nodes)
                power_transfer = power
            solid.external_force()[:] += f_nodes
            local = np.array([power.sum(), np.abs(power).sum(), np.sum(f_nodes * solid.v),
                              power_transfer.sum(), *force.sum(axis=0), n])
        else:
            local = np.zeros(4 + self.dim + 1)
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, local, op=MPI.SUM)
        eps = self._facet_eps[self._active]
        self.diagnostics = {
            "active_facets": len(self._active),
            "eps_histogram": np.bincount(eps, minlength=2)[1:] if len(eps) else np.zeros(1, int),
            "virtual_particles": int(local[-1]),
            "force": local[4:4 + self.dim].copy(),
            "power_virtual": float(local[0]),
            "power_abs": float(local[1]),
            "power_nodes": float(local[2]),
            "power_transfer": float(local[3]),
        }
        if self.count_penetrations:
            self.diagnostics["penetrations"] = self.penetrations()

    def _transfer_points(self):
        """Facet-node weights and nodes of each virtual particle's transfer point (its
        projection on the nearest active coupling facet)."""
        surface = self.surface
        centre, _, _, _ = surface.geometry(self.solid.x)
        nfv = surface.facet_nodes.shape[1]
        n = len(self._vp_cell)
        weight, node = np.empty((n, nfv)), np.empty((n, nfv), dtype=np.int64)
        kernels.facet_transfer(self._sources.x, self.solid.x, surface.facet_nodes, centre,
                               np.ascontiguousarray(self._active, dtype=np.int64), weight, node)
        return weight, node

    # -- checks ---------------------------------------------------------------------------
    def penetrations(self):
        """Number of real particles (all ranks) strictly inside an FE cell near them."""
        return count_inside(self.solid, self._solver.ps, self._simplices)


def _pulled_out(x, force, solid, coupling):
    """Virtual particles whose reaction points out of the solid (towards the particles)."""
    centre, _, _, normal = coupling.surface.geometry(solid.x)
    if len(centre) == 0:
        return np.zeros(len(x), dtype=bool)
    # the outward normal of the nearest coupling facet
    nearest = np.argmin(((x[:, None, :] - centre[None, :, :]) ** 2).sum(axis=2), axis=1)
    return np.einsum("id,id->i", force, normal[nearest]) > 0.0


def count_inside(solid, ps, simplices):
    """Real (owned) particles inside (or on the boundary of) some owned FE cell, summed
    over ranks (a round-off tolerance keeps points on the cells' inner diagonals inside)."""
    xp = ps.x[:ps.n_owned]
    count = 0
    if len(xp) and solid.num_cells:
        xc = solid.x[solid.cells]
        lo, hi = xc.min(axis=(0, 1)), xc.max(axis=(0, 1))
        near = np.flatnonzero(np.all((xp > lo) & (xp < hi), axis=1))
        if len(near):
            plo, phi = xp[near].min(axis=0), xp[near].max(axis=0)
            cand = np.flatnonzero(np.all((xc.max(axis=1) > plo) & (xc.min(axis=1) < phi), axis=1))
            inside = np.zeros(len(near), dtype=np.bool_)
            kernels.points_inside_cells(np.ascontiguousarray(xp[near]), solid.x, solid.cells,
                                        cand, simplices, -1e-12, inside)
            count = int(inside.sum())
    # a particle lies in one rank's cells only (owned cells partition the mesh), but ranks
    # hold different particles: the sum over ranks counts each particle once
    return solid.comm.allreduce(count, op=MPI.SUM)


class PlainHybridCoupling(MatchingDegreeCoupling):
    """Baseline: the hybrid coupling with eps fixed to 1 (one virtual particle per cell).

    Same arguments as :class:`MatchingDegreeCoupling` (beta is not used).
    """

    fixed_eps = 1
