"""Mesh-particle matching-degree coupling (and the plain hybrid baseline, eps = 1).

Per step (docs/coupling.md): the active coupling facets and their matching degree eps_n
from the real particles near them; the cells behind them turned into eps^d virtual
particles each; the SPH pass returns the exact reaction on every virtual particle; the
reaction goes back to the cell's nodes with the transpose of the velocity interpolation.

Under MPI (docs/coupling.md, "Parallel"): the facet degrees are reduced over the ranks; the
rank that owns a cell makes its virtual particles and sends a copy to every rank whose owned
particles' bounding box lies within one pair support; the reactions on the copies come back
to it, summed, and go to the nodes (the solid's reverse scatter adds the ghost-node parts).
"""

import logging

import numpy as np
from mpi4py import MPI

from dolfinx_sph.coupling import kernels
from dolfinx_sph.coupling.slave import MasterSlaveCoupling
from dolfinx_sph.coupling.subcells import linear_weights, subcell_table
from dolfinx_sph.coupling.surface import CouplingSurface, reach_lists
from dolfinx_sph.parallel.exchange import forward, return_to_owner, route_from_csr
from dolfinx_sph.parallel.ghosts import send_to_boxes
from dolfinx_sph.sph import SUPPORT, Sources, cross_pairs
from dolfinx_sph.sph.solver import coulomb_coefficient

logger = logging.getLogger(__name__)

#: Kernel support in units of h (cubic spline and Wendland C2): the depth of the cells
#: behind an active facet that are turned into virtual particles.
KAPPA = SUPPORT
#: Interface modes.
MODES = ("tied", "contact")
#: Contact mode: a facet is touched by a particle whose height above the facet's plane is
#: below this fraction of its reference spacing (m / rho0)^(1/d) and which lies over the
#: facet (within the facet's radius plus half that spacing): half, the particle's volume
#: reaches the facet, plus 2 % of that half (1 % of the spacing), so that a body touching
#: the surface at the start stays in contact through the round-off and the small rebounds
#: of a passing wave (with 1e-6 a pulse through a flat contact reflected 5 %,
#: docs/coupling.md).
CONTACT_REACH = 0.5 * (1.0 + 0.02)
#: Where the reactions on the virtual particles reach the mesh.
TRANSFERS = ("surface", "volume", "foot")
#: The density a virtual particle carries: its cell's, or that of the real particles
#: around it (mass = that density x the sub-cell volume).
VIRTUAL_DENSITIES = ("cell", "particles")
#: The stress a virtual particle carries: its cell's (the published method, default), or
#: the kernel-weighted mean of the real particles' around it (docs/coupling.md, "Hertz
#: impact").
VIRTUAL_STRESSES = ("cell", "particles")
#: virtual_stress="particles": on a cell that has just become active the particles' stress
#: takes over from the cell's as w = 1 - exp(-age / tau), tau = this many wave transits of
#: the cell (L / c). At the first contact of a fast impact the cell's nodes have not moved
#: yet, and the particles' stress on their virtual particles would push them off a rigid
#: wall (the 500 m/s seed impact chattered; docs/coupling.md, "Choices").
BLEND_TRANSITS = 3.0
#: The fields of a virtual particle that travel to other ranks.
_SOURCE_FIELDS = ("x", "v", "m", "rho", "h", "c", "p", "S")


def _check_transfer(transfer):
    if transfer not in TRANSFERS:
        raise ValueError(f"transfer = {transfer!r} is not one of {TRANSFERS}: pass "
                         "transfer='surface', 'volume', 'foot' or None (the default: "
                         "'surface' with the cells' virtual stress, 'volume' with the "
                         "particles')")


def _check_options(k, beta, mode, friction):
    if not 1.0 <= k <= 2.0:
        raise ValueError(f"k = {k} is outside [1, 2]: pass k in [1, 2] (default 1.5), the "
                         "search radius around each facet in facet sizes")
    if not beta > 0.0:
        raise ValueError(f"beta = {beta} must be > 0 (default 1.0)")
    if mode not in MODES:
        raise ValueError(f"mode = {mode!r} is not one of {MODES}: pass mode='tied' or "
                         "mode='contact'")
    if coulomb_coefficient(friction, allow_none=True) is not None and mode != "contact":
        raise ValueError(f"friction = {friction!r} with mode = {mode!r}: a tied interface "
                         "does not slide; pass mode='contact' or leave friction=None")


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
        mode: "tied" (tension and shear pass) or "contact": only the facets that a
            particle touches make virtual particles (:data:`CONTACT_REACH`), and those
            that the particles pull towards them are dropped for the step, so the sides
            separate.
        friction: None (default): the shear of the virtual pairs passes whole, as in the
            published method (a contact that sticks as far as the pairs' shear holds);
            mu >= 0, contact mode only: Coulomb friction, each touching particle's
            tangential force from the virtual particles capped at mu times its normal
            force (0: frictionless; :class:`~dolfinx_sph.sph.Sources`' ``friction``).
        count_penetrations: Count real particles inside FE cells every step (diagnostic).
        push_back: After each drift, put the real particles found inside FE cells back onto
            the coupling facets they crossed, with the momentum-conserving normal impulse of
            :class:`~dolfinx_sph.coupling.MasterSlaveCoupling` (its push-back, for those
            particles only; with ``friction``, its Coulomb impulse too). A safety net where the
            pair forces cannot keep a particle out: a face folded into a sharp corner (the
            crater lip of the seed impact, docs/impact_sphere.md). Costs one point-in-cell test
            of the particles over the mesh per step.
        transfer: "surface": each virtual particle's reaction reaches the mesh at its
            projection on the nearest active coupling facet (facet shape functions), so a
            uniform stress is an equilibrium of the coupled FE nodes; "volume": at the
            virtual particle itself (N^T f with the weights that move it, exactly the
            power of the virtual particles). None (default): the transfer that goes with
            the virtual stress, "surface" with the cells' and "volume" with the particles'
            (so "surface" tied, "volume" in contact mode). With the cells' stress the
            volume transfer reflects more (a flat pulse through a touching contact: R 8.5
            against 3.7 %; tied: 5-15 %); with the particles' it reflects less (R 3.6
            against 5.1 %; tied 1.4 against 2.9 %), and the surface transfer puts a contact
            patch's uneven sub-cell loads on the face nodes alone, which the hexahedra take
            partly in their hourglass modes (Hertz at 12 across, cells twice the spacing:
            t_c / F_max errors 1.9 / 7.5 % against 0.9 / 3.7 %; docs/coupling.md, "Force
            transfer").
            "foot" (contact mode, no friction): each real particle's resultant from its
            virtual particles reaches the mesh at its foot, its projection on the nearest
            active facet, with the linear weights of the cell behind it, and in its pair
            terms all its virtual particles move with the cell there (``Sources.frame``:
            the power stays exact). The block then takes each touching particle's load
            where it touches instead of over the virtual particles of its kernel support,
            which is wider than a small contact patch. Hertz, cells twice the spacing: the
            contact time converges from above (+4.0, +2.1 and -0.8 % at 12, 20 and 28
            across, where the volume transfer's falls from -0.9 to -3.3 %), the peak
            force from below (7.8 % low at 12 across against 3.7 %; docs/coupling.md,
            "Which side is off").
        virtual_density: "cell" (default): a virtual particle carries its cell's density
            and mass; "particles": the kernel-weighted mean density of the real particles
            around it, with mass = that density x its sub-cell volume (needed when the
            particles are much lighter than the solid: gases, detonation products).
        virtual_stress: "cell": a virtual particle carries its cell's stress (the
            published method); "particles": the kernel-weighted mean stress of the real
            particles around it, plus its cell's bulk viscosity, taking over from the
            cell's over :data:`BLEND_TRANSITS` wave transits of a newly active cell. None
            (default): "particles" in contact mode (:attr:`contact_stress`), "cell" tied.
            In contact a cell's one stress is the mean over its depth: under a contact
            patch a few cells wide (a curved body, a crater) a fraction of the contact
            pressure, so the touching particles sink into the virtual layer and the
            pairs' work on the virtual side is not given back (Hertz: a quarter of the
            impact energy, the contact 3.3 % short at 20 across against 0.9 %). With the
            transfer that goes with each (``transfer=None``), a flat pulse through a touching
            contact reflects about as much with either (R 3.6 against 3.7 %); a coarse
            impact's contact force is rougher with the particles' (docs/coupling.md,
            "Choices"). Tied, the cells' stress carries the FE side's stress across.

    Raises:
        ValueError: on bad options or tags, or when particles start inside FE cells.
    """

    #: eps forced on every active facet (None: the matching degree).
    fixed_eps = None
    #: Scale the interface particles' virtual pairs so that their kernel sums stay
    #: consistent (Sources(consistent=True); docs/coupling.md).
    consistent = True
    #: The virtual stress of contact mode when ``virtual_stress`` is None.
    contact_stress = "particles"

    def __init__(self, solid, particles, facet_tags, tags, *, k=1.5, beta=1.0, mode="tied",
                 friction=None, count_penetrations=False, push_back=False, transfer=None,
                 virtual_density="cell", virtual_stress=None):
        _check_options(k, beta, mode, friction)
        if virtual_density not in VIRTUAL_DENSITIES:
            raise ValueError(f"virtual_density = {virtual_density!r} is not one of "
                             f"{VIRTUAL_DENSITIES}: pass 'cell' (default) or 'particles' "
                             "(for gases or detonation products against a dense solid)")
        if virtual_stress is None:
            virtual_stress = self.contact_stress if mode == "contact" else "cell"
        if virtual_stress not in VIRTUAL_STRESSES:
            raise ValueError(f"virtual_stress = {virtual_stress!r} is not one of "
                             f"{VIRTUAL_STRESSES}: pass 'cell', 'particles' or None (the "
                             "default: 'particles' in contact mode, 'cell' tied)")
        self.virtual_density = virtual_density
        self.virtual_stress = virtual_stress
        # with the particles' density the virtual volumes m / rho are not the cells' (a gas
        # against steel: rho_steel / rho_gas times larger), so their kernel sums say
        # nothing about the interface's consistency: the factor would only weaken it
        self.consistent = self.consistent and virtual_density == "cell"
        if transfer is None:
            transfer = "volume" if virtual_stress == "particles" else "surface"
        _check_transfer(transfer)
        if transfer == "foot" and (mode != "contact" or friction is not None):
            raise ValueError(f"transfer = 'foot' with mode = {mode!r} and friction = "
                             f"{friction!r}: it needs mode='contact' and friction=None "
                             "(tied interfaces pass the FE velocity field through the "
                             "virtual particles); pick another transfer")
        #: Where the reactions reach the mesh: "surface" (transfer points on the facets),
        #: "volume" (N^T at the virtual particles) or "foot" (each particle's resultant at
        #: its foot).
        self.transfer = transfer
        self.solid = solid
        self.particles = particles
        self._solver = getattr(particles, "solver", particles)
        self.k, self.beta, self.mode = float(k), float(beta), mode
        self.friction = None if friction is None else float(friction)
        self.count_penetrations = bool(count_penetrations)
        self.comm = solid.comm
        self._parallel = self.comm.size > 1
        if self._parallel:
            comm = getattr(particles, "comm", None)
            if comm is None or comm.size != self.comm.size:
                raise ValueError("the solid is distributed over "
                                 f"{self.comm.size} ranks but the particles are not: wrap "
                                 "them in dolfinx_sph.parallel.DistributedSPH on the "
                                 "solid's communicator")
        self.surface = CouplingSurface(solid, facet_tags, tags)
        self.dim = solid.gdim
        if self._solver.ps.dim != self.dim:
            raise ValueError(f"particles are {self._solver.ps.dim}-D and the mesh "
                             f"{self.dim}-D: use particles of the mesh's dimension")
        self._simplices = kernels.CELL_SIMPLICES[solid.cell_name]
        self._groups = []
        self._vp_cell = np.zeros(0, dtype=np.int64)
        # each virtual particle's nearest active facet: its h, and its transfer point
        self._vp_facet = np.zeros(0, dtype=np.int64)
        self._vp_v = np.zeros((0, self.dim))
        self._sources = None
        # MPI: route of this step's copies and the copies this rank received
        self._route = None
        self._kinematic_route = None
        self._kinematic_v = None
        self._received = None
        self._f_nodes = np.zeros_like(solid.x)
        #: Pair work given to this rank's cells so far, J (per metre in 2-D).
        self.absorbed_energy = 0.0
        #: The part of it given in the last step, J (this rank's cells).
        self.step_absorbed = 0.0
        self._moved_force = None
        # transfer="foot": this step's feet (_Feet; None: no facet active)
        self._feet = None
        # when each cell became active (NaN: not active now); the particles' stress
        # blends in with the time since
        self._active_since = np.full(solid.num_cells, np.nan)
        self.diagnostics = {}
        inside = self.penetrations()
        if inside:
            raise ValueError(f"{inside} particles start inside FE cells: generate the "
                             "particles outside the mesh (or move the mesh)")
        self._push_back = _PushBack(self, facet_tags, tags) if push_back else None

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
        sums = np.zeros((len(size), 3))  # per facet: particles, sum of their h, touching
        if len(size) and len(xp):
            offsets, near = reach_lists(centre, reach, xp)
            # the touch test is contact mode's (an empty m skips it)
            m = ps.m if self.mode == "contact" else np.zeros(0)
            kernels.facet_reach_sums(offsets, near, hp, xp, m, ps.mat,
                                     self._solver.table.params, centre, radius, normal,
                                     CONTACT_REACH, sums)
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, sums, op=MPI.SUM)
        count, hsum, touching = sums.T
        active = count > 0
        if self.mode == "contact":
            # only the facets that a particle's volume reaches: the pairs then act from
            # the touch on, not from a kernel support away, where a curved body's whole
            # cap within 2 h of the surface would push (Hertz, docs/coupling.md)
            active &= touching > 0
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
        sources = self._make_owned()
        self._feet = None
        if self.transfer == "foot" and len(self._active):
            # (collective: whether a facet is active is the same on every rank)
            centre, size = self._geometry[:2]
            self._feet = _Feet(self.surface.cell_coordinates(self.solid.x),
                               self.surface.cell_coordinates(self.solid.v), self.surface,
                               np.ascontiguousarray(centre[self._active]),
                               float(size[self._active].max()), self._active)
        if not self._parallel:
            return self._with_feet(self._particle_state(sources))
        # the facet degrees are the same on every rank: so is whether any facet is active
        self._route = self._received = None
        if not len(self._active):
            return None
        self._received, self._route = self._send(sources)
        return self._with_feet(self._particle_state(self._received))

    def _with_feet(self, sources, feet=None):
        """sources with the feet as their frame (transfer="foot"), in place."""
        if sources is not None and self._feet is not None:
            sources.frame = feet or self._feet
        return sources

    def _particle_state(self, copies):
        """The virtual particles' density (``virtual_density="particles"``) and stress
        (``virtual_stress="particles"``) from the real particles around them, in place.

        Each takes the kernel-weighted (Shepard) mean of the owned real particles within
        its support, and with the density its mass = that density x its sub-cell volume;
        one without real neighbours keeps its cell's. This is the wall treatment of
        Adami, Hu & Adams (J. Comput. Phys. 231 (2012) 7057). The pair forces stay
        antisymmetric, so momentum stays exact.

        - Density: the SPH sums weight a neighbour by its mass (continuity
          m_j v_ij . grad W, momentum m_j (P_i + P_j)). At a cell density 4 to 80 times
          the particles' (steel against detonation products or a gas) the first
          particle layer feels the wall that much too strongly and blows apart.
        - Stress: see the class's ``virtual_stress``.

        Under MPI each rank sums over its owned particles for the copies it received. The
        owner adds the copies' sums (each real particle counted once: independent of the
        partition), takes the mean and sends it to the copies (collective).

        Args:
            copies: this step's Sources (serial: this rank's own; MPI: the received copies).

        Returns:
            copies, updated.
        """
        density = self.virtual_density == "particles"
        stress = self.virtual_stress == "particles"
        if not (density or stress) or copies is None:
            return copies
        ps = self._solver.ps
        no = ps.n_owned
        columns = ([ps.rho[:no, None]] if density else []) + (
            [ps.p[:no, None], ps.S[:no].reshape(no, 9)] if stress else [])
        values = np.ascontiguousarray(np.concatenate(columns, axis=1))
        sums = np.zeros((len(copies), 1 + values.shape[1]))
        if len(copies):
            off, ind = cross_pairs(copies.x, copies.h, ps.x[:no], ps.h[:no])
            kernels.kernel_weighted_sums(self._solver.kernel, off, ind, copies.x, copies.h,
                                         ps.x, ps.h, values, sums)
        if not self._parallel:
            _take_mean(copies, sums, density, stress, self.solid.q[self._vp_cell],
                       self._stress_blend())
            return copies
        sums = return_to_owner(self._route, {"sums": sums}, check=False)["sums"]
        own = self._sources
        if own is not None:
            _take_mean(own, sums, density, stress, self.solid.q[self._vp_cell],
                       self._stress_blend())
        names = (["m", "rho"] if density else []) + (["p", "S"] if stress else [])
        fields = {name: (getattr(own, name) if own is not None else
                         np.zeros((0,) + getattr(copies, name).shape[1:])) for name in names}
        for name, value in forward(self._route, fields, names).items():
            getattr(copies, name)[:] = value
        return copies

    def _make_owned(self):
        """The virtual particles of this rank's cells (serial: all of them)."""
        solid = self.solid
        eps, h_mean, centre, size, radius, normal = self.facet_degrees()
        active = np.flatnonzero(eps > 0)
        self._groups = []
        self._sources = None
        self._active = active
        # this step's facet geometry, for tensile's test (the nodes do not move before it)
        self._geometry = centre, size, radius, normal
        self._facet_eps = eps
        if len(active) == 0:
            self._vp_cell = self._vp_facet = np.zeros(0, dtype=np.int64)
            self._vp_v = np.zeros((0, self.dim))
            self._mark_active(self._vp_cell)
            return None
        depth = KAPPA * h_mean[active]
        reach = radius[active] + depth
        candidates = kernels.cells_in_box(solid.x, solid.cells,
                                          *kernels.spheres_box(centre, active, reach))
        cell_eps = np.zeros(len(candidates), dtype=np.int64)
        kernels.reached_cells(solid.x, solid.cells, candidates, centre[active], radius[active],
                              depth, eps[active], cell_eps)
        per_level = np.bincount(cell_eps)  # cells per eps (0: not reached)
        levels = np.flatnonzero(per_level[1:]) + 1
        counts = [int(per_level[e]) * int(e) ** self.dim for e in levels]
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
        # (MPI: a rank may own none of the cells reached)
        cell = np.concatenate(cells) if cells else np.zeros(0, dtype=np.int64)
        self._vp_cell = cell
        self._vp_v = v
        self._mark_active(cell)
        st = solid.state
        # the smoothing length of the real particles near the nearest active facet: a
        # real particle whose neighbours on the two sides of the interface have different
        # h loses the zeroth-order consistency of its kernel sum (a net force in a uniform
        # stress; measured R = 0.076 at L/dx = 0.5 with h = eta x sub-cell size)
        nearest = np.empty(n, dtype=np.int64)
        kernels.nearest_centre(x, np.ascontiguousarray(centre[active]),
                               float(size[active].max()), nearest)
        facet = self._vp_facet = active[nearest]
        self._sources = Sources(x, v, solid.cell_mass[cell] * weight, st.rho[cell],
                                h_mean[facet], st.c[cell], st.p[cell] + solid.q[cell],
                                st.S[cell], **self._gate(centre[facet], normal[facet]))
        return self._sources

    def _mark_active(self, cell):
        """Keep when each cell became active (NaN: not active now), for the particles'
        stress blend; the cells' stress does not use it and skips it."""
        if self.virtual_stress != "particles":
            return
        active_now = np.zeros(len(self._active_since), dtype=bool)
        active_now[cell] = True
        self._active_since = np.where(
            active_now, np.where(np.isnan(self._active_since), self.solid.t,
                                 self._active_since), np.nan)

    def _stress_blend(self):
        """The weight of the particles' stress on each of this rank's virtual particles:
        w = 1 - exp(-age / tau) with the age of its cell's activity and tau =
        :data:`BLEND_TRANSITS` wave transits of the cell."""
        solid = self.solid
        cell = self._vp_cell
        size = solid.volume[cell] ** (1.0 / solid.gdim)
        tau = BLEND_TRANSITS * size / np.maximum(solid.state.c[cell], 1e-300)
        return -np.expm1(-(solid.t - self._active_since[cell]) / tau)

    def _gate(self, face, normal):
        """Sources options: the kernel-sum consistency, and the contact gate (contact
        mode; tied: none)."""
        options = {}
        if self.consistent:
            options.update(consistent=True, normal=normal)
        if self.mode == "contact":
            options.update(face=face, normal=normal, reach=CONTACT_REACH,
                           friction=self.friction)
        return options

    def _send(self, sources):
        """Copies of this rank's virtual particles to every rank whose particles they may
        touch (collective): (received Sources, route).

        A pair is within support when r < SUPPORT (h_i + h_s) / 2 (cross_pairs), so a rank is
        reached when the bounding box of its particles is within SUPPORT (h_max + h_s) / 2.
        The box holds the owned and the ghost particles: a ghost may migrate to the rank in
        the drift, and the material pass evaluates its pairs at its force-pass position with
        the copies of this route (:meth:`kinematic_sources`).
        """
        ps = self._solver.ps
        (lo, hi), h = _boxes(self.comm, ps.x[:ps.n], float(ps.h[:ps.n].max(initial=0.0)))
        names = _SOURCE_FIELDS + tuple(name for name in ("face", "normal")
                                       if getattr(sources, name) is not None)
        fields = {name: getattr(sources, name) for name in names}
        received, route = send_to_boxes(self.comm, fields, 0.5 * SUPPORT * (sources.h + h.max()),
                                        lo, hi, check=False)
        return Sources(**received, reach=sources.reach, consistent=sources.consistent,
                       friction=sources.friction), route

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
        moved = Sources(x, v, s.m, s.rho, s.h, s.c, s.p, s.S, want_energy=True,
                        **self._gate(s.face, s.normal))
        # the feet of the force pass with the face's velocities after the kick (collective)
        feet = (None if self._feet is None
                else self._feet.moved(self.surface.cell_coordinates(solid.v)))
        if not self._parallel:
            moved.previous = s  # the very set of the force pass: exact pair work
            return self._with_feet(moved, feet)
        # the same copies as in the force pass, along its route: the material pass pairs
        # them with that pass's copies (``previous``) and evaluates the pairs at the force
        # pass's positions, which the route was made for (also for particles that migrate
        # in the drift: the route reaches every rank's owned and ghost particles), so the
        # pair work is exact, as serially
        self._kinematic_v = v
        self._kinematic_route = self._route
        got = forward(self._route, {"x": x, "v": v}, ["x", "v"])
        r = self._received
        received = Sources(got["x"], got["v"], r.m, r.rho, r.h, r.c, r.p, r.S,
                           want_energy=True, **self._gate(r.face, r.normal))
        received.previous = r
        return self._with_feet(received, feet)

    def absorb_energy(self, sources):
        """Give the cells the virtual particles' half of the step's pair work.

        The pair equations give each real particle its half of a pair's work; the other
        half (``sources.energy``, J/kg, filled by the SPH material update) is what a real
        particle in the virtual particle's place would have taken: the compression and
        viscous heating of the body it stands for. It goes into the internal energy of
        the virtual particle's cell, and the coupled energy balance closes
        (docs/coupling.md, "Energy").

        Args:
            sources: The :meth:`kinematic_sources` of this step, after the SPH update.
        """
        energy = sources.m * sources.energy
        solid = self.solid
        v_moved, v_nodes = sources.v, solid.v
        if self._parallel:
            # per copy -> per virtual particle of this rank; transfer points on facets of
            # any rank: the facet nodes' velocities gathered (collective, every rank)
            energy = return_to_owner(self._kinematic_route, {"E": energy}, check=False)["E"]
            v_moved = self._kinematic_v
            if self._moved_force is not None:
                v_nodes = self.surface.facet_coordinates(solid.v).reshape(-1, self.dim)
        self.step_absorbed = 0.0
        if not len(self._vp_cell):
            self._moved_force = None
            return
        if self._moved_force is not None:
            # the surface transfer applies a reaction at the facet point instead of the
            # virtual particle: the power difference F . (vbar_vp - vbar_facet point) over
            # the kick is what the particles gave and the nodes did not get
            force, weight, node, slip_old = self._moved_force
            slip_new = v_moved - kernels.gather_weighted(node, weight, v_nodes)
            energy = energy + solid._dt_kick * np.einsum(
                "id,id->i", force, 0.5 * (slip_old + slip_new))
            self._moved_force = None
        n = solid.num_cells
        deposit = np.bincount(self._vp_cell, weights=energy, minlength=n)[:n]
        solid.state.e[:n] += deposit / solid.cell_mass[:n]
        self.step_absorbed = float(deposit.sum())
        self.absorbed_energy += self.step_absorbed

    def tensile(self, force):
        """Virtual particles that the particles pull towards them (contact mode drops them).

        Args:
            force: (n_virtual, dim) reaction on each virtual particle.

        Returns:
            Boolean mask, or None in tied mode.
        """
        if self.mode != "contact" or self._sources is None:
            return None
        if not self._parallel:
            return _pulled_out(self._sources.x, force, self)
        # the decision is the owner's, on the reaction summed over all copies; every copy
        # of a virtual particle gets it
        total = self._collect(force)
        pulled = _pulled_out(self._sources.x, total, self).astype(np.uint8)
        return forward(self._route, {"pulled": pulled}, ["pulled"])["pulled"].astype(bool)

    def keep_only(self, mask):
        """Drop the virtual particles outside mask for this step; returns the new Sources.

        Under MPI, mask is over the copies this rank received (as :meth:`tensile` returns);
        a virtual particle is dropped when any of its copies is, and the rest is sent anew
        (collective).
        """
        if self._parallel:
            drop = return_to_owner(self._route, {"drop": (~mask).astype(np.int64)},
                                   check=False)["drop"]
            self._keep_owned(drop == 0)
            self._received, self._route = self._send(self._sources)
            return self._with_feet(self._received)
        return self._with_feet(self._keep_owned(mask))

    def _keep_owned(self, mask):
        """keep_only on this rank's own virtual particles."""
        groups = []
        for selected, N, dN, start in self._groups:
            ns = N.shape[0]
            rows = np.arange(start, start + len(selected) * ns).reshape(len(selected), ns)
            whole = mask[rows].all(axis=1)
            groups.append((selected[whole], N, dN, rows[whole].ravel()))
        # cells are kept or dropped whole so that the groups stay blocks of whole cells
        keep = (np.concatenate([g[3] for g in groups]) if groups
                else np.zeros(0, dtype=np.int64))
        starts = np.cumsum([0] + [len(g[3]) for g in groups])[:-1]
        self._groups = [(sel, N, dN, int(st)) for (sel, N, dN, _), st in zip(groups, starts)]
        s = self._sources
        self._vp_cell, self._vp_v = self._vp_cell[keep], self._vp_v[keep]
        self._vp_facet = self._vp_facet[keep]
        gate = self._gate(None if s.face is None else s.face[keep],
                          None if s.normal is None else s.normal[keep])
        self._sources = Sources(s.x[keep], s.v[keep], s.m[keep], s.rho[keep], s.h[keep],
                                s.c[keep], s.p[keep], s.S[keep], **gate)
        # (keep is increasing: blocks of whole cells in group order) the particles' second
        # force pass then filters the first pass's pairs
        self._sources.subset_of = (s, keep)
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
        # MPI: every rank takes part while some facet is active (the same on all ranks),
        # with the reactions on its copies summed at the owners
        exchange = self._parallel and self._route is not None
        if exchange:
            force = self._collect(force)
        if force is None:
            force = np.zeros((0, self.dim))
        if n or exchange or self._feet is not None:
            if self._feet is not None:
                # the particles' power on the face at their feet, where it is applied
                power, power_transfer = self._foot_transfer(f_nodes)
            else:
                power = np.einsum("id,id->i", force, self._vp_v)
                power_transfer = self._transfer(force, power, f_nodes, exchange)
            # (the first call switches the solid's external-force stage on, whose kick is
            # collective: under MPI every rank makes it in the same step)
            solid.external_force()[:] += f_nodes
            local = np.array([power.sum(), np.abs(power).sum(), np.sum(f_nodes * solid.v),
                              power_transfer.sum(), *force.sum(axis=0), n])
        else:
            local = np.zeros(4 + self.dim + 1)
        if self.friction is not None:
            # the particles whose shear the friction capped, the sum of the cut forces
            local = np.concatenate([local, np.array(self._solver.source_friction, float)])
        if self._parallel:
            # f_nodes holds partial sums on ghost nodes, whose velocity is the owner's: the
            # sum over all local nodes of all ranks counts every contribution once
            self.comm.Allreduce(MPI.IN_PLACE, local, op=MPI.SUM)
        eps = self._facet_eps[self._active]
        self.diagnostics = {
            "active_facets": len(self._active),
            "eps_histogram": np.bincount(eps, minlength=2)[1:] if len(eps) else np.zeros(1, int),
            "virtual_particles": int(local[4 + self.dim]),
            "force": local[4:4 + self.dim].copy(),
            "power_virtual": float(local[0]),
            "power_abs": float(local[1]),
            "power_nodes": float(local[2]),
            "power_transfer": float(local[3]),
        }
        if self.friction is not None:
            self.diagnostics.update(friction_capped=int(local[5 + self.dim]),
                                    friction_cut=float(local[6 + self.dim]))
        if self.count_penetrations:
            self.diagnostics["penetrations"] = self.penetrations()

    def _transfer(self, force, power, f_nodes, exchange):
        """The reactions on the virtual particles into f_nodes (surface or volume
        transfer); returns the power of each contribution at its transfer point."""
        solid = self.solid
        if self.transfer == "surface" and exchange:
            return self._facet_transfer_parallel(force, f_nodes)
        if self.transfer == "surface":
            weight, node = self._transfer_points()
            kernels.spread_weighted(node, weight, np.ascontiguousarray(force), f_nodes)
            v_transfer = kernels.gather_weighted(node, weight, solid.v)
            self._moved_force = (force, weight, node, self._vp_v - v_transfer)
            return np.einsum("id,id->i", force, v_transfer)
        for selected, N, _, start in self._groups:
            kernels.spread_forces(solid.cells, selected, N, force, start, f_nodes)
        return power

    def _collect(self, force):
        """Reactions on this rank's virtual particles, summed over their copies on all
        ranks (collective); force: one row per received copy (None: none received)."""
        if force is None:
            force = np.zeros((self._route.n_recv, self.dim))
        return return_to_owner(self._route, {"f": force}, check=False)["f"]

    def _facet_transfer_parallel(self, force, f_nodes):
        """The surface transfer under MPI (collective): the transfer facet of a virtual
        particle may be owned by another rank, so (facet, weights, force) go to the facet's
        owner, which adds them to its local facet nodes.

        Returns:
            (n_received,) power of each received contribution at its transfer point.
        """
        surface = self.surface
        coords = surface.facet_coordinates(self.solid.x)
        num_facets, nfv, dim = coords.shape
        slots = np.arange(num_facets * nfv, dtype=np.int64).reshape(num_facets, nfv)
        n = len(self._vp_cell)
        weight, slot = np.empty((n, nfv)), np.empty((n, nfv), dtype=np.int64)
        kernels.facet_transfer(self._sources.x, coords.reshape(-1, dim), slots,
                               self._vp_facet, weight, slot)
        # the slip of the virtual particles against their transfer points (absorb_energy)
        v_facets = surface.facet_coordinates(self.solid.v).reshape(-1, dim)
        self._moved_force = (force, weight, slot,
                             self._vp_v - kernels.gather_weighted(slot, weight, v_facets))
        return self._spread_on_facets(self._vp_facet, weight, force, f_nodes,
                                      self.surface.facet_nodes)

    def _spread_on_facets(self, facet, weight, force, f_nodes, nodes):
        """Forces at points of coupling facets of any rank (facet: gathered numbering;
        weight: those of the facet's nodes, ``nodes``: the surface's facet_nodes or
        inner_nodes) into f_nodes, each sent to its facet's owner under MPI
        (collective).

        Returns:
            (n_added,) power of each contribution this rank added, at its point.
        """
        surface = self.surface
        row = facet
        if self._parallel:
            rank, row = surface.owner(facet)
            route = route_from_csr(self.comm, np.arange(len(facet) + 1), rank)
            got = forward(route, {"row": row, "w": weight, "f": force}, ["row", "w", "f"])
            row, weight, force = got["row"], got["w"], got["f"]
        node = nodes[row]
        weight, force = np.ascontiguousarray(weight), np.ascontiguousarray(force)
        kernels.spread_weighted(node, weight, force, f_nodes)
        v_transfer = kernels.gather_weighted(node, weight, self.solid.v)
        return np.einsum("id,id->i", force, v_transfer)

    def _foot_transfer(self, f_nodes):
        """transfer="foot": minus each owned particle's resultant from its virtual
        particles (``SPHSolver.source_resultant``) onto the face at its foot, into
        f_nodes (collective under MPI).

        Returns:
            (power of those reactions at the feet with the face's velocities there, per
            particle; power of the contributions this rank added, at their points).
        """
        rows, force = self._solver.source_resultant or (np.zeros(0, dtype=np.int64),
                                                        np.zeros((0, self.dim)))
        facet, weight, slot = self._feet.locate(self._solver.ps.x[rows])
        reaction = -force
        v_feet = kernels.gather_weighted(slot, weight, self._feet.velocities)
        return (np.einsum("id,id->i", reaction, v_feet),
                self._spread_on_facets(facet, weight, reaction, f_nodes,
                                       self.surface.inner_nodes))

    def _transfer_points(self):
        """Facet-node weights and nodes of each virtual particle's transfer point (its
        projection on the nearest active coupling facet)."""
        surface = self.surface
        nfv = surface.facet_nodes.shape[1]
        n = len(self._vp_cell)
        weight, node = np.empty((n, nfv)), np.empty((n, nfv), dtype=np.int64)
        kernels.facet_transfer(self._sources.x, self.solid.x, surface.facet_nodes,
                               self._vp_facet, weight, node)
        return weight, node

    # -- checkpoint -----------------------------------------------------------------------
    def checkpoint_state(self):
        """The energy account (the pair work given to this rank's cells) and when each
        cell became active (the virtual particles are made anew every step)."""
        return {"scalars": np.array([self.absorbed_energy, self.step_absorbed]),
                "active_since": self._active_since.copy()}

    def restore_state(self, data):
        """Restore what :meth:`checkpoint_state` returned.

        Raises:
            ValueError: a checkpoint without the cells' activity times (written before
                they were kept) for a coupling with the particles' stress, which needs them.
        """
        self.absorbed_energy, self.step_absorbed = (float(v) for v in data["scalars"])
        if "active_since" in data:
            self._active_since = data["active_since"].copy()
        elif self.virtual_stress == "particles":
            raise ValueError("the checkpoint lacks the coupling's cell activity times that "
                             "virtual_stress='particles' blends with (an older dolfinx_sph "
                             "wrote it): finish the run with that version or start it anew")

    # -- checks ---------------------------------------------------------------------------
    def penetrations(self):
        """Number of real particles (all ranks) strictly inside an FE cell near them."""
        return count_inside(self.solid, self._solver.ps, self._simplices)

    def correct(self, dt):
        """With ``push_back``: the particles found inside FE cells after the drift of a step
        dt are put back onto the coupling facets (``Simulation`` calls it; collective).
        Diagnostics: ``pushed_back`` (their count) and ``push_impulse`` (N s)."""
        if self._push_back is None:
            return
        self._push_back.correct(dt)
        done = self._push_back.diagnostics
        self.diagnostics.update(pushed_back=done["penetrations"],
                                push_impulse=done["impulse"])


class _Feet:
    """Where particles stand on the coupling face (transfer="foot"): each point's
    projection on its nearest active facet (by centre), and the weights of that foot on
    the nodes of the facet's cell (P1 on simplices, the linear part of Q1 on
    quadrilaterals and hexahedra, as the virtual particles' weights: a load there has no
    part in the cell's hourglass modes). It holds the cells of every rank's coupling
    facets, so a rank locates its own particles without communication.

    Args:
        cells, velocities: (F, nv, dim) coordinates and velocities at the nodes of every
            coupling facet's cell (``CouplingSurface.cell_coordinates``).
        surface: the :class:`CouplingSurface` (its facets' vertices in their cells).
        centre: (A, dim) centres of the active facets.
        bin_size: bin size of the centre search (the active facets' largest size).
        active: (A,) the active facets' gathered indices.
    """

    def __init__(self, cells, velocities, surface, centre, bin_size, active, _located=None):
        count, nv, dim = cells.shape
        self.cells, self.surface = cells, surface
        self.velocities = velocities.reshape(-1, dim)
        self.centre, self.bin_size, self.active = centre, bin_size, active
        vertices = surface.facet_vertices
        nfv = vertices.shape[1]
        self._facets = np.ascontiguousarray(
            np.take_along_axis(cells, vertices[:, :, None], axis=1).reshape(-1, dim))
        self._facet_slots = np.arange(count * nfv, dtype=np.int64).reshape(count, nfv)
        # the last points located and their feet, shared with the moved copy: a step
        # locates the same force-pass positions in each of its passes and the transfer
        self._located = {} if _located is None else _located

    def moved(self, velocities):
        """The same feet with other cell-node velocities ((F, nv, dim))."""
        return _Feet(self.cells, velocities, self.surface, self.centre, self.bin_size,
                     self.active, self._located)

    def locate(self, points):
        """(facet (n,), weight (n, nv), slot (n, nv)) of each point's foot; slot: rows of
        :attr:`velocities` (facet x nv + the cell's vertex)."""
        points = np.ascontiguousarray(points)
        last = self._located.get("points")
        if last is not None and last.shape == points.shape and np.array_equal(last, points):
            return self._located["feet"]
        feet = self._locate(points)
        self._located.update(points=points.copy(), feet=feet)
        return feet

    def _locate(self, points):
        n = len(points)
        nearest = np.zeros(n, dtype=np.int64)
        if n:
            kernels.nearest_centre(points, self.centre, self.bin_size, nearest)
        facet = self.active[nearest]
        vertices = self.surface.facet_vertices[facet]
        nfv = vertices.shape[1]
        on_facet, facet_slot = np.empty((n, nfv)), np.empty((n, nfv), dtype=np.int64)
        kernels.facet_transfer(points, self._facets, self._facet_slots, facet, on_facet,
                               facet_slot)
        nv = self.cells.shape[1]
        if self.surface.simplex:
            weight = np.zeros((n, nv))
            np.put_along_axis(weight, vertices, on_facet, axis=1)
        else:
            # the foot's reference point: vertex a of a tensor cell sits at the bits of a
            tdim = nv.bit_length() - 1
            bits = (vertices[:, :, None] >> np.arange(tdim)) & 1
            weight = linear_weights(np.einsum("nk,nkd->nd", on_facet, bits))
        slot = facet[:, None] * nv + np.arange(nv)
        return facet, weight, slot

    def __call__(self, points):
        """(n, dim) velocity at each point's foot (``Sources.frame``)."""
        _, weight, slot = self.locate(points)
        return kernels.gather_weighted(slot, weight, self.velocities)


def _pulled_out(x, force, coupling):
    """Virtual particles of the cells that the particles pull out of the solid
    (:func:`.kernels.pulled_cells`; one compiled call, where numpy's block bookkeeping took
    0.1 ms a step on the Hertz contact).

    The test is per cell, on the net force, because a cell is kept or dropped whole: a
    single virtual particle with an outward reaction (the tangential flow at a corner of
    the surface gives some) would drop a compressed cell and open a hole (measured: 2
    particles inside a block's corner cells at 3 km/s with the per-particle test).
    """
    centre, size, _, normal = coupling._geometry
    pulled = np.zeros(len(x), dtype=bool)
    if len(centre) and len(x):
        kernels.pulled_cells(coupling._vp_cell, x, np.ascontiguousarray(force), centre,
                             normal, float(size.max()), pulled)
    return pulled


def _take_mean(sources, sums, density, stress, q, blend):
    """Set the sources' density (and mass) and stress to the Shepard means of
    :meth:`MatchingDegreeCoupling._particle_state`'s sums (rows without neighbours keep
    theirs). q: the bulk viscosity of each source's cell, kept in its pressure: it damps
    the cell's own compression, which the particles' stress does not see (without it a
    6 km/s impact crushed the first cells, benchmarks/stability.py). blend: the weight of
    the particles' stress against the cell's (:meth:`_stress_blend`)."""
    has = sums[:, 0] > 0.0
    mean = sums[has, 1:] / sums[has, :1]
    if density:
        rho = mean[:, 0]
        sources.m[has] *= rho / sources.rho[has]
        sources.rho[has] = rho
        mean = mean[:, 1:]
    if stress:
        w = blend[has]
        cell_p = sources.p[has] - q[has]
        sources.p[has] = q[has] + w * mean[:, 0] + (1.0 - w) * cell_p
        sources.S[has] = (w[:, None, None] * mean[:, 1:].reshape(-1, 3, 3)
                          + (1.0 - w)[:, None, None] * sources.S[has])


def inside_cells(solid, ps, simplices):
    """(n_owned,) bool: the owned particle lies inside (or on the boundary of) some FE cell
    of any rank (a round-off tolerance keeps points on the cells' inner diagonals inside;
    collective).

    Under MPI a particle may lie in a cell of another rank: each owned particle is sent to
    the ranks whose owned cells' bounding box holds it, tested there against their owned
    cells, and flagged by its owner if any rank found it inside.
    """
    xp = ps.x[:ps.n_owned]
    comm = solid.comm
    if comm.size == 1:
        return _inside_owned_cells(solid, xp, simplices)
    dim = xp.shape[1]
    (lo, hi), _ = _boxes(comm, solid.x[solid.cells].reshape(-1, dim), 0.0)
    got, route = send_to_boxes(comm, {"x": np.ascontiguousarray(xp)}, 0.0, lo, hi, check=False)
    inside = _inside_owned_cells(solid, got["x"], simplices).astype(np.int64)
    return return_to_owner(route, {"inside": inside}, check=False)["inside"] > 0


def count_inside(solid, ps, simplices):
    """Real (owned) particles inside some FE cell (:func:`inside_cells`), summed over
    ranks (collective)."""
    found = int(np.count_nonzero(inside_cells(solid, ps, simplices)))
    return solid.comm.allreduce(found, op=MPI.SUM) if solid.comm.size > 1 else found


class _PushBack(MasterSlaveCoupling):
    """The push-back of :class:`MasterSlaveCoupling` against a matching coupling's facets,
    for the particles found inside FE cells only (:func:`inside_cells`), with the
    coupling's friction (none when it has none)."""

    def __init__(self, coupling, facet_tags, tags):
        super().__init__(coupling.solid, coupling.particles, facet_tags, tags,
                         friction=coupling.friction or 0.0)
        self._cell_simplices = coupling._simplices
        self._inside = None

    def correct(self, dt):
        # the usual step has no particle inside: one test, no surface gathers, no sweep
        self._inside = inside_cells(self.solid, self._solver.ps, self._cell_simplices)
        comm = self.solid.comm
        found = bool(self._inside.any())
        if not (comm.allreduce(found, op=MPI.LOR) if comm.size > 1 else found):
            self.diagnostics = {"penetrations": 0, "sweeps": 0, "remaining": 0,
                                "impulse": 0.0, "friction_impulse": 0.0}
            return
        super().correct(dt)

    def _near(self, ps, centre, reach, normal, radius):
        # the first sweep takes the test of correct(); later ones test the moved particles
        inside, self._inside = self._inside, None
        if inside is None:
            inside = inside_cells(self.solid, ps, self._cell_simplices)
        return np.flatnonzero(inside)


def _boxes(comm, x, value):
    """Bounding box of every rank's points (lo > hi where it has none) and a value of
    every rank, in one Allgather: ((lo, hi) (comm.size, dim) each, (comm.size,) values)."""
    dim = x.shape[1]
    local = np.concatenate((x.min(axis=0, initial=np.inf), x.max(axis=0, initial=-np.inf),
                            [value]))
    every = np.empty((comm.size, 2 * dim + 1))
    comm.Allgather(local, every)
    return ((np.ascontiguousarray(every[:, :dim]), np.ascontiguousarray(every[:, dim:2 * dim])),
            every[:, -1].copy())


def _inside_owned_cells(solid, xp, simplices):
    """(len(xp),) bool: the point lies inside (or on the boundary of) an owned cell."""
    inside = np.zeros(len(xp), dtype=np.bool_)
    if len(xp) and solid.num_cells:
        lo, hi = np.empty(xp.shape[1]), np.empty(xp.shape[1])
        kernels.cells_bounds(solid.x, solid.cells, lo, hi)
        near = np.flatnonzero(np.all((xp > lo) & (xp < hi), axis=1))
        if len(near):
            plo, phi = xp[near].min(axis=0), xp[near].max(axis=0)
            cand = kernels.cells_in_box(solid.x, solid.cells, plo, phi)
            hit = np.zeros(len(near), dtype=np.bool_)
            kernels.points_inside_cells(np.ascontiguousarray(xp[near]), solid.x, solid.cells,
                                        cand, simplices, -1e-12, hit)
            inside[near] = hit
    return inside


class PlainHybridCoupling(MatchingDegreeCoupling):
    """Baseline: the hybrid coupling with eps fixed to 1 (one virtual particle per cell).

    Same arguments as :class:`MatchingDegreeCoupling` (beta is not used).
    """

    fixed_eps = 1
    consistent = False  # the original method
    contact_stress = "cell"  # the original method
