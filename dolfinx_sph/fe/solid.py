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
from dolfinx_sph.materials import (Material, MaterialState, MaterialTable, eos_update,
                                   longitudinal_wave_speed, update_points)
from dolfinx_sph.materials.layout import EOS_LINEAR, KIND_EOS, KIND_STRENGTH, STRENGTH_NONE

logger = logging.getLogger(__name__)

# LS-DYNA's default bulk-viscosity coefficients (quadratic, linear): LS-DYNA Keyword
# User's Manual, *CONTROL_BULK_VISCOSITY (Q1 = 1.5, Q2 = 0.06).
DEFAULT_BULK_VISCOSITY = (1.5, 0.06)
# Viscous hourglass coefficient, LS-DYNA's default QH = 0.1 (*CONTROL_HOURGLASS).
DEFAULT_HOURGLASS = 0.1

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
        bulk_viscosity: (quadratic, linear) artificial bulk viscosity coefficients.
        backend: "numba" (fast kernels) or "ufl" (DOLFINx assembly of
            ``inner(sigma, grad(w)) * dx``, the reference path users extend).
    """

    def __init__(self, mesh, material, *, cell_tags=None, hourglass=DEFAULT_HOURGLASS,
                 bulk_viscosity=DEFAULT_BULK_VISCOSITY, backend="numba"):
        if backend not in ("numba", "ufl"):
            raise ValueError(f"backend must be 'numba' or 'ufl', got {backend!r}")
        if hourglass < 0:
            raise ValueError(f"hourglass coefficient must be >= 0, got {hourglass}")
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

        self._dN = kernels.reference_gradients(self.cell_name)
        self._weight = kernels.reference_volume(self.cell_name)
        self._hourglass_base = kernels.hourglass_base_vectors(self.cell_name)
        self.hourglass = float(hourglass) if self._hourglass_base.size else 0.0

        self.velocity = dolfinx.fem.Function(self.V, name="velocity")
        self.displacement = dolfinx.fem.Function(self.V, name="displacement")
        self._force = dolfinx.fem.Function(self.V)
        self.v = self.velocity.x.array.reshape(-1, self.gdim)
        self.f_int = self._force.x.array.reshape(-1, self.gdim)
        # Forces that other stages (coupling, loads) add each step; zeroed after use.
        self.f_ext = np.zeros((self.num_nodes, self.gdim))
        self._f_hourglass = np.zeros((self.num_nodes, self.gdim)) if self.hourglass else None

        self.table, mat_ids = self._material_ids(material, cell_tags)
        self._has_strength = bool(np.any(self.table.kinds[:, KIND_STRENGTH] != STRENGTH_NONE))
        self._energy_dependent_eos = bool(np.any(self.table.kinds[:, KIND_EOS] != EOS_LINEAR))

        self.volume0 = kernels.signed_volumes(self.x, self.cells, self._dN, self._weight)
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

        self.bcs = []
        self.t = 0.0
        self.step_count = 0
        self._dt_prev = None
        self.energy = {"time": 0.0, "kinetic": 0.0, "internal": 0.0, "hourglass": 0.0,
                       "external_work": 0.0, "eroded": 0.0}
        self._e_hourglass = 0.0
        self._w_external = 0.0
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

    def stable_time_step(self):
        """Largest stable step (before the CFL factor) over all ranks, s."""
        c = longitudinal_wave_speed(self.table.params, self.table.kinds, self.state.mat,
                                    self.state.rho, self.state.c)
        length = kernels.critical_lengths(self.x, self.cells, self._dN)
        quad, lin = self.bulk_viscosity
        trace = np.minimum(np.trace(self.L, axis1=1, axis2=2), 0.0)
        damp = lin * c + quad * length * np.abs(trace)
        dt = length / (damp + np.sqrt(damp**2 + c**2))
        dt = dt[~self.eroded]
        return self.comm.allreduce(float(dt.min()) if dt.size else np.inf, op=MPI.MIN)

    # -- the step -------------------------------------------------------------------------
    def compute_internal_force(self):
        """f_int (owned and ghost nodes, ghost parts added in) at the current state."""
        sigma = self.cauchy_stress()
        self.f_int[:] = 0.0
        if self.backend == "numba":
            kernels.internal_force(self.x, self.cells, self._dN, self._weight, sigma, self.f_int)
        else:
            self.mesh.geometry.x[self._geometry_node, :self.gdim] = self.x
            g = self.gdim
            self._sigma_fn.x.array.reshape(-1, g * g)[self._sigma_dofs] = \
                sigma[:, :g, :g].reshape(-1, g * g)
            _compat.assemble_vector_into(self._force.x.array, self._force_form)
        if self.hourglass:
            self._f_hourglass[:] = 0.0
            c = longitudinal_wave_speed(self.table.params, self.table.kinds, self.state.mat,
                                        self.state.rho, self.state.c)
            exponent = (self.gdim - 1) / self.gdim
            coefficient = (self.hourglass * self.state.rho * c * self.volume**exponent
                           / 2 ** (self.gdim - 1))
            coefficient[self.eroded] = 0.0
            kernels.hourglass_force(self.x, self.v, self.cells, self._dN, self._hourglass_base,
                                    coefficient, self._f_hourglass)
            self.f_int += self._f_hourglass
        _compat.scatter_reverse_add(self._force)

    def cauchy_stress(self):
        """Cauchy stress per cell, bulk viscosity included; zero in eroded cells."""
        sigma = self.state.S.copy()
        pressure = self.state.p + self.q
        for i in range(3):
            sigma[:, i, i] -= pressure
        sigma[self.eroded] = 0.0
        return sigma

    def kick(self, dt):
        """v_{n+1/2} = v_{n-1/2} + dt_n (f_ext - f_int) / M, then velocity BCs."""
        dt_kick = 0.5 * dt if self._dt_prev is None else 0.5 * (dt + self._dt_prev)
        v_old = self.v[:self.num_owned_nodes].copy()
        n = self.num_owned_nodes
        net = self.f_ext[:n] - self.f_int[:n]
        self.v[:n] += dt_kick * net * self._inv_mass[:n, None]
        v_free = self.v[:n].copy()
        self._apply_bcs(self.v, self.t + 0.5 * dt)
        reaction = (self.v[:n] - v_free) * self.mass[:n, None] / dt_kick
        v_mid = 0.5 * (v_old + self.v[:n])
        external = self.f_ext[:n] + reaction
        self._w_external += dt_kick * float(np.sum(external * v_mid))
        if self.hourglass:
            self._e_hourglass += dt_kick * float(np.sum(self._f_hourglass[:n] * v_mid))
        self._kinetic_owned = 0.5 * float(np.sum(self.mass[:n, None] * v_mid**2))
        _compat.scatter_forward(self.velocity)
        self.f_ext[:] = 0.0

    def drift(self, dt):
        """x_{n+1} = x_n + dt v_{n+1/2} (all local nodes; the mesh geometry follows)."""
        self._x_old = self.x.copy()
        self.x += dt * self.v
        self.displacement.x.array[:] = (self.x - self.X0).ravel()
        self.mesh.geometry.x[self._geometry_node, :self.gdim] = self.x

    def update_stress(self, dt):
        """Strain rate at the mid-step geometry, then one constitutive update per cell."""
        st = self.state
        internal_n = float(np.sum(self.cell_mass[~self.eroded] * st.e[~self.eroded]))
        x_mid = 0.5 * (self._x_old + self.x)
        signed = np.empty(self.num_cells)
        kernels.velocity_gradient(x_mid, self.x, self.v, self.cells, self._dN, self._weight,
                                  self.L, signed)
        oriented = signed * self._orientation
        inverted = oriented <= 0.0
        if inverted.any():
            raise FloatingPointError(
                f"{int(inverted.sum())} cells inverted at step {self.step_count + 1} "
                f"(t = {self.t + dt:.4e} s, first local cell {int(np.flatnonzero(inverted)[0])}): "
                "reduce the CFL factor or the loading, or enable erosion of the material")
        dV = oriented - self.volume
        self.volume = oriented
        st.rho[:] = self.cell_mass / self.volume
        self.q = self._bulk_viscosity()
        p_old = st.p.copy()
        st.e -= (p_old + self.q) * dV / self.cell_mass
        update_points(self.table.params, self.table.kinds, st.mat, self.L, dt, st.rho, st.e,
                      st.S, st.p, st.c, st.eps_p, st.T, st.damage, st.burn)
        # Trapezoidal pressure work: correct the predictor with the new pressure.
        st.e -= 0.5 * (st.p - p_old) * dV / self.cell_mass
        if self._energy_dependent_eos:
            eos_update(self.table.params, self.table.kinds, st.mat, st.rho, st.e, st.burn,
                       st.p, st.c)
            # Failed points carry no tension (damage only grows where failure is modelled).
            np.maximum(st.p, 0.0, out=st.p, where=st.damage >= 1.0)
        self._erode()
        self.energy = self._energy_account(internal_n)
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
    def _apply_bcs(self, v, t):
        for bc in self.bcs:
            values = bc.values(t)
            for k, comp in enumerate(bc.components):
                v[bc.nodes, comp] = values[k]

    def _bulk_viscosity(self):
        quad, lin = self.bulk_viscosity
        if quad == 0.0 and lin == 0.0:
            return np.zeros(self.num_cells)
        trace = np.trace(self.L, axis1=1, axis2=2)
        length = self.volume ** (1.0 / self.gdim)
        compress = trace < 0.0
        q = self.state.rho * length * (quad * length * trace**2 - lin * self.state.c * trace)
        return np.where(compress, q, 0.0)

    def _erode(self):
        if not self._has_strength:
            return
        failed = (self.state.damage >= 1.0) & ~self.eroded
        if failed.any():
            self._e_eroded += float(np.sum(self.cell_mass[failed] * self.state.e[failed]))
            self.eroded |= failed
            logger.info("eroded %d cells at step %d", int(failed.sum()), self.step_count + 1)

    def _energy_account(self, internal_n):
        local = np.array([self._kinetic_owned, internal_n, self._e_hourglass, self._w_external,
                          self._e_eroded])
        total = np.empty_like(local)
        self.comm.Allreduce(local, total, op=MPI.SUM)
        return {"time": self.t, "kinetic": total[0], "internal": total[1],
                "hourglass": total[2], "external_work": total[3], "eroded": total[4]}

    _STATE_FIELDS = ("rho", "e", "S", "p", "c", "eps_p", "T", "damage", "burn")

    def checkpoint_state(self):
        """Every array and scalar that the next step reads, as a flat dict."""
        data = {f"state_{name}": getattr(self.state, name) for name in self._STATE_FIELDS}
        data.update(x=self.x, v=self.v, q=self.q, L=self.L, volume=self.volume,
                    eroded=self.eroded,
                    scalars=np.array([self.t, self.step_count,
                                      np.nan if self._dt_prev is None else self._dt_prev,
                                      self._e_hourglass, self._w_external, self._e_eroded]))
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
        t, steps, dt_prev, e_hg, w_ext, e_er = data["scalars"]
        self.t, self.step_count = float(t), int(steps)
        self._dt_prev = None if np.isnan(dt_prev) else float(dt_prev)
        self._e_hourglass, self._w_external, self._e_eroded = float(e_hg), float(w_ext), float(e_er)
        self.displacement.x.array[:] = (self.x - self.X0).ravel()
        self.mesh.geometry.x[self._geometry_node, :self.gdim] = self.x

    def total_energy_error(self, reference):
        """(E_kin + E_int + E_hourglass - W_ext) relative to a reference energy."""
        e = self.energy
        total = e["kinetic"] + e["internal"] + e["hourglass"] - e["external_work"]
        return total, (total - reference) / reference
