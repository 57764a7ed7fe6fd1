"""The time loop: one central-difference step for the FE solid (and, later, particles).

The step reads top-down like the box in the design:

    dt      = cfl * min(stable steps of every part)
    FE      : f_int at the current configuration
    update  : v_half += dt (f_ext - f_int) / M ; x += dt v_half
    FE      : strain rate -> one constitutive update per quadrature point
"""

import logging
import os
import time

import numpy as np
from mpi4py import MPI

logger = logging.getLogger(__name__)

#: Default CFL factor: a safety margin of 10 % on the element-eigenvalue estimate.
DEFAULT_CFL = 0.9


def validate_cfl(cfl):
    """Raise unless 0 < cfl < 1 (the central-difference step is unstable at and above 1)."""
    if not 0.0 < cfl < 1.0:
        raise ValueError(f"cfl must be in (0, 1), got {cfl}: the central-difference scheme is "
                         "unstable at and above the critical step; use e.g. cfl=0.9")


class Simulation:
    """Drives the explicit step of the parts of a scene.

    Args:
        solid: An :class:`~dolfinx_sph.fe.ExplicitSolid` (or None).
        cfl: Fraction of the critical time step, in (0, 1).
        dt_collapse: The run stops when dt falls below this fraction of its first value.
    """

    def __init__(self, *, solid=None, cfl=DEFAULT_CFL, dt_collapse=1e-3):
        validate_cfl(cfl)
        if solid is None:
            raise ValueError("a Simulation needs a part to integrate: pass solid=...")
        self.solid = solid
        self.cfl = float(cfl)
        self.dt_collapse = float(dt_collapse)
        self.comm = solid.comm
        self.dt0 = None
        self.wall_time = 0.0

    @property
    def t(self):
        """Current time, s."""
        return self.solid.t

    @property
    def step_count(self):
        """Number of steps taken."""
        return self.solid.step_count

    def stable_time_step(self):
        """cfl times the smallest stable step of every part, s."""
        return self.cfl * self.solid.stable_time_step()

    def step(self, dt):
        """One explicit step of size dt."""
        solid = self.solid
        solid.compute_internal_force()
        solid.kick(dt)
        solid.drift(dt)
        solid.update_stress(dt)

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
            if not np.isfinite(self.solid.energy["kinetic"]):
                raise FloatingPointError(f"NaN in the FE velocities at step {self.step_count} "
                                         f"(t = {self.t:.4e} s): reduce cfl")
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
        return steps

    # -- checkpoint / restart -------------------------------------------------------------
    def _checkpoint_file(self, folder):
        return os.path.join(folder, f"checkpoint_{self.comm.size}ranks_{self.comm.rank}.npz")

    def save_checkpoint(self, folder):
        """Write the full state of the scene, one file per rank."""
        if self.comm.rank == 0:
            os.makedirs(folder, exist_ok=True)
        self.comm.barrier()
        np.savez(self._checkpoint_file(folder), **self.solid.checkpoint_state(),
                 sim_dt0=np.array(np.nan if self.dt0 is None else self.dt0))

    def load_checkpoint(self, folder):
        """Restore a checkpoint written by :meth:`save_checkpoint` on the same ranks."""
        path = self._checkpoint_file(folder)
        found = self.comm.allreduce(int(os.path.exists(path)), op=MPI.MIN)
        if not found:
            raise FileNotFoundError(f"no checkpoint for {self.comm.size} ranks in '{folder}': "
                                    "restart with the number of ranks that wrote it")
        with np.load(path) as data:
            state = {k: data[k] for k in data.files}
        dt0 = float(state.pop("sim_dt0"))
        self.dt0 = None if np.isnan(dt0) else dt0
        self.solid.restore_state(state)
