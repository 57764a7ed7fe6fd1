"""Explicit, lumped-mass, updated-Lagrangian solid mechanics on a DOLFINx mesh.

One quadrature point per cell: exact for P1 simplices; for Q1 quadrilaterals and hexahedra
it is reduced integration, and Flanagan-Belytschko viscous hourglass control keeps the
zero-energy modes down (see docs/fe.md for why this rather than full integration).
"""

import logging

import numpy as np
import ufl
from mpi4py import MPI

import dolfinx
import dolfinx.fem

from dolfinx_sph import _compat
from dolfinx_sph.fe import kernels
from dolfinx_sph.materials import Material, MaterialState, MaterialTable
from dolfinx_sph.materials.layout import EOS_LINEAR, KIND_EOS

logger = logging.getLogger(__name__)

# LS-DYNA's default bulk-viscosity coefficients (quadratic, linear): LS-DYNA Keyword
# User's Manual, *CONTROL_BULK_VISCOSITY (Q1 = 1.5, Q2 = 0.06).
DEFAULT_BULK_VISCOSITY = (1.5, 0.06)
# Viscous hourglass coefficient, LS-DYNA's default QH = 0.1 (*CONTROL_HOURGLASS).
DEFAULT_HOURGLASS = 0.1
# Largest stiffness hourglass coefficient: at 0.25 a free cube's hourglass modes ring at
# sqrt(3) c / l, half the one-point cell's largest frequency, so the step stays stable.
MAX_HOURGLASS_STIFFNESS = 0.25

_CELL_NAMES = {"triangle", "quadrilateral", "tetrahedron", "hexahedron"}


def _cell_name(mesh):
    name = mesh.topology.cell_type.name
    if name not in _CELL_NAMES:
        raise ValueError(f"cell type '{name}' is not supported: use triangles, quadrilaterals, "
                         "tetrahedra or hexahedra")
    return name


class VelocityBC:
    """Prescribed nodal velocity components (a thin holder; the solid applies it)."""

    def __init__(self, nodes, components, velocity):
        self.nodes = nodes
        self.components = components
        self.velocity = velocity

    def values(self, t):
        """Prescribed value for each component at time t, shape (len(components),)."""
        value = self.velocity(t) if callable(self.velocity) else self.velocity
        value = np.broadcast_to(np.asarray(value, dtype=np.float64), (len(self.components),))
        return value


class ExplicitSolid:
    """Explicit central-difference solid on a DOLFINx mesh (P1/Q1, lumped mass).

    Args:
        mesh: DOLFINx mesh; 2-D meshes are plane strain.
        material: A :class:`Material`, or a dict mapping cell-tag values to materials
            (then ``cell_tags`` is required).
        cell_tags: Cell meshtags selecting the material of each cell.
        hourglass: Viscous hourglass coefficient for quads/hexes (0 disables it).
        hourglass_stiffness: Stiffness hourglass control for quads/hexes: a coefficient
            Q_s in [0, MAX_HOURGLASS_STIFFNESS] (0, the default: none), or "elastic", a
            stiffness from each cell's elastic moduli with no free coefficient, exact for
            the bending of rectangular cells. The modes then store their energy instead
            of dissipating it, for slow loads at a few nodes (a contact patch a cell or two
            wide) and bending a few cells thick; numba backend only (docs/fe.md).
        bulk_viscosity: (quadratic, linear) artificial bulk viscosity coefficients.
        backend: "numba" (fast kernels) or "ufl" (DOLFINx assembly of
            ``inner(sigma, grad(w)) * dx``, the reference path users extend).
    """

    def __init__(self, mesh, material, *, cell_tags=None, hourglass=DEFAULT_HOURGLASS,
                 hourglass_stiffness=0.0, bulk_viscosity=DEFAULT_BULK_VISCOSITY,
                 backend="numba"):
        if backend not in ("numba", "ufl"):
            raise ValueError(f"backend must be 'numba' or 'ufl', got {backend!r}")
        if hourglass < 0:
            raise ValueError(f"hourglass coefficient must be >= 0, got {hourglass}")
        elastic_hourglass = hourglass_stiffness == "elastic"
        if not elastic_hourglass and not (isinstance(hourglass_stiffness, (int, float)) and
                                          0.0 <= hourglass_stiffness <= MAX_HOURGLASS_STIFFNESS):
            raise ValueError(f"hourglass_stiffness = {hourglass_stiffness!r}: use 'elastic' or "
                             f"a coefficient in [0, {MAX_HOURGLASS_STIFFNESS}] (0.05-0.1 is "
                             "typical)")
        if hourglass_stiffness and backend != "numba":
            raise ValueError("hourglass_stiffness needs backend='numba' (the UFL force path "
                             "does not advance the stored hourglass forces)")
        if len(bulk_viscosity) != 2 or min(bulk_viscosity) < 0:
            raise ValueError("bulk_viscosity must be two coefficients >= 0 (quadratic, linear), "
                             f"got {bulk_viscosity}")
        self.mesh = mesh
        self.comm = mesh.comm
        self.backend = backend
        self.cell_name = _cell_name(mesh)
        self.gdim = mesh.geometry.dim
        tdim = mesh.topology.dim
        if self.gdim != tdim:
            raise ValueError(f"the mesh must have geometric dimension = topological dimension, "
                             f"got gdim={self.gdim}, tdim={tdim}")
        self.bulk_viscosity = tuple(float(q) for q in bulk_viscosity)

        self.V = _compat.vector_function_space(mesh)
        self.num_cells = mesh.topology.index_map(tdim).size_local
        index_map = self.V.dofmap.index_map
        self.num_owned_nodes = index_map.size_local
        self.num_nodes = index_map.size_local + index_map.num_ghosts
        all_cells = _compat.cell_dofs(self.V)
        self.cells = np.ascontiguousarray(all_cells[:self.num_cells], dtype=np.int64)
        geom = _compat.geometry_dofmap(mesh)
        self._geometry_node = np.empty(self.num_nodes, dtype=np.int64)
        self._geometry_node[all_cells.ravel()] = geom[:all_cells.shape[0]].ravel()
        self.x = np.ascontiguousarray(mesh.geometry.x[self._geometry_node, :self.gdim])
        self.X0 = self.x.copy()

        self.kernels = kernels.cell_kernels(self.cell_name)
        has_modes = self.cell_name in ("quadrilateral", "hexahedron")
        self.hourglass = float(hourglass) if has_modes else 0.0
        if not has_modes:
            self.hourglass_stiffness = 0.0
        else:
            self.hourglass_stiffness = ("elastic" if elastic_hourglass
                                        else float(hourglass_stiffness))
        # the stored stiffness force of each cell's modes (no rows: no stiffness control)
        modes = kernels.hourglass_base_vectors(self.cell_name).shape[0]
        self._hourglass_state = np.zeros(
            (self.num_cells if self.hourglass_stiffness else 0, modes, self.gdim))

        self.velocity = dolfinx.fem.Function(self.V, name="velocity")
        self.displacement = dolfinx.fem.Function(self.V, name="displacement")
        self._force = dolfinx.fem.Function(self.V)
        self.v = self.velocity.x.array.reshape(-1, self.gdim)
        self.f_int = self._force.x.array.reshape(-1, self.gdim)
        # Forces that other stages (coupling, loads) add each step, see external_force().
        self._external = None
        # Hourglass forces are kept apart to account their work; empty without control.
        self._f_hourglass = np.zeros((self.num_nodes if self.hourglass or
                                      self.hourglass_stiffness else 0, self.gdim))
        self._no_force = np.zeros((0, self.gdim))
        self._x_old = self.x.copy()
        self._v_old = np.zeros_like(self.v)

        self.table, mat_ids = self._material_ids(material, cell_tags)
        self._energy_dependent_eos = bool(np.any(self.table.kinds[:, KIND_EOS] != EOS_LINEAR))

        self.volume0 = self.kernels.signed_volumes(self.x, self.cells)
        self._check_mesh()
        self._orientation = np.sign(self.volume0)
        self.volume = np.abs(self.volume0)
        self.state = MaterialState.create(self.table, mat_ids)
        self.cell_mass = self.state.rho * self.volume
        self.q = np.zeros(self.num_cells)
        self.L = np.zeros((self.num_cells, 3, 3))
        self.eroded = np.zeros(self.num_cells, dtype=np.bool_)
        self.mass = self._lumped_mass()
        self._inv_mass = np.where(self.mass > 0, 1.0 / np.where(self.mass > 0, self.mass, 1.0), 0.0)

        self._force_valid = False  # f_int already holds the force at the current state
        self._dt_stable = None  # this rank's stable step at the current state
        self._geometry_synced = True
        self.bcs = []
        self.walls = []
        self.t = 0.0
        self.step_count = 0
        self._dt_prev = None
        self._dt_kick = 0.0
        self.energy = dict.fromkeys(self._ENERGY_KEYS, 0.0)
        self._kinetic_owned = 0.0
        # Work accumulated through the last kick, and that kick's own share: the kick at t_n
        # spans t_{n-1/2}..t_{n+1/2}, so the energies at t_n count half of it.
        self._e_hourglass = 0.0
        # the energy the stiffness hourglass control holds (its forces' work on the nodes)
        self._e_hourglass_stored = 0.0
        self._w_external = 0.0
        self._step_hourglass = 0.0
        self._step_external = 0.0
        self._e_eroded = 0.0
        if backend == "ufl":
            self._build_ufl_force()
        logger.info("ExplicitSolid: %d cells (%s), %d nodes on rank 0",
                    self.num_cells, self.cell_name, self.num_owned_nodes)

    # -- set-up -------------------------------------------------------------------------
    def _material_ids(self, material, cell_tags):
        if isinstance(material, Material):
            return MaterialTable([material]), np.zeros(self.num_cells, dtype=np.int32)
        if not isinstance(material, dict) or not material:
            raise TypeError("material must be a Material or a non-empty dict {cell tag: Material}")
        if cell_tags is None:
            raise ValueError("a dict of materials needs cell_tags: pass cell_tags=<cell meshtags>")
        tags = sorted(material)
        table = MaterialTable([material[t] for t in tags])
        mat_ids = np.full(self.num_cells, -1, dtype=np.int32)
        indices, values = cell_tags.indices, cell_tags.values
        owned = indices < self.num_cells
        for k, tag in enumerate(tags):
            mat_ids[indices[owned][values[owned] == tag]] = k
        missing = self.comm.allreduce(int(np.count_nonzero(mat_ids < 0)), op=MPI.SUM)
        if missing:
            raise ValueError(f"{missing} cells have no material: give every cell a tag that is a "
                             f"key of the material dict (keys: {tags})")
        return table, mat_ids

    def _check_mesh(self):
        bad = np.abs(self.volume0) <= 1e-14 * np.max(np.abs(self.volume0), initial=0.0)
        if self.cell_name in ("quadrilateral", "hexahedron"):
            bad |= ~kernels.corner_jacobian_signs_agree(self.x, self.cells)
        bad |= self._folded_cells()
        count = self.comm.allreduce(int(np.count_nonzero(bad)), op=MPI.SUM)
        if count:
            first = int(np.flatnonzero(bad)[0]) if bad.any() else -1
            raise ValueError(f"the mesh has {count} inverted or degenerate cells (first local "
                             f"cell {first}): fix the cell vertex ordering or the node positions")

    def _folded_cells(self):
        """Cells lying on the same side of a facet as their neighbour across it."""
        mesh, tdim = self.mesh, self.mesh.topology.dim
        mesh.topology.create_connectivity(tdim - 1, tdim)
        mesh.topology.create_connectivity(tdim - 1, 0)
        mesh.topology.create_connectivity(tdim, 0)
        f2c = mesh.topology.connectivity(tdim - 1, tdim)
        f2v = mesh.topology.connectivity(tdim - 1, 0)
        c2v = mesh.topology.connectivity(tdim, 0)
        nv = self.cells.shape[1]
        all_cells = _compat.cell_dofs(self.V)
        vertex_node = np.empty(mesh.topology.index_map(0).size_local
                               + mesh.topology.index_map(0).num_ghosts, dtype=np.int64)
        vertex_node[c2v.array.reshape(-1, nv)] = all_cells
        centroid = self.x[all_cells].mean(axis=1)
        num_facets = mesh.topology.index_map(tdim - 1).size_local
        offsets = f2c.offsets[:num_facets + 1]
        interior = np.flatnonzero(np.diff(offsets) == 2)
        pairs = f2c.array[offsets[interior][:, None] + np.arange(2)]
        facet_nodes = vertex_node[f2v.array.reshape(-1, f2v.links(0).size)[interior]]
        p = self.x[facet_nodes]
        if tdim == 2:
            t = p[:, 1] - p[:, 0]
            normal = np.stack([-t[:, 1], t[:, 0]], axis=1)
        else:
            normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        sides = np.einsum("fkd,fd->fk", centroid[pairs] - p[:, :1], normal)
        folded = pairs[sides[:, 0] * sides[:, 1] >= 0].ravel()
        bad = np.zeros(self.num_cells, dtype=np.bool_)
        bad[folded[folded < self.num_cells]] = True
        return bad

    def _lumped_mass(self):
        w = ufl.TestFunction(self.V)
        rho = dolfinx.fem.Function(_compat.dg0_space(self.mesh))
        dg0_dofs = _compat.cell_dofs(rho.function_space)[:self.num_cells, 0]
        rho.x.array[dg0_dofs] = self.state.rho
        _compat.scatter_forward(rho)
        ones = ufl.as_vector([1.0] * self.gdim)
        form = dolfinx.fem.form(rho * ufl.inner(ones, w) * ufl.dx)
        self._force.x.array[:] = 0.0
        _compat.assemble_vector_into(self._force.x.array, form)
        _compat.scatter_reverse_add(self._force)
        _compat.scatter_forward(self._force)
        mass = self.f_int[:, 0].copy()
        self._force.x.array[:] = 0.0
        return mass

    def _build_ufl_force(self):
        shape = (self.gdim, self.gdim)
        self._sigma_fn = dolfinx.fem.Function(_compat.dg0_space(self.mesh, shape), name="stress")
        self._sigma_dofs = _compat.cell_dofs(self._sigma_fn.function_space)[:self.num_cells, 0]
        w = ufl.TestFunction(self.V)
        dx = ufl.dx(metadata={"quadrature_degree": 1})
        self._force_form = dolfinx.fem.form(ufl.inner(self._sigma_fn, ufl.grad(w)) * dx)

    # -- user API -----------------------------------------------------------------------
    def fix(self, facet_tags, tags, *, components=None, velocity=0.0):
        """Prescribe the velocity of the nodes on the tagged facets.

        Args:
            facet_tags: Facet meshtags of the solid's mesh.
            tags: One tag value or a sequence of them.
            components: Velocity components to prescribe (default: all).
            velocity: Value (scalar, per component) or callable t -> value, m/s.
        """
        nodes = self.facet_nodes(facet_tags, tags)
        comps = tuple(range(self.gdim)) if components is None else tuple(components)
        if not comps or any(c not in range(self.gdim) for c in comps):
            raise ValueError(f"components must be a non-empty subset of {tuple(range(self.gdim))}, "
                             f"got {components}")
        bc = VelocityBC(nodes, np.array(comps, dtype=np.int64), velocity)
        bc.values(0.0)
        self.bcs.append(bc)
        self._apply_bcs(self.v, 0.0)
        return bc

    def add_rigid_wall(self, facet_tags, tags, *, point, normal):
        """A fixed, frictionless rigid plane that the nodes of the tagged facets cannot cross.

        A node that touches the plane (or is behind it) and moves into it loses its normal
        velocity (a perfectly plastic node-on-wall impact); it leaves the wall freely as
        soon as the body pulls it away, so impact and rebound need no other condition.

        Args:
            facet_tags: Facet meshtags of the solid's mesh.
            tags: Tag or tags of the facets that may touch the wall.
            point: A point of the plane, m.
            normal: Normal of the plane pointing towards the body.
        """
        normal = np.asarray(normal, dtype=np.float64)[:self.gdim]
        length = np.linalg.norm(normal)
        if not length > 0:
            raise ValueError(f"the wall normal must be a non-zero vector, got {normal.tolist()}")
        nodes = self.facet_nodes(facet_tags, tags)
        self.walls.append((nodes, np.asarray(point, dtype=np.float64)[:self.gdim],
                           normal / length))

    def facet_nodes(self, facet_tags, tags):
        """Local node indices on the facets carrying any of the given tags."""
        tdim = self.mesh.topology.dim
        if facet_tags.dim != tdim - 1:
            raise ValueError(f"facet_tags has dimension {facet_tags.dim}, expected facets "
                             f"(dimension {tdim - 1}): pass facet meshtags")
        tags = [tags] if np.isscalar(tags) else list(tags)
        present = np.unique(np.concatenate(self.comm.allgather(np.unique(facet_tags.values))))
        facets = []
        for tag in tags:
            local = facet_tags.indices[facet_tags.values == tag]
            if self.comm.allreduce(len(local), op=MPI.SUM) == 0:
                raise ValueError(f"facet tag {tag} marks no facet (tags present: "
                                 f"{present.tolist()}): pass a tag that facet_tags contains")
            facets.append(local)
        facets = np.unique(np.concatenate(facets)).astype(np.int32)
        return dolfinx.fem.locate_dofs_topological(self.V, tdim - 1, facets)

    def set_initial_velocity(self, velocity):
        """Initial velocity from a constant vector or a callable x (3, N) -> (gdim, N)."""
        if callable(velocity):
            self.velocity.interpolate(velocity)
        else:
            self.v[:] = np.asarray(velocity, dtype=np.float64)
        self._apply_bcs(self.v, self.t)
        if self.step_count == 0:
            # the account is filled by each step; before the first one it must hold E_kin(0)
            n = self.num_owned_nodes
            local = 0.5 * float(np.sum(self.mass[:n, None] * self.v[:n] ** 2))
            self.energy = dict(self.energy, kinetic=self.comm.allreduce(local, op=MPI.SUM))

    def external_force(self):
        """Nodal array (owned and ghost nodes, N) that other stages add forces into.

        The first call switches the external-force stage on: from then on, every kick sums
        the ghost-node parts into their owners, applies the force, accounts its work and
        zeroes the array. A scene that never calls this pays nothing for it.
        """
        if self._external is None:
            self._external = dolfinx.fem.Function(self.V)
        return self._external.x.array.reshape(-1, self.gdim)

    def stable_time_step(self):
        """Largest stable step (before the CFL factor) over all ranks, s."""
        if self._dt_stable is None:
            st = self.state
            quad, lin = self.bulk_viscosity
            self._dt_stable = self.kernels.stable_time_step(
                self.x, self.cells, self.table.params, self.table.kinds, st.mat, st.rho, st.c,
                self.L, self.eroded, quad, lin)
        return self.comm.allreduce(self._dt_stable, op=MPI.MIN)

    def sync_geometry(self):
        """Write the current nodal positions into the DOLFINx mesh and the displacement.

        The time step works on its own arrays; this runs only where DOLFINx reads the
        geometry (the UFL force path, output, user queries).
        """
        if not self._geometry_synced:
            self.mesh.geometry.x[self._geometry_node, :self.gdim] = self.x
            self.displacement.x.array[:] = (self.x - self.X0).ravel()
            self._geometry_synced = True

    # -- the step -------------------------------------------------------------------------
    def compute_internal_force(self):
        """f_int at the current state on owned nodes (ghost parts summed in)."""
        if self.backend == "ufl":
            self.sync_geometry()
            self.f_int[:] = 0.0
            self._f_hourglass[:] = 0.0
            g = self.gdim
            sigma = self.cauchy_stress()[:, :g, :g]
            self._sigma_fn.x.array.reshape(-1, g * g)[self._sigma_dofs] = sigma.reshape(-1, g * g)
            _compat.assemble_vector_into(self._force.x.array, self._force_form)
            if self.hourglass:
                zero = np.zeros(self.num_cells)
                self.kernels.internal_force(self.x, self.v, self.cells,
                                            np.zeros_like(self.state.S), zero,
                                            self._hourglass_coefficients(),
                                            self._hourglass_state, self.f_int,
                                            self._f_hourglass)
        elif not self._force_valid:
            self.f_int[:] = 0.0
            self._f_hourglass[:] = 0.0
            pressure = np.where(self.eroded, np.nan, self.state.p + self.q)
            self.kernels.internal_force(self.x, self.v, self.cells, self.state.S, pressure,
                                        self._hourglass_coefficients(), self._hourglass_state,
                                        self.f_int, self._f_hourglass)
        _compat.scatter_reverse_add(self._force)
        self._force_valid = False

    def _hourglass_coefficients(self):
        if not self.hourglass:
            return np.zeros(0)
        st = self.state
        return self.kernels.hourglass_coefficients(self.hourglass, self.table.params,
                                                   self.table.kinds, st.mat, st.rho, st.c,
                                                   self.volume)

    def cauchy_stress(self):
        """Cauchy stress per cell, bulk viscosity included; zero in eroded cells."""
        sigma = self.state.S.copy()
        pressure = self.state.p + self.q
        for i in range(3):
            sigma[:, i, i] -= pressure
        sigma[self.eroded] = 0.0
        return sigma

    def kick(self, dt):
        """v_{n+1/2} = v_{n-1/2} + dt_n (f_ext - f_int) / M, then velocity constraints."""
        self._dt_kick = dt_kick = 0.5 * dt if self._dt_prev is None else 0.5 * (dt + self._dt_prev)
        f_ext = self._no_force
        if self._external is not None:
            _compat.scatter_reverse_add(self._external)
            f_ext = self._external.x.array.reshape(-1, self.gdim)
        kernels.kick(self.v, self._v_old, self.f_int, f_ext, self._inv_mass, dt_kick,
                     self.num_owned_nodes)
        self._step_external = self._apply_bcs(self.v, self.t + 0.5 * dt, self._v_old)
        _compat.scatter_forward(self.velocity)

    def drift(self, dt):
        """x_{n+1} = x_n + dt v_{n+1/2} on all local nodes, and the step's energy terms."""
        f_ext = self._no_force if self._external is None else \
            self._external.x.array.reshape(-1, self.gdim)
        kinetic, p_hourglass, p_external = kernels.drift(
            self.x, self._x_old, self.v, self._v_old, self.mass, self._f_hourglass, f_ext,
            self.num_owned_nodes, dt)
        self._kinetic_owned = kinetic
        self._step_hourglass = self._dt_kick * p_hourglass
        self._step_external += self._dt_kick * p_external
        self._e_hourglass += self._step_hourglass
        self._w_external += self._step_external
        if self._external is not None:
            self._external.x.array[:] = 0.0
        self._geometry_synced = False

    def update_stress(self, dt):
        """Strain rate at the mid-step geometry, one constitutive update per cell and, on the
        numba path, the internal force and stable step of the new state."""
        st = self.state
        compute_force = self.backend == "numba"
        if compute_force:
            self.f_int[:] = 0.0
            self._f_hourglass[:] = 0.0
        quad, lin = self.bulk_viscosity
        elastic_hourglass = self.hourglass_stiffness == "elastic"
        inverted, first, internal_n, eroded_energy, num_eroded, dt_stable, stored = \
            self.kernels.cell_pass(
                self._x_old, self.x, self.v, self.cells, self._orientation, self.volume,
                self.cell_mass, self.table.params, self.table.kinds, st.mat, st.rho, st.e, st.S,
                st.p, st.c, st.eps_p, st.T, st.damage, st.burn, self.q, self.L, self.eroded,
                quad, lin, self.hourglass,
                0.0 if elastic_hourglass else self.hourglass_stiffness,
                elastic_hourglass, self._hourglass_state, dt,
                self._energy_dependent_eos, compute_force, self.f_int, self._f_hourglass)
        if num_eroded:
            self._e_eroded += eroded_energy
            logger.info("eroded %d cells at step %d", num_eroded, self.step_count + 1)
        # One reduction per step: the energy account and the inversion count together.
        self.energy, count = self._energy_account(internal_n, inverted)
        self._e_hourglass_stored += stored
        if count:
            # a NaN in the nodes makes every test on their cells fail: say which it is
            local = not np.isfinite(self.x).all()
            if self.comm.allreduce(local, op=MPI.LOR):
                raise FloatingPointError(
                    f"NaN/inf at step {self.step_count + 1} (t = {self.t + dt:.4e} s), first in "
                    "the FE nodal positions (from the stress or force of the step before): "
                    "reduce cfl or check the material data and loading")
            raise FloatingPointError(
                f"{count} cells inverted at step {self.step_count + 1} (t = {self.t + dt:.4e} s, "
                f"first local cell {first}): reduce the CFL factor or the loading, or enable "
                "erosion of the material")
        self._force_valid = compute_force
        self._dt_stable = dt_stable
        self.t += dt
        self.step_count += 1
        self._dt_prev = dt

    def step(self, dt):
        """One central-difference step of the solid alone."""
        self.compute_internal_force()
        self.kick(dt)
        self.drift(dt)
        self.update_stress(dt)

    # -- helpers ------------------------------------------------------------------------
    def _apply_bcs(self, v, t, v_old=None):
        """Impose velocity BCs and rigid walls; return the work of their reactions.

        The reaction on a constrained owned node is m (v_after - v_before) / dt_kick; its
        work over the step uses the mid-step velocity (v_old + v_after) / 2.
        """
        work = 0.0
        n = self.num_owned_nodes
        for bc in self.bcs:
            values = bc.values(t)
            for k, comp in enumerate(bc.components):
                before = v[bc.nodes, comp]
                v[bc.nodes, comp] = values[k]
                if v_old is not None:
                    owned = bc.nodes < n
                    nodes = bc.nodes[owned]
                    work += float(np.sum(self.mass[nodes] * (values[k] - before[owned])
                                         * 0.5 * (v_old[nodes, comp] + values[k])))
        for nodes, point, normal in self.walls:
            gap = (self.x[nodes] - point) @ normal
            vn = v[nodes] @ normal
            hit = (gap <= 0.0) & (vn < 0.0)
            v[nodes[hit]] -= vn[hit, None] * normal
            # Frictionless and plastic: the reaction removes the normal velocity vn, so its
            # work is m (-vn) (v_old . normal) / 2 (the normal velocity after is zero).
            if v_old is not None:
                owned = nodes[hit] < n
                hit_nodes = nodes[hit][owned]
                work += float(np.sum(self.mass[hit_nodes] * (-vn[hit][owned])
                                     * 0.5 * (v_old[hit_nodes] @ normal)))
        return work

    def _energy_account(self, internal_n, inverted):
        """Global energies at the start of the step just taken, and the inverted-cell count."""
        local = np.array([self._kinetic_owned, internal_n,
                          self._e_hourglass - 0.5 * self._step_hourglass
                          + self._e_hourglass_stored,
                          self._w_external - 0.5 * self._step_external,
                          self._e_eroded, inverted])
        total = np.empty_like(local)
        self.comm.Allreduce(local, total, op=MPI.SUM)
        energy = {"time": self.t, "kinetic": total[0], "internal": total[1],
                  "hourglass": total[2], "external_work": total[3], "eroded": total[4]}
        return energy, int(total[5])

    _STATE_FIELDS = ("rho", "e", "S", "p", "c", "eps_p", "T", "damage", "burn")
    _ENERGY_KEYS = ("time", "kinetic", "internal", "hourglass", "external_work", "eroded")

    def checkpoint_state(self):
        """Every array and scalar that the next step reads, as a flat dict."""
        data = {f"state_{name}": getattr(self.state, name) for name in self._STATE_FIELDS}
        data.update(x=self.x, v=self.v, q=self.q, L=self.L, volume=self.volume,
                    eroded=self.eroded, hourglass_state=self._hourglass_state,
                    hourglass_stored=np.array([self._e_hourglass_stored]),
                    scalars=np.array([self.t, self.step_count,
                                      np.nan if self._dt_prev is None else self._dt_prev,
                                      self._e_hourglass, self._w_external, self._e_eroded,
                                      self._step_hourglass, self._step_external]),
                    # the account of the last step, which energy() reads until the next one
                    energy_account=np.array([self.energy[k] for k in self._ENERGY_KEYS]))
        return data

    def restore_state(self, data):
        """Restore what :meth:`checkpoint_state` returned (same mesh, same partition)."""
        if data["x"].shape != self.x.shape or data["q"].shape != self.q.shape:
            raise ValueError(f"checkpoint has {data['x'].shape[0]} nodes and {data['q'].shape[0]} "
                             f"cells, this solid {self.x.shape[0]} and {self.num_cells}: restart "
                             "with the same mesh and number of ranks")
        for name in self._STATE_FIELDS:
            getattr(self.state, name)[...] = data[f"state_{name}"]
        self.x[:] = data["x"]
        self.v[:] = data["v"]
        self.q, self.L = data["q"].copy(), data["L"].copy()
        self.volume, self.eroded = data["volume"].copy(), data["eroded"].copy()
        if "hourglass_state" in data:
            self._hourglass_state = data["hourglass_state"].copy()
            self._e_hourglass_stored = float(data["hourglass_stored"][0])
        elif self.hourglass_stiffness:
            raise ValueError("the checkpoint lacks the stored hourglass forces that "
                             "hourglass_stiffness needs (an older dolfinx_sph wrote it): finish "
                             "the run with that version or start it anew")
        t, steps, dt_prev, e_hg, w_ext, e_er, step_hg, step_ext = data["scalars"]
        self.t, self.step_count = float(t), int(steps)
        self._dt_prev = None if np.isnan(dt_prev) else float(dt_prev)
        self._e_hourglass, self._w_external, self._e_eroded = float(e_hg), float(w_ext), float(e_er)
        self._step_hourglass, self._step_external = float(step_hg), float(step_ext)
        self.energy = {k: float(v) for k, v in zip(self._ENERGY_KEYS, data["energy_account"])}
        self._force_valid = False
        self._dt_stable = None
        self._geometry_synced = False
        self.sync_geometry()

    def total_energy_error(self, reference):
        """(E_kin + E_int + E_hourglass - W_ext) relative to a reference energy."""
        e = self.energy
        total = e["kinetic"] + e["internal"] + e["hourglass"] - e["external_work"]
        return total, (total - reference) / reference
