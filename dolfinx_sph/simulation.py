"""The time loop: one central-difference step for the FE solid, the SPH particles and the
couplings between them, with one dt for everything.

The step reads top-down like the box in the design (stages a scene lacks are skipped):

    dt       = min(cfl * FE critical step, SPH stable step)
    FE       : f_int at the current configuration
    coupling : active facets -> matching degree -> virtual particles (x_n, v_{n-1/2}, sigma_n)
    SPH      : rates of the real particles from real + virtual neighbours, reactions on
               the virtual particles
    coupling : f_coupling = N^T f_virtual -> the solid's external force
    update   : v_half += dt (f_ext + f_coupling - f_int) / M ; x += dt v_half (both sides)
    contact  : points found behind master facets pushed back onto them (the couplings
               that correct: master-slave, FE-FE, a matching coupling's push_back)
    FE, SPH  : strain rate -> one constitutive update per quadrature point and particle
               (the particles see the virtual particles moved with the mesh)
"""

import logging
import os
import time

import numpy as np
from mpi4py import MPI

logger = logging.getLogger(__name__)

#: Default CFL factor: a safety margin of 10 % on the element-eigenvalue estimate.
DEFAULT_CFL = 0.9
#: Prefix of a checkpoint's entries that belong to the caller (``save_checkpoint(extra=)``).
_EXTRA = "extra_"


def validate_cfl(cfl):
    """Raise unless 0 < cfl < 1 (the central-difference step is unstable at and above 1)."""
    if not 0.0 < cfl < 1.0:
        raise ValueError(f"cfl must be in (0, 1), got {cfl}: the central-difference scheme is "
                         "unstable at and above the critical step; use e.g. cfl=0.9")


def _merge_sources(parts):
    """One Sources object from several couplings' (None where a coupling made none)."""
    from dolfinx_sph.sph import Sources
    parts = [p for p in parts if p is not None and len(p)]
    if len(parts) <= 1:
        return parts[0] if parts else None
    cat = {name: np.concatenate([getattr(p, name) for p in parts])
           for name in ("x", "v", "m", "rho", "h", "c", "p", "S")}
    gated = [p for p in parts if p.face is not None]
    # the consistency factor needs every source's normal, which a tied part of a gated
    # set cannot keep (its zero normal is what keeps it ungated): off for such a mix
    consistent = all(p.consistent for p in parts) and len(gated) in (0, len(parts))
    if gated:
        # a tied coupling's sources get a zero normal: never gated
        for name in ("face", "normal"):
            cat[name] = np.concatenate([getattr(p, name) if p.face is not None
                                        else np.zeros_like(p.x) for p in parts])
        cat["reach"] = gated[0].reach
        # (Simulation allows one friction for the contacts; tied parts, with zero
        # normals, take no cap)
        cat["friction"] = next((p.friction for p in gated if p.friction is not None), None)
    elif consistent:
        cat["normal"] = np.concatenate([p.normal for p in parts])
    return Sources(**cat, want_energy=any(p.energy is not None for p in parts),
                   consistent=consistent)


def _pair_with_force_pass(moved, merged, force_parts, force_merged):
    """Mark the merged moved sources as the moved copy of the merged force-pass sources
    when every part is the moved copy of the part used in that pass."""
    if merged is None or merged is force_merged or force_merged is None:
        return
    kept = [p for p in moved if p is not None and len(p)]
    used = [p for p in force_parts if p is not None and len(p)]
    if len(kept) == len(used) and all(k.previous is u for k, u in zip(kept, used)):
        merged.previous = force_merged


def _hand_back_energy(parts, merged):
    """Give each coupling's kinematic sources their share of the merged sources' energy."""
    if merged is None or merged.energy is None:
        return
    start = 0
    for part in parts:
        if part is None or not len(part):
            continue
        if part is not merged and part.energy is not None:
            part.energy[:] = merged.energy[start:start + len(part)]
        start += len(part)


def _prefixed(state, prefix):
    """The entries of a checkpoint that one part wrote under ``prefix``, without it."""
    return {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}


class Simulation:
    """Drives the explicit step of the parts of a scene.

    Args:
        solid: An :class:`~dolfinx_sph.fe.ExplicitSolid` (or None).
        particles: An :class:`~dolfinx_sph.sph.SPHSolver` (serial) or
            :class:`~dolfinx_sph.parallel.DistributedSPH` (or None).
        couplings: Couplings between them (e.g.
            :class:`~dolfinx_sph.coupling.MatchingDegreeCoupling`); none: no coupling work.
        cfl: Fraction of the FE critical time step, in (0, 1); the particles' stable step
            carries the SPH solver's own Courant number.
        dt_collapse: The run stops when dt falls below this fraction of its first value.
    """

    def __init__(self, *, solid=None, particles=None, couplings=None, cfl=DEFAULT_CFL,
                 dt_collapse=1e-3):
        validate_cfl(cfl)
        if solid is None and particles is None:
            raise ValueError("a Simulation needs a part to integrate: pass solid=... and/or "
                             "particles=...")
        self.solid = solid
        self.particles = particles
        self.couplings = list(couplings) if couplings is not None else []
        for coupling in self.couplings:
            if coupling.solid is not solid or getattr(coupling, "particles", particles) \
                    is not particles:
                raise ValueError(f"{type(coupling).__name__} couples another solid or particle "
                                 "set: build the couplings on this Simulation's parts")
        if solid is not None and particles is not None:
            # the coupled account pairs the FE's t_n with the particles' force-pass instant
            getattr(particles, "solver", particles).account_at_force = True
        self._virtual = [c for c in self.couplings if hasattr(c, "make_sources")]
        # one force pass serves every coupling's virtual particles: one friction law for
        # the contacts (a tied coupling's virtual particles take no cap)
        frictions = {c.friction for c in self._virtual if getattr(c, "mode", None) == "contact"}
        if len(frictions) > 1:
            raise ValueError(f"contact couplings with friction {sorted(frictions, key=str)}: "
                             "the contacts of one scene share one friction law; give them "
                             "the same friction")
        if len(self._virtual) > 1 and any(getattr(c, "transfer", None) == "foot"
                                          for c in self._virtual):
            # the particles' resultants and frames are per particle, over all sources
            raise ValueError("a coupling with transfer='foot' must be the scene's only "
                             "virtual-particle coupling: give the others another transfer "
                             "or merge their facets into one coupling")
        self._corrections = [c for c in self.couplings if hasattr(c, "correct")]
        self._forcing = [c for c in self.couplings if hasattr(c, "add_forces")]
        self.cfl = float(cfl)
        self.dt_collapse = float(dt_collapse)
        self.comm = solid.comm if solid is not None else getattr(particles, "comm",
                                                                  MPI.COMM_WORLD)
        if particles is not None and not hasattr(particles, "comm") and self.comm.size > 1:
            raise ValueError("a serial SPHSolver under MPI: wrap the particles in "
                             "dolfinx_sph.parallel.DistributedSPH")
        self.dt0 = None
        self.wall_time = 0.0
        self.coupling_work = 0.0
        self.timings = {"fe": 0.0, "sph": 0.0, "coupling": 0.0}
        self._t = 0.0
        self._steps = 0
        self._dt_prev = None
        self._force_sources = ([], None)
        self._step_coupling_work = 0.0

    @property
    def t(self):
        """Current time, s."""
        return self.solid.t if self.solid is not None else self._t

    @property
    def step_count(self):
        """Number of steps taken."""
        return self.solid.step_count if self.solid is not None else self._steps

    def stable_time_step(self):
        """Smallest stable step of every part (cfl times the FE critical step), s."""
        dt = np.inf
        if self.solid is not None:
            dt = self.cfl * self.solid.stable_time_step()
        if self.particles is not None:
            sph = self.particles.stable_dt()
            dt = min(dt, sph if hasattr(self.particles, "comm")
                     else self.comm.allreduce(sph, op=MPI.MIN))
        return dt

    def step(self, dt):
        """One explicit step of size dt."""
        solid, sph = self.solid, self.particles
        clock = time.perf_counter
        t0 = clock()
        if solid is not None:
            solid.compute_internal_force()
            for coupling in self._forcing:
                coupling.add_forces()
        t1 = clock()
        self.timings["fe"] += t1 - t0
        if sph is not None:
            self._particle_forces()
            t2 = clock()
            if solid is not None:
                # The solid kicks over (dt_prev + dt)/2 (central differences with a variable
                # step, dt/2 at the start); the particles must take the same interval, or
                # an interface pair force would give the two sides different impulses.
                dt_kick = 0.5 * dt if self._dt_prev is None else 0.5 * (dt + self._dt_prev)
                self._kick_particles(dt, dt_kick)
            else:
                sph.kick_drift(dt)
            self.timings["sph"] += clock() - t2
        t3 = clock()
        if solid is not None:
            v_before = solid.v.copy() if self._virtual else None
            solid.kick(dt)
            if self._virtual:
                self._account_coupling_work(v_before, dt)
            solid.drift(dt)
        t4 = clock()
        for coupling in self._corrections:
            coupling.correct(dt)
        moved = [c.kinematic_sources() for c in self._virtual]
        sources = _merge_sources(moved)
        _pair_with_force_pass(moved, sources, *self._force_sources)
        t5 = clock()
        if solid is not None:
            solid.update_stress(dt)
        t6 = clock()
        if sph is not None:
            sph.update_material(dt, sources=sources)
            # the virtual particles' half of the pair work goes to the cells they stand for
            _hand_back_energy(moved, sources)
            for coupling, part in zip(self._virtual, moved):
                if part is not None and part.energy is not None:
                    coupling.absorb_energy(part)
        t7 = clock()
        self.timings["fe"] += (t4 - t3) + (t6 - t5)
        self.timings["coupling"] += t5 - t4
        self.timings["sph"] += t7 - t6
        self._dt_prev = dt
        if solid is None:
            self._t += dt
            self._steps += 1

    def _particle_forces(self):
        """SPH rates with the couplings' virtual particles; their reactions to the mesh."""
        clock = time.perf_counter
        t0 = clock()
        parts = [c.make_sources() for c in self._virtual]
        t1 = clock()
        merged = _merge_sources(parts)
        reaction = self.particles.compute_forces(sources=merged)
        t2 = clock()
        forces = self._split(parts, reaction)
        dropped = [c.tensile(f) for c, f in zip(self._virtual, forces)]
        local = any(mask is not None and mask.any() for mask in dropped)
        if self.comm.allreduce(local, op=MPI.LOR):
            # contact mode: recompute without the virtual particles pulled out of the solid
            parts = [c.keep_only(~mask) if mask is not None else p
                     for c, p, mask in zip(self._virtual, parts, dropped)]
            merged = _merge_sources(parts)
            reaction = self.particles.compute_forces(sources=merged, sources_only=True)
            forces = self._split(parts, reaction)
        self._force_sources = (parts, merged)
        t3 = clock()
        for coupling, force in zip(self._virtual, forces):
            coupling.return_forces(force)
        t4 = clock()
        self.timings["coupling"] += (t1 - t0) + (t4 - t3)
        self.timings["sph"] += (t2 - t1) + (t3 - t2)

    @staticmethod
    def _split(parts, reaction):
        forces, start = [], 0
        for part in parts:
            n = len(part) if part is not None else 0
            forces.append(reaction[start:start + n] if n else None)
            start += n
        return forces

    def _kick_particles(self, dt, dt_kick):
        """The particles' v += dt_kick a; x += dt v."""
        self.particles.kick_drift(dt, dt_kick=dt_kick)

    def _account_coupling_work(self, v_before, dt):
        """Work of the coupling forces on the nodes over this kick (FE side)."""
        dt_kick = 0.5 * dt if self._dt_prev is None else 0.5 * (dt + self._dt_prev)
        v_mid = 0.5 * (v_before + self.solid.v)
        local = sum(float(np.sum(c._f_nodes * v_mid)) for c in self._virtual)
        self._step_coupling_work = dt_kick * self.comm.allreduce(local, op=MPI.SUM)
        self.coupling_work += self._step_coupling_work

    def energy(self):
        """Energy account of the scene (collective), J (per metre depth in 2-D).

        ``total`` = FE kinetic + internal + hourglass + SPH kinetic + internal - work of the
        external forces other than the couplings; constant in a free elastic scene up to
        the time-integration error and the interface dissipation.
        """
        # the coupling work through t_n, like the solid's account: the kick just taken
        # spans t_n-1/2 .. t_n+1/2 and counts half
        coupling_work = self.coupling_work - 0.5 * self._step_coupling_work
        e = {"fe_kinetic": 0.0, "fe_internal": 0.0, "fe_hourglass": 0.0, "external_work": 0.0,
             "sph_kinetic": 0.0, "sph_internal": 0.0, "coupling_work": coupling_work}
        if self.solid is not None:
            fe = self.solid.energy
            # the solid's account at t_n was taken before the couplings gave its cells
            # their share of the kick's pair work; half of that kick is before t_n
            absorbed = self.comm.allreduce(
                sum(getattr(c, "step_absorbed", 0.0) for c in self._virtual), op=MPI.SUM)
            e.update(fe_kinetic=fe["kinetic"], fe_internal=fe["internal"] + 0.5 * absorbed,
                     fe_hourglass=fe["hourglass"],
                     external_work=fe["external_work"] - coupling_work)
        if self.particles is not None:
            if self.solid is not None:
                # at the FE account's instant t_n (the particles' state is at t_n+1/2)
                solver = getattr(self.particles, "solver", self.particles)
                kinetic, internal = solver.energies_at_force_pass()
                kinetic, internal = self.comm.allreduce(np.array([kinetic, internal]),
                                                        op=MPI.SUM)
            else:
                kinetic = self.particles.kinetic_energy()
                internal = self.particles.internal_energy()
                if not hasattr(self.particles, "comm"):
                    kinetic = self.comm.allreduce(kinetic, op=MPI.SUM)
                    internal = self.comm.allreduce(internal, op=MPI.SUM)
            e.update(sph_kinetic=kinetic, sph_internal=internal)
        e["total"] = (e["fe_kinetic"] + e["fe_internal"] + e["fe_hourglass"] + e["sph_kinetic"]
                      + e["sph_internal"] - e["external_work"])
        return e

    def momentum(self):
        """Total linear momentum of nodes and particles (collective), kg m/s."""
        total = 0.0
        if self.solid is not None:
            n = self.solid.num_owned_nodes
            total = total + self.comm.allreduce(
                (self.solid.mass[:n, None] * self.solid.v[:n]).sum(axis=0), op=MPI.SUM)
        if self.particles is not None:
            p = self.particles.momentum()
            total = total + (p if hasattr(self.particles, "comm")
                             else self.comm.allreduce(p, op=MPI.SUM))
        return total

    def run(self, t_end, *, callback=None, every=1, checkpoint=None, checkpoint_every=None):
        """Step until t_end.

        Args:
            t_end: End time, s.
            callback: Called as callback(simulation) after every ``every``-th step and at
                the end (probes, output).
            every: Callback interval in steps.
            checkpoint: Folder for checkpoints (none written when None).
            checkpoint_every: Steps between checkpoints (default: only at the end).

        Returns:
            Number of steps taken in this call.
        """
        if t_end <= self.t:
            raise ValueError(f"t_end = {t_end} s is not after the current time {self.t} s: "
                             "pass a later end time")
        start = time.perf_counter()
        steps = 0
        while self.t < t_end * (1.0 - 1e-12):
            dt = self.stable_time_step()
            if self.dt0 is None:
                self.dt0 = dt
            if dt < self.dt_collapse * self.dt0:
                raise FloatingPointError(
                    f"time step collapsed to {dt:.3e} s (< {self.dt_collapse:g} x the first "
                    f"{self.dt0:.3e} s) at step {self.step_count} (t = {self.t:.4e} s): "
                    "a cell is being crushed; check the loading or enable erosion")
            dt = min(dt, t_end - self.t)
            self.step(dt)
            steps += 1
            self._check_finite()
            if callback is not None and steps % every == 0:
                callback(self)
            if checkpoint and checkpoint_every and steps % checkpoint_every == 0:
                self.save_checkpoint(checkpoint)
        if callback is not None and steps % every != 0:
            callback(self)
        if checkpoint:
            self.save_checkpoint(checkpoint)
        self.wall_time += time.perf_counter() - start
        logger.info("%d steps to t = %.4e s in %.2f s", steps, self.t, self.wall_time)
        self._log_energy_balance()
        return steps

    # -- guards ---------------------------------------------------------------------------
    def _check_finite(self):
        """Stop at the step where a NaN or inf first appears, naming where (collective).

        One sum per part per step detects it; only then are the arrays searched, in the
        order the step computes them, so the message names the first stage that has it.
        """
        bad = False
        if self.solid is not None:
            bad = not np.isfinite(self.solid.energy["kinetic"])
        if self.particles is not None:
            kinetic = self.particles.kinetic_energy()  # collective for distributed particles
            bad = bad or not np.isfinite(kinetic)
        if not self.comm.allreduce(bad, op=MPI.LOR):
            return
        where = self._locate_non_finite()
        found = [w for w in self.comm.allgather(where) if w]
        raise FloatingPointError(
            f"NaN/inf at step {self.step_count} (t = {self.t:.4e} s), first in "
            f"{found[0] if found else 'the energy sums'}: reduce cfl or check the "
            "material data and loading of that part")

    def _locate_non_finite(self):
        """The first non-finite entry of this rank, in stage order (or None)."""
        checks = []
        if self.solid is not None:
            s = self.solid
            checks += [("FE internal force", s.f_int, "node", s.x),
                       ("FE cell pressure", s.state.p, "cell", None),
                       ("FE cell deviatoric stress", s.state.S, "cell", None),
                       ("FE velocity", s.v, "node", s.x)]
        if self.particles is not None:
            solver = getattr(self.particles, "solver", self.particles)
            ps = solver.ps
            n = ps.n_owned
            checks += [("SPH acceleration", solver.acc[:n], "particle", ps.x),
                       ("SPH density", ps.rho[:n], "particle", ps.x),
                       ("SPH pressure", ps.p[:n], "particle", ps.x),
                       ("SPH velocity", ps.v[:n], "particle", ps.x)]
        for stage, values, kind, x in checks:
            finite = np.isfinite(values.reshape(len(values), -1)).all(axis=1)
            if not finite.all():
                i = int(np.flatnonzero(~finite)[0])
                if kind == "particle":
                    i_name = f"particle gid {int(solver.ps.gid[i])}"
                else:
                    i_name = f"{kind} {i} of rank {self.comm.rank}"
                at = f" at x = {np.array2string(x[i], precision=4)}" if x is not None \
                    and np.isfinite(x[i]).all() else ""
                return f"the {stage} of {i_name}{at}"
        return None

    def _log_energy_balance(self):
        """Energy account at the end of a run (rank 0 logs it)."""
        e = self.energy()
        if self.comm.rank == 0:
            logger.info("energy at t = %.4e s: %s", self.t,
                        ", ".join(f"{k} {v:.6e} J" for k, v in e.items()))

    # -- checkpoint / restart -------------------------------------------------------------
    def _checkpoint_file(self, folder):
        return os.path.join(folder, f"checkpoint_{self.comm.size}ranks_{self.comm.rank}.npz")

    def save_checkpoint(self, folder, *, extra=None):
        """Write the full state of the scene, one file per rank: the solid, the particles
        (owned), the couplings' energy accounts and the loop's own step history.

        The file is written aside and then renamed over the last one, so a run killed
        while writing keeps its previous checkpoint.

        Args:
            folder: Folder of the checkpoint files (created).
            extra: Arrays of the caller's own loop by name (a demo's history and
                counters), stored with the scene; :meth:`load_checkpoint` returns them.
        """
        if self.comm.rank == 0:
            os.makedirs(folder, exist_ok=True)
        self.comm.barrier()
        data = {}
        if self.solid is not None:
            data.update(self.solid.checkpoint_state())
        if self.particles is not None:
            data.update({f"sph_{k}": v for k, v in self.particles.checkpoint_state().items()})
        for i, coupling in enumerate(self.couplings):
            if hasattr(coupling, "checkpoint_state"):
                data.update({f"coupling{i}_{k}": v
                             for k, v in coupling.checkpoint_state().items()})
        undefined = [np.nan if v is None else v for v in (self.dt0, self._dt_prev)]
        data["sim_scalars"] = np.array([*undefined, self.coupling_work,
                                        self._step_coupling_work, self._t, self._steps])
        data.update({f"{_EXTRA}{name}": np.asarray(value)
                     for name, value in (extra or {}).items()})
        path = self._checkpoint_file(folder)
        with open(path + ".part", "wb") as out:
            np.savez(out, **data)
        os.replace(path + ".part", path)

    def load_checkpoint(self, folder):
        """Restore a checkpoint written by :meth:`save_checkpoint` into a scene built the
        same way (same parts, couplings and number of ranks; collective).

        Returns:
            The ``extra`` arrays saved with it, by name (empty without).
        """
        path = self._checkpoint_file(folder)
        found = self.comm.allreduce(int(os.path.exists(path)), op=MPI.MIN)
        if not found:
            raise FileNotFoundError(f"no checkpoint for {self.comm.size} ranks in '{folder}': "
                                    "restart with the number of ranks that wrote it")
        with np.load(path) as data:
            state = {k: data[k] for k in data.files}
        extra = {k[len(_EXTRA):]: state.pop(k) for k in list(state) if k.startswith(_EXTRA)}
        has = {"solid": "x" in state, "particles": "sph_scalars" in state}
        for part, held in has.items():
            if held != (getattr(self, part) is not None):
                raise ValueError(f"the checkpoint in '{folder}' {'holds' if held else 'lacks'} "
                                 f"{part} and this scene {'lacks' if held else 'holds'} them: "
                                 "load it into a scene built like the one that wrote it")
        dt0, dt_prev, work, step_work, t, steps = state.pop("sim_scalars")
        self.dt0 = None if np.isnan(dt0) else float(dt0)
        self._dt_prev = None if np.isnan(dt_prev) else float(dt_prev)
        self.coupling_work, self._step_coupling_work = float(work), float(step_work)
        self._t, self._steps = float(t), int(steps)
        if self.solid is not None:
            self.solid.restore_state(state)
        if self.particles is not None:
            self.particles.restore_state(_prefixed(state, "sph_"))
        for i, coupling in enumerate(self.couplings):
            if hasattr(coupling, "restore_state"):
                coupling.restore_state(_prefixed(state, f"coupling{i}_"))
        return extra
