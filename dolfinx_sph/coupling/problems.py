"""Importable coupled set-ups with reference values (tests and benchmarks/coupling_accuracy.py).

``transmission_bar``: a 2-D bar, half FE half SPH, one elastic material with nu = 0 (so
plane strain is uniaxial stress and the free lateral faces carry no load: the exact
solution is a 1-D wave). A smooth trapezoidal velocity pulse is driven into the far end of
one half; it crosses the FE|SPH interface, where R = 0 exactly (verification.md section 1):
any reflected wave is coupling error.
"""

import time

import numpy as np
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph.coupling.matching import MatchingDegreeCoupling, PlainHybridCoupling
from dolfinx_sph.fe import ExplicitSolid, tag_boundary_facets
from dolfinx_sph.materials import MaterialTable, elastic
from dolfinx_sph.simulation import Simulation
from dolfinx_sph.sph import FLAG_FIXED, SPHSolver, box

#: Bar material: aluminium's density and modulus (verification.md section 1), nu = 0.
RHO, E = 2700.0, 70.0e9
C0 = float(np.sqrt(E / RHO))
#: Smooth pulse: sin^2 ramps and a flat top, in spacings of the coarser side.
RAMP, HOLD = 8.0, 6.0
#: Particle rows of the driving wall (more than one kernel support, 2 h = 2.6 dx).
WALL_ROWS = 3


def particle_solver(ps, table, *, comm=MPI.COMM_WORLD, distributed=None, **options):
    """The particles' solver for a scene on ``comm``: a serial :class:`SPHSolver` on one
    rank, a :class:`~dolfinx_sph.parallel.DistributedSPH` (which decomposes them) on more.

    Args:
        ps: ParticleSet of the whole scene, the same on every rank (rank 0's is used).
        table: MaterialTable.
        comm: MPI communicator.
        distributed: force the choice (None: DistributedSPH when comm.size > 1; True on
            one rank runs the distributed layer on a single rank).
        **options: solver options.
    """
    if distributed is None:
        distributed = comm.size > 1
    if not distributed:
        if comm.size > 1:
            raise ValueError("a serial SPHSolver on several ranks: pass distributed=None "
                             "or True")
        return SPHSolver(ps, table, **options)
    from dolfinx_sph.parallel.sph_step import DistributedSPH
    if comm.rank != 0:
        ps = ps.select(np.zeros(0, dtype=np.int64))
    return DistributedSPH(comm, ps, table, **options)


def solver_particles(particles):
    """The rank's ParticleSet (owned then ghosts) of an SPHSolver or DistributedSPH."""
    return getattr(particles, "solver", particles).ps


def block_and_particles(*, size, n, ratio, speed, material, fe_speed=0.0, gap=0.5,
                        comm=MPI.COMM_WORLD, distributed=None):
    """Square FE block [0, size]^2 (n x n quads; left face tag 1, right face tag 2) and a
    particle block to its right, spacing cell size / ratio, starting ``gap`` spacings from
    the right face and moving at -speed along x.

    Args:
        comm: communicator of the mesh and the particles; on more than one rank the
            particles are a :class:`~dolfinx_sph.parallel.DistributedSPH`.
        distributed: see :func:`particle_solver`.

    Returns:
        (solid, SPHSolver or DistributedSPH, facet tags).
    """
    mesh = dolfinx.mesh.create_rectangle(comm, [[0, 0], [size, size]], [n, n],
                                         dolfinx.mesh.CellType.quadrilateral)
    tags = tag_boundary_facets(mesh, {1: lambda x: np.isclose(x[0], 0.0),
                                      2: lambda x: np.isclose(x[0], size)})
    solid = ExplicitSolid(mesh, material)
    solid.set_initial_velocity([fe_speed, 0.0])
    dx = size / n / ratio
    ps = box([size + gap * dx, 0.0], [size + gap * dx + 0.6 * size, size], dx, material.rho0,
             velocity=[-speed, 0.0])
    return solid, particle_solver(ps, MaterialTable([material]), comm=comm,
                                  distributed=distributed), tags


def _pulse(t, ramp, hold):
    """Trapezoid with sin^2 ramps of duration ramp, flat top hold, height 1."""
    t = np.asarray(t, dtype=np.float64)
    up = np.sin(0.5 * np.pi * np.clip(t / ramp, 0.0, 1.0)) ** 2
    down = np.sin(0.5 * np.pi * np.clip((2 * ramp + hold - t) / ramp, 0.0, 1.0)) ** 2
    return np.minimum(up, down)


def transmission_bar(ratio, *, side="fe", coupling="matching", dx=1.0e-3, speed=1.0,
                     k=1.5, beta=1.0, eta=1.3, reference=None, dt=None, width=8,
                     ramp=RAMP, transfer=None, comm=MPI.COMM_WORLD):
    """Run the bar and measure the interface reflection and transmission.

    Args:
        ratio: FE cell size over particle spacing, L / dx.
        side: "fe" or "sph": the half the pulse is launched in.
        coupling: "matching", "hybrid" (eps = 1), or "fe"/"sph" for the
            bar made of one method only (the interface becomes a plain section).
        dx: particle spacing, m.
        speed: pulse velocity amplitude, m/s.
        k, beta: matching-degree options.
        eta: h / dx of the particles.
        reference: The result of the same call with coupling = the launch side's method
            ("fe" or "sph"); its incident-probe history is subtracted before the
            reflected wave is measured. Run it with the coupled bar's step (``dt``), or the
            difference of the FE's dispersion at two Courant numbers (~1 %) is counted as
            reflection: :func:`transmission` does both runs.
        dt: largest time step (None: the stable step).
        width: bar width in particle spacings (at least one cell).
        ramp: length of each sin^2 ramp of the pulse, in spacings of the coarser side.
        transfer: the coupling's transfer option (None: its default).

    Returns:
        dict: reflected (max |sigma| in the reflection window / incident plateau),
        transmitted (transmitted plateau / incident plateau), incident (plateau, Pa),
        expected (rho c v, Pa), wall time, steps, and the time histories.
    """
    cell = ratio * dx
    coarse = max(cell, dx)
    ramp_len, hold_len = ramp * coarse, HOLD * coarse
    width_pulse = 2 * ramp_len + hold_len
    a = 0.6 * width_pulse + 2 * coarse          # probe distance from the interface
    n_cells = int(np.ceil((a + width_pulse + 2 * coarse) / cell))
    n_part = int(np.ceil((a + width_pulse + 2 * coarse) / dx))
    width = max(width * dx, cell)
    nw = max(1, int(round(width / cell)))
    width = nw * cell
    if side == "fe":
        fe_len = n_cells * cell
        x_fe, x_sph = (0.0, fe_len), (fe_len, fe_len + n_part * dx)
        interface, sign = fe_len, 1.0
    else:
        sph_len = (n_part + WALL_ROWS) * dx
        x_sph, x_fe = (0.0, sph_len), (sph_len, sph_len + n_cells * cell)
        interface, sign = sph_len, 1.0
    material = elastic(RHO, E, 0.0, name="bar")
    table = MaterialTable([material])
    use_fe = coupling != "sph"
    use_sph = coupling != "fe"
    if coupling == "fe":
        x_fe = (min(x_fe[0], x_sph[0]), max(x_fe[1], x_sph[1]))
        n_cells = int(round((x_fe[1] - x_fe[0]) / cell))
    if coupling == "sph":
        x_sph = (min(x_fe[0], x_sph[0]), max(x_fe[1], x_sph[1]))
    solid = tags = None
    if use_fe:
        mesh = dolfinx.mesh.create_rectangle(comm, [[x_fe[0], 0.0], [x_fe[1], width]],
                                             [n_cells, nw], dolfinx.mesh.CellType.quadrilateral)
        tags = tag_boundary_facets(mesh, {1: lambda x: np.isclose(x[0], x_fe[0]),
                                          2: lambda x: np.isclose(x[0], x_fe[1])})
        solid = ExplicitSolid(mesh, material, bulk_viscosity=(0.0, 0.06))
    sph = None
    wall = np.zeros(0, dtype=np.int64)
    if use_sph:
        ps = box([x_sph[0], 0.0], [x_sph[1], width], dx, RHO, eta=eta)
        if side == "sph" or coupling == "sph":
            fixed = ps.x[:, 0] < x_sph[0] + WALL_ROWS * dx
            ps.flags[fixed] = FLAG_FIXED
        sph = particle_solver(ps, table, comm=comm)
    duration = width_pulse / C0
    drive = lambda t: speed * sign * _pulse(C0 * t, ramp_len, hold_len)  # noqa: E731
    if use_fe and (side == "fe" or coupling == "fe"):
        solid.fix(tags, 1, components=(0,), velocity=lambda t: (drive(t),))
    couplings = []
    if use_fe and use_sph:
        kind = {"matching": MatchingDegreeCoupling, "hybrid": PlainHybridCoupling}[coupling]
        couplings.append(kind(solid, sph, tags, 2 if side == "fe" else 1, k=k, beta=beta,
                               transfer=transfer))
    sim = Simulation(solid=solid, particles=sph, couplings=couplings)
    if dt is not None:
        stable = sim.stable_time_step
        sim.stable_time_step = lambda: min(float(dt), stable())  # noqa: E731

    def wall_particles():
        # looked up each time: DistributedSPH reorders and migrates the particles
        p = solver_particles(sph)
        return np.flatnonzero(p.flags[:p.n_owned] & FLAG_FIXED)

    def drive_wall(t):
        solver_particles(sph).v[wall_particles(), 0] = drive(t)
        if hasattr(sph, "layer"):
            sph.layer.update_ghosts(["v"])  # the ghosts of the wall move with it

    if coupling != "fe" and (side == "sph" or coupling == "sph"):
        wall = wall_particles()
    has_wall = comm.allreduce(len(wall), op=MPI.SUM) > 0
    wall_x0 = WALL_ROWS * dx if has_wall else 0.0
    x_inc = interface - sign * a if side == "fe" else interface - a
    x_tr = interface + a
    launch = 0.0 if not has_wall else wall_x0
    t_end = (interface - launch + a + width_pulse) / C0 + 2 * coarse / C0
    history = {"t": [], "incident": [], "transmitted": []}

    def probe(xp):
        if use_fe and x_fe[0] <= xp <= x_fe[1]:
            xc = solid.x[solid.cells].mean(axis=1)
            near = np.abs(xc[:, 0] - xp) <= 0.5 * cell + 1e-12 * cell
            sig = solid.cauchy_stress()[near, 0, 0]
            return sig.sum(), len(sig)
        p = solver_particles(sph)
        no = p.n_owned
        near = ((np.abs(p.x[:no, 0] - xp) < 0.5 * dx)
                & (np.abs(p.x[:no, 1] - 0.5 * width) < 0.5 * width - 1.9 * dx))
        sig = p.S[:no, 0, 0][near] - p.p[:no][near]
        return sig.sum(), len(sig)

    def record(s):
        if has_wall:
            drive_wall(s.t + 0.5 * (s._dt_prev or 0.0))
        values = np.array([*probe(x_inc), *probe(x_tr)])
        comm.Allreduce(MPI.IN_PLACE, values, op=MPI.SUM)
        history["t"].append(s.t)
        history["incident"].append(values[0] / max(values[1], 1))
        history["transmitted"].append(values[2] / max(values[3], 1))

    if has_wall or (use_sph and not use_fe and side == "sph"):
        drive_wall(0.0)
    start = time.perf_counter()
    steps = sim.run(t_end, callback=record)
    wall_time = time.perf_counter() - start
    t = np.array(history["t"])
    inc0 = np.array(history["incident"])
    tr = np.array(history["transmitted"])
    # windows: flat top at the incident probe, everything after the incident has passed
    t_inc = (x_inc - launch) / C0 if side == "fe" else (x_inc - launch) / C0
    hold = (t > t_inc + ramp_len / C0 + 0.2 * hold_len / C0) & \
        (t < t_inc + (ramp_len + 0.8 * hold_len) / C0)
    plateau = float(np.mean(inc0[hold]))
    after = t > t_inc + duration + 1.5 * coarse / C0
    shift = (x_tr - x_inc) / C0
    t_hold_tr = (t > t_inc + shift + ramp_len / C0 + 0.2 * hold_len / C0) & \
        (t < t_inc + shift + (ramp_len + 0.8 * hold_len) / C0)
    transmitted = float(np.mean(tr[t_hold_tr])) / plateau

    def measure(reference):
        """Reflection with the reference's incident-probe history subtracted."""
        inc = inc0
        if reference is not None:
            # the incident method's own dispersion is not coupling error: subtract the
            # same bar made of that method only
            t_ref, inc_ref, _ = reference["history"]
            inc = inc0 - np.interp(t, t_ref, inc_ref)
        return (float(np.max(np.abs(inc[after]))) / abs(plateau) if after.any() else np.nan,
                inc)

    reflected, inc = measure(reference)
    return {"ratio": ratio, "side": side, "coupling": coupling, "reflected": reflected,
            "transmitted": transmitted, "incident": plateau, "expected": -RHO * C0 * speed,
            "wall_time": wall_time, "steps": steps, "history": (t, inc0, tr),
            "dt": sim.dt0, "measure": measure,
            "coupling_time": sim.timings["coupling"],
            "particles": 0 if sph is None else comm.allreduce(solver_particles(sph).n_owned),
            "cells": 0 if solid is None else comm.allreduce(solid.num_cells)}


def transmission(ratio, *, side="fe", **options):
    """The coupled bar, then the launch side's method alone at the coupled bar's step, and
    the reflection measured against it (:func:`transmission_bar` options).

    Returns:
        The coupled run's dict, with "reflected" measured against the reference.
    """
    result = transmission_bar(ratio, side=side, **options)
    options = {key: value for key, value in options.items()
               if key not in ("coupling", "transfer", "k", "beta")}
    reference = transmission_bar(ratio, side=side, coupling=side, dt=result["dt"], **options)
    result["reflected"], _ = result["measure"](reference)
    result["reference_dt"] = reference["dt"]
    return result
