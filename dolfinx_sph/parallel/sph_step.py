"""Distributed SPH: the serial :class:`~dolfinx_sph.sph.SPHSolver` on owned + ghost particles.

One step (the serial solver's three stages, with the ghost traffic between them)::

    dt = min over ranks of the stable step
    compute_forces()        owned accelerations from owned + ghost neighbours
    kick_drift(dt)          owned v and x
    refresh x, v            ghost positions and velocities; when the skin is used up:
                            rebalance (if max/mean > threshold) or migrate, new ghost plan
                            (the force pass's x, v travel with the particles)
    update_material(dt)     owned rho, e, h, S, p, c from owned + ghost neighbours
    update rho, h, p, c, S  the ghost fields the next force pass reads

Rates of ghosts are never computed; ghosts are overwritten from their owners.  Particles keep
their global ids (``gid``) through migration, so results can be compared by id for any
number of ranks.  The serial solver's own reordering is replaced by a cell sort of the owned
particles at every ghost-plan rebuild (the plan must know where each particle is).
"""

import functools
import logging

import numpy as np
from mpi4py import MPI

from dolfinx_sph.parallel._collective import ranks_where
from dolfinx_sph.parallel.distributed import DistributedParticles
from dolfinx_sph.sph import SUPPORT, ParticleSet, SPHSolver, cell_sort_order
from dolfinx_sph.sph.solver import checkpoint_particles

logger = logging.getLogger(__name__)

#: Ghost fields refreshed after the drift (the kinematic pass reads them).
MOTION_FIELDS = ("x", "v")
#: Per-particle arrays of the solver that the layer carries through a re-plan between the
#: force pass and the material update: the accelerations (owned), the force pass's
#: positions and velocities (owned and ghosts: the pair work is evaluated at them) and the
#: friction cut of a contact (owned; SPHSolver.friction_cut).
CARRIED = ("acc", "x_force", "v_force", "friction_cut")
#: Ghost fields refreshed after the material update (the force pass reads them; e enters
#: the artificial conductivity).
MATERIAL_FIELDS = ("rho", "h", "e", "p", "c", "S")


class DistributedSPH:
    """SPH on all ranks of a communicator: decomposition, ghosts and the serial rate kernels.

    Args:
        comm: MPI communicator.
        particles: ParticleSet with this rank's initial particles (any split over the ranks,
            e.g. all on rank 0 and none elsewhere); its ghosts are ignored.
        table: MaterialTable the particles' ``mat`` ids refer to.
        threshold: rebalance when the largest owned count exceeds this times the mean.
        skin_factor: skin of the ghost plan and of the neighbour list, in units of the
            largest h.
        reorder: sort the owned particles by cell at every ghost-plan rebuild.
        **options: the other keyword options of :class:`~dolfinx_sph.sph.SPHSolver`.

    Attributes:
        solver: this rank's SPHSolver (``solver.ps`` holds owned then ghost particles).
        layer: the :class:`~dolfinx_sph.parallel.distributed.DistributedParticles` below it.

    Raises:
        ValueError: on every rank, when the solver rejects the particles of some rank.
    """

    def __init__(self, comm, particles, table, *, threshold=1.2, skin_factor=0.3, reorder=True,
                 **options):
        self.comm = comm
        n = particles.n_owned
        fields = {name: arr[:n] for name, arr in particles.fields().items()}
        for name in CARRIED:
            fields[name] = np.zeros((n, particles.dim))
        sort = functools.partial(_cell_order, skin_factor=skin_factor) if reorder else None
        self._layer_options = dict(support=SUPPORT, skin_factor=skin_factor,
                                   threshold=threshold, sort=sort)
        self.layer = DistributedParticles(comm, fields, **self._layer_options)
        ps = ParticleSet.from_fields(self.layer.fields, n_owned=self.layer.n_owned,
                                     eta=particles.eta)
        error = None
        try:
            self.solver = SPHSolver(ps, table, skin_factor=skin_factor, reorder=False,
                                    **options)
        except ValueError as err:
            error = str(err)
        bad = ranks_where(comm, error is not None)
        if bad:
            raise ValueError(f"DistributedSPH: the solver rejected the particles of rank(s) "
                             f"{bad}" + (f": {error}" if error else ""))
        self.solver.has_strength = comm.allreduce(self.solver.has_strength, op=MPI.LOR)
        self._rebuilt = False
        self.layer.adopt(self._storage())

    @property
    def time(self):
        """Current time, s."""
        return self.solver.time

    def step(self, dt=None):
        """One step on all ranks (collective); returns the dt used.

        Args:
            dt: time step, s (default: :meth:`stable_dt`).
        """
        if dt is None:
            dt = self.stable_dt()
        self.compute_forces()
        self.kick_drift(dt)
        self.update_material(dt)
        return dt

    # The three stages of step(), for a driver that interleaves other parts (the FE solid
    # and its coupling) between them; same arguments as the serial SPHSolver's.
    def compute_forces(self, *, sources=None, sources_only=False):
        """Owned accelerations from owned + ghost neighbours; reactions on the sources
        (``sources_only``: see :meth:`SPHSolver.compute_forces`)."""
        return self.solver.compute_forces(sources=sources, sources_only=sources_only)

    def kick_drift(self, dt, *, dt_kick=None):
        """Owned v and x, then the ghost positions and velocities (collective)."""
        solver = self.solver
        solver.kick_drift(dt, dt_kick=dt_kick)
        no = self.layer.n_owned
        x_force, v_force = solver.force_state()
        self.layer.owned("acc")[:] = solver.acc
        self.layer.owned("x_force")[:] = x_force[:no]
        self.layer.owned("v_force")[:] = v_force[:no]
        friction = solver.friction_cut is not None
        if friction:
            self.layer.owned("friction_cut")[:] = solver.friction_cut
        self._rebuilt = self.layer.refresh(MOTION_FIELDS)
        if self._rebuilt:
            solver.ps.set_fields(self.layer.fields, n_owned=self.layer.n_owned)
            self.layer.adopt(self._storage())
            solver.invalidate_neighbours()
            solver.set_force_state(
                self.layer.fields["x_force"], self.layer.fields["v_force"],
                friction_cut=self.layer.fields["friction_cut"] if friction else None)

    def update_material(self, dt, *, sources=None):
        """Owned rho, e, h, S, p, c, then the ghosts' material fields (collective)."""
        solver = self.solver
        solver.update_material(dt, sources=sources)
        if self._rebuilt:
            solver.acc[:] = self.layer.owned("acc")
        self.layer.update_ghosts(MATERIAL_FIELDS)

    def run(self, n_steps, *, dt=None):
        """Take ``n_steps`` steps (collective); returns the time reached."""
        for _ in range(n_steps):
            self.step(dt)
        if self.comm.rank == 0:
            logger.info("DistributedSPH: %d steps to t = %.4e s; %s", n_steps, self.time,
                        self.layer.counters)
        return self.time

    def stable_dt(self):
        """Smallest stable step over all ranks' owned particles, s (collective)."""
        local = self.solver.stable_dt() if self.layer.n_owned else np.inf
        return self.comm.allreduce(local, op=MPI.MIN)

    def momentum(self):
        """Total linear momentum, (dim,) kg m/s (collective)."""
        ps = self.solver.ps
        return self.layer.global_sum(ps.m[: ps.n_owned, None] * ps.v[: ps.n_owned])

    def kinetic_energy(self):
        """Total kinetic energy, J (per metre depth in 2-D) (collective)."""
        return self.comm.allreduce(self.solver.kinetic_energy(), op=MPI.SUM)

    def internal_energy(self):
        """Total internal energy, J (collective)."""
        return self.comm.allreduce(self.solver.internal_energy(), op=MPI.SUM)

    def gather(self, names, *, root=0):
        """Owned particle fields of all ranks on ``root``, sorted by global id (collective)."""
        return self.layer.gather(names, root=root)

    def checkpoint_state(self):
        """This rank's owned particles and the solver's scalars (see
        :meth:`SPHSolver.checkpoint_state`)."""
        return self.solver.checkpoint_state()

    def restore_state(self, data):
        """Restore this rank's part of a checkpoint (collective): the owned particles of
        every rank's file are decomposed and given ghosts anew, their accelerations with
        them."""
        dim = self.solver.ps.dim
        fields = checkpoint_particles(data)
        n = len(fields["x"])
        # the force-pass arrays are made anew by the next step
        fields.update({name: np.zeros((n, dim)) for name in CARRIED if name not in fields})
        self.layer = DistributedParticles(self.comm, fields, **self._layer_options)
        layer_fields = dict(self.layer.fields, acc=self.layer.owned("acc"))
        self.solver.restore_state(data, fields=layer_fields)
        self._rebuilt = False
        self.layer.adopt(self._storage())

    def _storage(self):
        """The ParticleSet's arrays plus the carried solver arrays, as the layer's storage."""
        return dict(self.solver.ps.fields(), **{name: self.layer.fields[name] for name in CARRIED})


def _cell_order(x, h, *, skin_factor):
    """Permutation sorting particles by their neighbour-search cell."""
    return cell_sort_order(x, h, len(x), skin=skin_factor * float(h.max(initial=0.0)))
