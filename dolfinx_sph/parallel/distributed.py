"""Distributed particle fields: decomposition, migration, ghosts and rebalancing over time.

:class:`DistributedParticles` keeps one rank's owned particles (first ``n_owned`` entries) and
its ghosts (after them) in a dict of arrays, and decides collectively, once per step, what has
to be redone:

- ``rebuild`` (new ghost plan) when some particle may have come within the kernel support of
  a particle it was not listed with: any particle moved more than half the skin, or the
  smoothing lengths grew by more than the skin allows (the criterion of the serial Verlet list);
- before a rebuild, a rebalance (new RCB tree) when ``max/mean`` owned count exceeds the
  threshold, else a migration when a particle left its rank's box;
- otherwise only the ghost copies of the named fields are refreshed along the old plan.
"""

import logging

import numpy as np
from mpi4py import MPI

from dolfinx_sph.parallel._collective import check_positions
from dolfinx_sph.parallel.ghosts import attach_ghosts, ghost_exchange, update_ghosts
from dolfinx_sph.parallel.migration import load_imbalance, migrate
from dolfinx_sph.parallel.rcb import rcb_decompose

logger = logging.getLogger(__name__)


class DistributedParticles:
    """One rank's share of a particle set, with ghosts within one kernel support (+ skin).

    Args:
        comm: MPI communicator.
        fields: dict name -> array of this rank's initial particles (any split over the
            ranks, e.g. all on rank 0); must hold the positions and the global ids.
        support: kernel support in units of h: particles i, j interact when
            ``r_ij < support * (h_i + h_j) / 2``.
        skin_factor: extra reach of the ghost plan as a fraction of the largest h; the
            plan is reused while no particle moved more than half of it.
        threshold: rebalance when the largest owned count exceeds ``threshold`` times the mean.
        position: name of the (N, dim) position field.
        smoothing: name of the (N,) smoothing-length field.
        ids: name of the (N,) int64 global-id field.
        sort: optional ``sort(x, h) -> order``, a permutation of the owned particles applied
            at every plan rebuild (e.g. by cell, for memory locality).

    Attributes:
        fields: dict name -> (n_owned + n_ghost, ...) array, owned particles first.
        decomposition: the current :class:`~dolfinx_sph.parallel.rcb.RCBDecomposition`.
        plan: the current :class:`~dolfinx_sph.parallel.ghosts.GhostPlan`.
        counters: dict of how often each operation ran (``rebalance``, ``migrate``,
            ``rebuild``).
    """

    def __init__(self, comm, fields, *, support, skin_factor=0.3, threshold=1.2, position="x",
                 smoothing="h", ids="gid", sort=None):
        if not (np.isfinite(threshold) and threshold >= 1.0):
            raise ValueError("DistributedParticles: threshold must be a finite number >= 1, "
                             f"got {threshold}")
        if not (np.isfinite(skin_factor) and skin_factor >= 0.0):
            raise ValueError("DistributedParticles: skin_factor must be finite and >= 0, "
                             f"got {skin_factor}")
        missing = sorted({position, smoothing, ids} - set(fields))
        if missing:
            raise ValueError(f"DistributedParticles: fields lack {missing}")
        self.comm = comm
        self.support = float(support)
        self.skin_factor = float(skin_factor)
        self.threshold = float(threshold)
        self.position = position
        self.smoothing = smoothing
        self.ids = ids
        self.sort = sort
        self.counters = {"rebalance": 0, "migrate": 0, "rebuild": 0}
        self.decomposition = None
        self.plan = None
        self.fields = {k: np.asarray(v) for k, v in fields.items()}
        self._n_owned = len(self.fields[position])
        self._skin = 0.0
        self._radius = 0.0
        self._x_ref = None
        self._h_ref = None
        self._rebalance()
        self._rebuild()

    @property
    def n_owned(self):
        """Number of particles this rank owns."""
        return self._n_owned

    @property
    def n_ghost(self):
        """Number of ghosts on this rank."""
        return self.plan.n_ghost

    @property
    def radius(self):
        """Reach of the current ghost plan: support times the largest h, plus the skin."""
        return self._radius

    def owned(self, name):
        """View of the owned entries of a field."""
        return self.fields[name][: self._n_owned]

    def refresh(self, names):
        """Bring the ghosts up to date after the owned particles moved (collective).

        Rebuilds the ghost plan (after a rebalance or migration when due) if the skin is used
        up; otherwise re-sends the named fields along the current plan.  The positions and
        smoothing lengths are always among the re-sent fields.

        Args:
            names: fields whose ghost copies must be current, the same on every rank.

        Returns:
            True when the plan was rebuilt (particle order and counts may have changed, so
            neighbour lists over owned + ghost particles must be rebuilt too).
        """
        if self._skin_used_up():
            if load_imbalance(self.comm, self._n_owned) > self.threshold:
                self._rebalance()
            self._rebuild()
            return True
        names = sorted(set(names) | {self.position, self.smoothing})
        update_ghosts(self.plan, self.fields, names)
        return False

    def adopt(self, fields):
        """Use other arrays with the same content as storage (e.g. those of a ParticleSet).

        Args:
            fields: dict name -> (n_owned + n_ghost, ...) array holding every current field.

        Raises:
            ValueError: a field is missing or has the wrong length.
        """
        n = self.plan.n_total
        wrong = sorted(k for k in self.fields if k not in fields or len(fields[k]) != n)
        if wrong:
            raise ValueError(f"DistributedParticles.adopt: fields {wrong} missing or not of "
                             f"length {n}")
        self.fields = {k: fields[k] for k in self.fields}

    def update_ghosts(self, names):
        """Re-send the named fields to the ghosts along the current plan (collective)."""
        update_ghosts(self.plan, self.fields, names)

    def global_sum(self, values):
        """Sum over all ranks of an owned-entries quantity (collective).

        Args:
            values: (n_owned, ...) array.

        Returns:
            The array of per-component sums (``values.shape[1:]``), the same on every rank.
        """
        local = np.ascontiguousarray(np.asarray(values, dtype=np.float64).sum(axis=0))
        total = np.empty_like(local)
        self.comm.Allreduce(local, total, op=MPI.SUM)
        return total

    def gather(self, names, *, root=0):
        """Owned entries of the named fields from all ranks, sorted by global id (collective).

        Args:
            names: fields to gather.
            root: rank that receives the result.

        Returns:
            dict name -> array of all particles on ``root``; None on the other ranks.
        """
        ids = self.comm.gather(self.owned(self.ids), root=root)
        parts = {name: self.comm.gather(self.owned(name), root=root) for name in names}
        if self.comm.rank != root:
            return None
        order = np.argsort(np.concatenate(ids), kind="stable")
        return {name: np.concatenate(parts[name])[order] for name in names}

    def _skin_used_up(self):
        """Whether some particle may now reach one that is not in the plan (collective).

        A NaN or infinite position or h counts as used up, so the rebuild reports it.
        """
        x = self.owned(self.position)
        h = self.owned(self.smoothing)
        drift = np.zeros(2)
        if self._n_owned:
            drift[0] = np.sqrt(np.max(np.sum((x - self._x_ref) ** 2, axis=1)))
            drift[1] = np.max(h - self._h_ref)
        drift[~np.isfinite(drift)] = np.inf
        self.comm.Allreduce(MPI.IN_PLACE, drift, op=MPI.MAX)
        return 2.0 * drift[0] + self.support * max(drift[1], 0.0) > self._skin

    def _rebalance(self):
        """New RCB tree of the owned particles, then migration to it."""
        self.decomposition = rcb_decompose(self.comm, self.owned(self.position))
        self.counters["rebalance"] += 1
        self._migrate()
        imbalance = load_imbalance(self.comm, self._n_owned)
        if self.comm.rank == 0:
            logger.info("DistributedParticles: rebalanced over %d ranks, imbalance %.3f",
                        self.comm.size, imbalance)

    def _migrate(self):
        """Send owned particles to the rank whose box holds them; drop the ghosts."""
        self.fields = migrate(self.comm, self.decomposition, self.fields,
                              n_owned=self._n_owned, position=self.position)
        self._n_owned = len(self.fields[self.position])
        self.counters["migrate"] += 1

    def _rebuild(self):
        """Migrate if a particle left its box, then plan and attach the ghosts anew."""
        x, _, _ = check_positions(self.comm, self.owned(self.position), "DistributedParticles")
        left = np.any(self.decomposition.owner_of(x) != self.comm.rank)
        if self.comm.allreduce(bool(left), op=MPI.LOR):
            self._migrate()
        owned = {k: v[: self._n_owned] for k, v in self.fields.items()}
        if self.sort is not None:
            order = self.sort(owned[self.position], owned[self.smoothing])
            owned = {k: v[order] for k, v in owned.items()}
        h = owned[self.smoothing]
        h_max = self.comm.allreduce(float(h.max()) if len(h) else 0.0, op=MPI.MAX)
        self._skin = self.skin_factor * h_max
        self._radius = self.support * h_max + self._skin
        self.plan = ghost_exchange(self.comm, owned, self._radius, position=self.position)
        self.fields = attach_ghosts(self.plan, owned)
        self._x_ref = self.owned(self.position).copy()
        self._h_ref = self.owned(self.smoothing).copy()
        self.counters["rebuild"] += 1
