"""Importable coupled set-ups with reference values (tests, benchmarks/coupling_accuracy.py
and benchmarks/report.py).

``transmission_bar``: a 2-D bar, half FE half SPH, one elastic material with nu = 0 (so
plane strain is uniaxial stress and the free lateral faces carry no load: the exact
solution is a 1-D wave). A smooth trapezoidal velocity pulse is driven into the far end of
one half; it crosses the FE|SPH interface, where R = 0 exactly (verification.md section 1):
any reflected wave is coupling error. ``wave="s"`` drives a shear pulse instead.

``hertz_impact``: an elastic ball on an elastic block, 3-D, against Hertz's impact
(verification.md section 2): the ball of SPH particles on an FE block through one of the
couplings, or both bodies FE with penalty contact.
"""

import time

import numpy as np
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph.analysis import energy_error
from dolfinx_sph.coupling.matching import MatchingDegreeCoupling, PlainHybridCoupling
from dolfinx_sph.coupling.slave import MasterSlaveCoupling, PenaltyFacetContact
from dolfinx_sph.fe import ExplicitSolid, shapes, tag_boundary_facets
from dolfinx_sph.fe.solid import DEFAULT_HOURGLASS
from dolfinx_sph.materials import MaterialTable, elastic, elastic_aluminium
from dolfinx_sph.simulation import Simulation
from dolfinx_sph.sph import FLAG_FIXED, SPHSolver, box, shells

#: Bar material: aluminium's density and modulus (verification.md section 1), nu = 0.
RHO, E = 2700.0, 70.0e9
C0 = float(np.sqrt(E / RHO))
#: Shear wave speed of the bar material, sqrt(G / rho) with G = E / 2 (nu = 0).
C_SHEAR = float(np.sqrt(0.5 * E / RHO))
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


def virtual_pair_time(particles):
    """Seconds this rank's particles spent in their pair passes with the couplings'
    virtual particles (``SPHSolver.source_time``, counted in Simulation.timings' "sph");
    0 without particles."""
    return 0.0 if particles is None else getattr(particles, "solver", particles).source_time


def block_and_particles(*, size, n, ratio, speed, material, fe_speed=0.0, gap=0.5,
                        slide=0.0, comm=MPI.COMM_WORLD, distributed=None,
                        cell="quadrilateral"):
    """Square FE block [0, size]^2 (n x n quads, or triangles; left face tag 1, right face
    tag 2) and a particle block to its right, spacing cell size / ratio, starting ``gap``
    spacings from the right face and moving at -speed along x (and at ``slide`` along y,
    along the face).

    Args:
        cell: "quadrilateral" or "triangle".
        comm: communicator of the mesh and the particles; on more than one rank the
            particles are a :class:`~dolfinx_sph.parallel.DistributedSPH`.
        distributed: see :func:`particle_solver`.

    Returns:
        (solid, SPHSolver or DistributedSPH, facet tags).
    """
    if cell not in ("quadrilateral", "triangle"):
        raise ValueError(f"block_and_particles: cell = {cell!r}; pass 'quadrilateral' or "
                         "'triangle'")
    mesh = dolfinx.mesh.create_rectangle(comm, [[0, 0], [size, size]], [n, n],
                                         getattr(dolfinx.mesh.CellType, cell))
    tags = tag_boundary_facets(mesh, {1: lambda x: np.isclose(x[0], 0.0),
                                      2: lambda x: np.isclose(x[0], size)})
    solid = ExplicitSolid(mesh, material)
    solid.set_initial_velocity([fe_speed, 0.0])
    dx = size / n / ratio
    ps = box([size + gap * dx, 0.0], [size + gap * dx + 0.6 * size, size], dx, material.rho0,
             velocity=[-speed, slide])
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
                     ramp=RAMP, hold=HOLD, transfer=None, mode="tied", wave="p",
                     band=None, viscosity=None, virtual_stress=None, comm=MPI.COMM_WORLD):
    """Run the bar and measure the interface reflection and transmission.

    Args:
        ratio: FE cell size over particle spacing, L / dx.
        side: "fe" or "sph": the half the pulse is launched in.
        coupling: "matching", "hybrid" (eps = 1), "master-slave" (the
            particles as slaves of the facets: compression only), or "fe"/"sph" for the
            bar made of one method only (the interface becomes a plain section).
        dx: particle spacing, m.
        speed: pulse velocity amplitude, m/s: positive drives into the bar
            (compression), negative pulls (tension).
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
        hold: length of its flat top, in the same spacings.
        transfer: the coupling's transfer option (None: its default).
        mode: the coupling's mode, "tied" or "contact" (a tensile pulse then opens the
            interface and comes back from it as from a free end).
        virtual_stress: the coupling's virtual_stress option.
        wave: "p", a longitudinal pulse (v_x, sigma_xx), or "s", a shear pulse (v_y,
            sigma_xy) at c_s = sqrt(G / rho). The FE half's lateral faces are then rollers
            (v_x = 0: the exact wave's); the particles' free lateral faces cannot carry
            sigma_xy and send waves in from the edges at up to c_p once the pulse is in
            the particles, so a shear bar must be wide (``width``) and probed in a central
            band.
        band: half-width of the probed central band, in spacings of the coarser side (None:
            the whole width, less 1.9 dx at each free face of the particles).
        viscosity: (alpha, beta) of the particles' artificial viscosity (None: the solver's
            shock defaults; an elastic wave needs far less, see docs/coupling.md).

    Returns:
        dict: reflected (max |sigma| in the reflection window / incident plateau),
        transmitted (transmitted plateau / incident plateau), incident (plateau, Pa),
        expected (rho c v, Pa), wall time, steps, the time histories, timings
        (Simulation.timings), coupling_time and virtual_pair_time (:func:`virtual_pair_time`).
    """
    if wave not in ("p", "s"):
        raise ValueError(f"transmission_bar: wave must be 'p' or 's', not {wave!r}")
    speed_of_wave = C0 if wave == "p" else C_SHEAR
    component = 0 if wave == "p" else 1  # of the driven velocity and of sigma_x. probed
    cell = ratio * dx
    coarse = max(cell, dx)
    ramp_len, hold_len = ramp * coarse, hold * coarse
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
        interface, sign, sign_sph = fe_len, 1.0, 1.0
    else:
        sph_len = (n_part + WALL_ROWS) * dx
        x_sph, x_fe = (0.0, sph_len), (sph_len, sph_len + n_cells * cell)
        interface, sign, sign_sph = sph_len, 1.0, -1.0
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
                                          2: lambda x: np.isclose(x[0], x_fe[1]),
                                          3: lambda x: np.isclose(x[1], 0.0)
                                          | np.isclose(x[1], width)})
        solid = ExplicitSolid(mesh, material, bulk_viscosity=(0.0, 0.06))
        if wave == "s":
            # rollers: the plane shear wave has v_x = 0 everywhere, and the constraint
            # carries the sigma_xy that free faces could not (the FE half is then exact)
            solid.fix(tags, 3, components=(0,))
    sph = None
    wall = np.zeros(0, dtype=np.int64)
    if use_sph:
        if coupling == "master-slave":
            # the slaves are the particles' centres: the first row on the interface
            x_sph = (x_sph[0] - 0.5 * dx * sign_sph, x_sph[1] - 0.5 * dx * sign_sph)
        ps = box([x_sph[0], 0.0], [x_sph[1], width], dx, RHO, eta=eta)
        if side == "sph" or coupling == "sph":
            fixed = ps.x[:, 0] < x_sph[0] + WALL_ROWS * dx
            ps.flags[fixed] = FLAG_FIXED
        av = {} if viscosity is None else dict(zip(("alpha", "beta"), viscosity))
        sph = particle_solver(ps, table, comm=comm, **av)
    duration = width_pulse / speed_of_wave
    drive = lambda t: speed * sign * _pulse(speed_of_wave * t, ramp_len, hold_len)  # noqa: E731
    if use_fe and (side == "fe" or coupling == "fe"):
        solid.fix(tags, 1, components=(component,), velocity=lambda t: (drive(t),))
    couplings = []
    face = 2 if side == "fe" else 1
    if coupling == "master-slave":
        couplings.append(MasterSlaveCoupling(solid, sph, tags, face))
    elif use_fe and use_sph:
        kind = {"matching": MatchingDegreeCoupling, "hybrid": PlainHybridCoupling}[coupling]
        couplings.append(kind(solid, sph, tags, face, k=k, beta=beta, transfer=transfer,
                              mode=mode, virtual_stress=virtual_stress))
    sim = Simulation(solid=solid, particles=sph, couplings=couplings)
    if dt is not None:
        stable = sim.stable_time_step
        sim.stable_time_step = lambda: min(float(dt), stable())  # noqa: E731

    def wall_particles():
        # looked up each time: DistributedSPH reorders and migrates the particles
        p = solver_particles(sph)
        return np.flatnonzero(p.flags[:p.n_owned] & FLAG_FIXED)

    def drive_wall(t):
        solver_particles(sph).v[wall_particles(), component] = drive(t)
        if hasattr(sph, "layer"):
            sph.layer.update_ghosts(["v"])  # the ghosts of the wall move with it

    if coupling != "fe" and (side == "sph" or coupling == "sph"):
        wall = wall_particles()
    has_wall = comm.allreduce(len(wall), op=MPI.SUM) > 0
    wall_x0 = WALL_ROWS * dx if has_wall else 0.0
    x_inc = interface - sign * a if side == "fe" else interface - a
    x_tr = interface + a
    launch = 0.0 if not has_wall else wall_x0
    t_end = (interface - launch + a + width_pulse + 2 * coarse) / speed_of_wave
    band = (0.5 * width - 1.9 * dx) if band is None else band * coarse
    history = {"t": [], "incident": [], "transmitted": []}

    def probe(xp):
        if use_fe and x_fe[0] <= xp <= x_fe[1]:
            xc = solid.x[solid.cells].mean(axis=1)
            near = ((np.abs(xc[:, 0] - xp) <= 0.5 * cell + 1e-12 * cell)
                    & (np.abs(xc[:, 1] - 0.5 * width) < max(band, 0.5 * cell)))
            sig = solid.cauchy_stress()[near, 0, component]
            return sig.sum(), len(sig)
        p = solver_particles(sph)
        no = p.n_owned
        near = ((np.abs(p.x[:no, 0] - xp) < 0.5 * dx)
                & (np.abs(p.x[:no, 1] - 0.5 * width) < band))
        sig = p.S[:no, 0, component][near] - (p.p[:no][near] if component == 0 else 0.0)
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
    c = speed_of_wave
    t_inc = (x_inc - launch) / c
    hold = (t > t_inc + (ramp_len + 0.2 * hold_len) / c) & \
        (t < t_inc + (ramp_len + 0.8 * hold_len) / c)
    plateau = float(np.mean(inc0[hold]))
    after = t > t_inc + duration + 1.5 * coarse / c
    shift = (x_tr - x_inc) / c
    t_hold_tr = (t > t_inc + shift + (ramp_len + 0.2 * hold_len) / c) & \
        (t < t_inc + shift + (ramp_len + 0.8 * hold_len) / c)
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
            "transmitted": transmitted, "incident": plateau, "expected": -RHO * c * speed,
            "wall_time": wall_time, "steps": steps, "history": (t, inc0, tr),
            "dt": sim.dt0, "measure": measure, "timings": dict(sim.timings),
            "coupling_time": sim.timings["coupling"], "virtual_pair_time": virtual_pair_time(sph),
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
               if key not in ("coupling", "transfer", "k", "beta", "mode", "virtual_stress")}
    reference = transmission_bar(ratio, side=side, coupling=side, dt=result["dt"], **options)
    result["reflected"], _ = result["measure"](reference)
    result["reference_dt"] = reference["dt"]
    return result


#: Artificial viscosity (alpha, beta) of the particles for an elastic wave: the shock
#: defaults (1, 2) take 5.4 % off the plateau of an all-SPH bar between the two probes.
ELASTIC_WAVE_VISCOSITY = (0.1, 0.2)
#: Issue 4's transmission cases as the tests run them, ramps of 16 spacings of the coarser
#: side: launch side -> ({L/dx: bar width in spacings}, further options). From the FE side
#: the ratios away from 1 need a bar 48 spacings wide (at 24 the particle half's free
#: lateral faces put T about 2 % high); from the SPH side the particles' viscosity is the
#: elastic wave's.
TRANSMISSION_CASES = {
    "fe": ({0.25: 48, 0.5: 48, 1.0: 24, 2.0: 24, 4.0: 48, 8.0: 48}, {}),
    "sph": ({0.25: 24, 0.5: 24, 1.0: 24, 2.0: 24, 4.0: 24, 8.0: 24},
            {"viscosity": ELASTIC_WAVE_VISCOSITY}),
}


def transmission_case(ratio, side, **options):
    """:func:`transmission` of one of :data:`TRANSMISSION_CASES`; ``options`` add to the
    case's or replace them (e.g. ``coupling="hybrid"``, ``viscosity=(0.2, 0.4)``)."""
    if side not in TRANSMISSION_CASES or ratio not in TRANSMISSION_CASES[side][0]:
        raise ValueError(f"no transmission case from side {side!r} at L/dx = {ratio!r}: use "
                         f"side 'fe' or 'sph' and L/dx in {sorted(TRANSMISSION_CASES['fe'][0])},"
                         " or call transmission() with its width")
    widths, case_options = TRANSMISSION_CASES[side]
    return transmission(ratio, side=side, **{"ramp": 16.0, "width": widths[ratio],
                                             **case_options, **options})


#: Hertz impact (verification.md section 2): the worked example's ball, R = 5 mm of elastic
#: aluminium, on a same-material block, but at 30 m/s instead of 1 m/s. For one material
#: a / R = sqrt(delta_max / R) grows with the speed alone (delta_max ~ R v^(4/5)): at 1 m/s
#: the contact radius is 0.24 mm, far below any affordable particle spacing; at 30 m/s
#: delta_max = 179 um and a = 0.95 mm (a / R = 0.19, still a small-strain contact),
#: t_c = 17.6 us, well above the ball's wave transit 2 R / c ~ 2 us (quasi-static).
HERTZ_RADIUS, HERTZ_SPEED = 5.0e-3, 30.0
#: t_c = HERTZ_TAU delta_max / v (2 x 1.47164, the [C] factor of verification.md).
HERTZ_TAU = 2.9433
#: Run length over t_c(Hertz); initial gap over delta_max; rings of FE ball nodes around
#: the pole in the contact patch of the fe-penalty run.
HERTZ_RUN, HERTZ_GAP, HERTZ_PATCH = 1.4, 0.01, 3
#: Block width (x and z) and thickness (y) in ball radii: the half-space. The contact
#: radius is 0.19 R at 30 m/s, so the block is 42 a wide and 21 a thick. Measured with the
#: matching coupling at 16 particles across (block cells = spacing): t_c -2.75 % with a
#: block 4 R x 2 R (its fixed bottom and free sides near the contact shorten the contact),
#: +1.2 % at 4 x 4, -0.7 % at 8 x 4 and -0.9 % at 16 x 8. Its waves come back within t_c
#: (the round trip through 4 R takes 6.5 us): Hertz is the quasi-static limit, which they
#: average to.
HERTZ_BLOCK = (8.0, 4.0)
#: The block's cells have the coupled size within HERTZ_CORE radii of the pole (across and
#: in depth: 2.6 contact radii) and grow by HERTZ_GROWTH per cell beyond: 8 x 4 R in
#: 10 976 cells gave the contact time and peak force of 131 072 uniform ones to 0.1 %.
HERTZ_CORE, HERTZ_GROWTH = 0.5, 1.2
#: Block cell size over particle spacing of the coupled Hertz runs in the report and in
#: benchmarks/coupling_accuracy.py: coarser than the particles, so that the matching
#: degree (eps = 2) differs from the plain hybrid's eps = 1 (at 1 they are one method).
HERTZ_BLOCK_RATIO = 2.0
#: Methods of :func:`hertz_impact`.
HERTZ_METHODS = ("matching", "plain-hybrid", "master-slave", "fe-penalty")
#: Facet tags of the Hertz scene: block top, FE ball surface (fe-penalty), block bottom.
HERTZ_FACE, HERTZ_BALL, HERTZ_BOTTOM = 1, 2, 3


def hertz_reference(*, radius=HERTZ_RADIUS, speed=HERTZ_SPEED, E=70.0e9, nu=0.33,
                    rho=2700.0):
    """Hertz impact of a sphere on a fixed half-space of the same material (Johnson 1985,
    section 11.4; verification.md section 2): E* = E / (2 (1 - nu^2)), delta_max, F_max =
    4/3 E* sqrt(R) delta_max^1.5, t_c = 2.9433 delta_max / v and the ball's mass (SI).
    The defaults are ``materials.elastic_aluminium``'s constants.

    Also ``t_c_measured`` and ``F_max_measured``: :func:`contact_figures` of the exact
    Hertz history (m delta'' = -F(delta), integrated here), the values that the figures
    of a simulation are compared with. The 1 % momentum thresholds of the contact time
    cut the slow start and end of the Hertz force (F ~ t^1.5): they measure 0.858 t_c.
    """
    E_star = 1.0 / (2.0 * (1.0 - nu ** 2) / E)
    m = rho * 4.0 / 3.0 * np.pi * radius ** 3
    delta = (15.0 * m * speed ** 2 / (16.0 * E_star * np.sqrt(radius))) ** 0.4
    force = 4.0 / 3.0 * E_star * np.sqrt(radius) * delta ** 1.5
    t_c = HERTZ_TAU * delta / speed
    ref = {"delta_max": delta, "F_max": force, "t_c": t_c, "mass": m}
    # the exact history: leapfrog on delta with 2e4 steps per contact, then free flight
    stiffness = force / delta ** 1.5
    dt = t_c / 2.0e4
    steps = int(round(1.1 * t_c / dt))
    d, u = np.zeros(steps + 1), np.full(steps + 1, speed)
    for k in range(steps):
        u[k + 1] = u[k] - dt * stiffness * max(d[k], 0.0) ** 1.5 / m
        d[k + 1] = d[k] + dt * u[k + 1]
        if d[k + 1] < 0.0:
            u[k + 1:] = u[k + 1]
            break
    t = dt * np.arange(steps + 1)
    figures = contact_figures(np.append(t, HERTZ_RUN * t_c), -m * np.append(u, u[-1]),
                              m * speed, t_c)
    ref["t_c_measured"], ref["F_max_measured"] = figures["t_c"], figures["F_max"]
    return ref


def contact_figures(t, p, scale, t_c):
    """Contact time, peak force and rebound of a body's momentum history p(t) along the
    impact direction (rebound positive), from rest-frame impact momentum -scale.

    Contact time = from the first to the last instant p differs by more than 1 % of
    scale from its initial and its final value; peak force = the largest rate of change
    of p averaged over windows of t_c / 20 (t_c: the expected contact time); restitution
    = final p / scale.
    """
    touched = np.flatnonzero(np.abs(p - p[0]) > 0.01 * scale)
    moving = np.flatnonzero(np.abs(p - p[-1]) > 0.01 * scale)
    contact = float(t[moving[-1]] - t[touched[0]]) if touched.size and moving.size else 0.0
    window = t_c / 20.0
    grid = np.arange(t[0], t[-1] - window, 0.25 * window)
    force = (np.interp(grid + window, t, p) - np.interp(grid, t, p)) / window
    return {"t_c": contact, "F_max": float(force.max()), "restitution": float(p[-1] / scale)}


def _hertz_block(cell, radius):
    """(nodes, hexahedra) of the block under the ball: top face y = 0, centred on the
    axis (a node under the pole), cells of size cell within HERTZ_CORE radii of the pole
    across and deep, growing by HERTZ_GROWTH per cell beyond."""
    width, thick = (f * radius for f in HERTZ_BLOCK)
    core = HERTZ_CORE * radius
    half = shapes.graded_axis(0.5 * width, cell, core, HERTZ_GROWTH)
    across = np.concatenate([-half[:0:-1], half])
    depth = -shapes.graded_axis(thick, cell, core, HERTZ_GROWTH)[::-1]
    return shapes.tensor_geometry([across, depth, across]), thick


def _hertz_fe_ball(n, radius, speed, gap, comm, hourglass):
    """Both bodies FE: an O-grid ball (n cells across) ``gap`` above a block of its cell
    size, elastic penalty contact both ways on the patches that can touch (hourglass: the
    ExplicitSolid hourglass options).

    Returns:
        (solid, couplings, ball nodes).
    """
    if n % 4:
        raise ValueError(f"hertz_impact: n = {n} cells across gives the O-grid ball no node "
                         "at its pole (the contact point); use a multiple of 4")
    cell = 2.0 * radius / n
    centre = np.array([0.0, radius + gap, 0.0])
    ball_x, ball_cells = shapes.ball_geometry(centre, radius, n)
    block, thick = _hertz_block(cell, radius)
    mesh = shapes.from_pieces(comm, [block, (ball_x, ball_cells)])
    # contact patches (the rest never touches, and the contact search is over them only):
    # the ball's surface nodes up to the HERTZ_PATCH-th distinct lateral radius from the
    # pole, and the block's top within one cell more
    lower = ball_x[(ball_x[:, 1] < centre[1])
                   & np.isclose(np.linalg.norm(ball_x - centre, axis=1), radius)]
    rings = np.unique(np.round(np.hypot(lower[:, 0], lower[:, 2]) / cell, 6)) * cell
    patch = 1.01 * rings[min(HERTZ_PATCH, len(rings) - 1)]
    tags = tag_boundary_facets(mesh, {
        HERTZ_FACE: lambda x: np.isclose(x[1], 0.0) & (np.hypot(x[0], x[2]) < patch + cell),
        HERTZ_BOTTOM: lambda x: np.isclose(x[1], -thick),
        HERTZ_BALL: lambda x: np.isclose(np.linalg.norm(x.T - centre, axis=1), radius)
        & (np.hypot(x[0], x[2]) < patch) & (x[1] < centre[1])})
    solid = ExplicitSolid(mesh, elastic_aluminium(), bulk_viscosity=(0.0, 0.06), **hourglass)
    solid.fix(tags, HERTZ_BOTTOM)
    split = 0.5 * gap
    solid.set_initial_velocity(lambda x: np.outer([0.0, -speed, 0.0], x[1] > split))
    couplings = [PenaltyFacetContact(solid, tags, HERTZ_BALL, HERTZ_FACE),
                 PenaltyFacetContact(solid, tags, HERTZ_FACE, HERTZ_BALL)]
    return solid, couplings, np.flatnonzero(solid.X0[:solid.num_owned_nodes, 1] > split)


def hertz_impact(method, n, *, speed=HERTZ_SPEED, radius=HERTZ_RADIUS, ratio=1.0,
                 run=HERTZ_RUN, comm=MPI.COMM_WORLD, distributed=None, coupling_options=None,
                 probe=None, hourglass=DEFAULT_HOURGLASS, hourglass_stiffness=0.0,
                 particle_options=None):
    """An elastic aluminium ball (``materials.elastic_aluminium``, no plasticity) dropped
    at ``speed`` on a block of the same material (HERTZ_BLOCK radii wide and thick, bottom
    fixed: the half-space), 3-D, measured against Hertz (:func:`hertz_reference`).

    Methods: "matching" (:class:`MatchingDegreeCoupling`), "plain-hybrid"
    (:class:`PlainHybridCoupling`), both in contact mode so that the ball can leave, and
    "master-slave" (:class:`MasterSlaveCoupling`): the ball is SPH particles (concentric
    shells of spacing dx = 2 R / n, ``sph.shells``: a round surface; its lowest particle's
    volume, or for master-slave its centre, HERTZ_GAP delta_max above the block), the
    block hexahedra of size ratio x dx coupled through its top face. "fe-penalty": the
    ball an O-grid of n cells across (a multiple of 4), the block of the same cell size,
    elastic penalty contact both ways (:class:`PenaltyFacetContact`).

    The figures are :func:`contact_figures` of the ball's momentum, their errors relative
    to the same figures of the exact Hertz history (``hertz_reference``'s
    ``t_c_measured``, ``F_max_measured``).

    Args:
        method: one of :data:`HERTZ_METHODS`.
        n: particles (FE ball: cells) across the ball's diameter.
        speed, radius: impact speed, m/s, and ball radius, m.
        ratio: block cell size over particle spacing (coupled methods).
        run: run length over t_c(Hertz).
        comm: communicator (on several ranks the particles are a DistributedSPH).
        distributed: see :func:`particle_solver`.
        coupling_options: keyword options of the matching or plain hybrid coupling (e.g.
            ``{"virtual_stress": "cell"}``).
        probe: called as probe(simulation, couplings, energy) after every step, with the
            step's ``Simulation.energy()`` (its time is left out of wall_time), e.g.
            benchmarks/hertz_contact.py's energy account.
        hourglass, hourglass_stiffness: the hexahedral FE bodies' viscous and stiffness
            hourglass coefficients (``ExplicitSolid``). The block's cells carry the
            touching particles' load at a few nodes, partly in their hourglass modes
            (docs/coupling.md, "Work-precision").
        particle_options: keyword options of the ball's SPH solver (e.g. ``{"alpha": 0.2,
            "beta": 0.4}``); ignored by fe-penalty.

    Returns:
        dict: t_c_us, F_max_N and their errors against Hertz, restitution, mass_error (the
        ball's mass against the sphere's), energy_error (largest drift of the total energy
        over the impact kinetic energy), interface_heat (the pair work the virtual
        particles gave the block's cells, over the impact kinetic energy; 0 for the other
        methods), penetrations (most particles inside FE cells, or
        ball nodes behind the block face, at any step), wall_time (time loop, probes
        excluded), steps, timings (Simulation.timings: fe, sph, coupling seconds),
        virtual_pair_time (the part of the sph seconds spent on the virtual particles'
        pairs, :func:`virtual_pair_time`),
        particles, cells, dx (particle spacing or ball cell size, m) and the history (t,
        ball momentum).

    Raises:
        ValueError: an unknown method, n below 2, n not a multiple of 4 for
            "fe-penalty", or coupling_options for a method without virtual particles.
    """
    if method not in HERTZ_METHODS:
        raise ValueError(f"hertz_impact: method = {method!r} is not one of {HERTZ_METHODS}")
    if n < 2:
        raise ValueError(f"hertz_impact: n = {n} particles (cells) across the ball; use at "
                         "least 2 (the tests use 12, the report 4 to 20)")
    if coupling_options and method not in ("matching", "plain-hybrid"):
        raise ValueError(f"hertz_impact: coupling_options apply to 'matching' and "
                         f"'plain-hybrid', not {method!r}; drop them")
    ref = hertz_reference(radius=radius, speed=speed)
    gap = HERTZ_GAP * ref["delta_max"]
    material = elastic_aluminium()
    sph = None
    hourglass_options = {"hourglass": hourglass, "hourglass_stiffness": hourglass_stiffness}
    if method == "fe-penalty":
        solid, couplings, ball = _hertz_fe_ball(n, radius, speed, gap, comm,
                                                hourglass_options)
        spacing = 2.0 * radius / n

        def ball_momentum():
            return comm.allreduce(float(np.sum(solid.mass[ball] * solid.v[ball, 1])))
    else:
        spacing = 2.0 * radius / n
        ps = shells(np.zeros(3), 0.0, radius, spacing, material.rho0, axis=1,
                    velocity=[0.0, -speed, 0.0])
        # the particles' volumes (the matching and plain hybrid contact) or their centres
        # (master-slave) a gap above the block
        lift = gap + (0.0 if method == "master-slave" else 0.5 * spacing)
        ps.x[:, 1] += lift - ps.x[:, 1].min()
        block, thick = _hertz_block(ratio * spacing, radius)
        mesh = shapes.from_pieces(comm, [block])
        tags = tag_boundary_facets(mesh, {HERTZ_FACE: lambda x: np.isclose(x[1], 0.0),
                                          HERTZ_BOTTOM: lambda x: np.isclose(x[1], -thick)})
        solid = ExplicitSolid(mesh, material, bulk_viscosity=(0.0, 0.06), **hourglass_options)
        solid.fix(tags, HERTZ_BOTTOM)
        sph = particle_solver(ps, MaterialTable([material]), comm=comm,
                              distributed=distributed, **(particle_options or {}))
        if method == "master-slave":
            couplings = [MasterSlaveCoupling(solid, sph, tags, HERTZ_FACE)]
        else:
            kind = MatchingDegreeCoupling if method == "matching" else PlainHybridCoupling
            couplings = [kind(solid, sph, tags, HERTZ_FACE, mode="contact",
                              **(coupling_options or {}))]

        def ball_momentum():
            p = solver_particles(sph)
            return comm.allreduce(float(np.sum(p.m[:p.n_owned] * p.v[:p.n_owned, 1])))
    sim = Simulation(solid=solid, particles=sph, couplings=couplings)
    energy = sim.energy()
    kinetic0 = energy["fe_kinetic"] + energy["sph_kinetic"]
    mass = kinetic0 * 2.0 / speed ** 2
    history = [(0.0, ball_momentum(), energy["total"], 0)]
    probe_time = [0.0]

    def record(s):
        start = time.perf_counter()
        energy = s.energy()
        history.append((s.t, ball_momentum(), energy["total"],
                        max(c.penetrations() for c in couplings)))
        if probe is not None:
            probe(s, couplings, energy)
        probe_time[0] += time.perf_counter() - start

    start = time.perf_counter()
    steps = sim.run(run * ref["t_c"], callback=record)
    wall = time.perf_counter() - start - probe_time[0]
    t, p, total, inside = (np.array(column) for column in zip(*history))
    figures = contact_figures(t, p, mass * speed, ref["t_c"])
    return {"method": method, "n": n, "t_c_us": figures["t_c"] * 1e6,
            "t_c_error": abs(figures["t_c"] / ref["t_c_measured"] - 1.0),
            "F_max_N": figures["F_max"],
            "F_max_error": abs(figures["F_max"] / ref["F_max_measured"] - 1.0),
            "restitution": figures["restitution"], "mass_error": abs(mass / ref["mass"] - 1.0),
            "energy_error": energy_error(total, kinetic0),
            "interface_heat": comm.allreduce(sum(getattr(c, "absorbed_energy", 0.0)
                                                 for c in couplings)) / kinetic0,
            "penetrations": int(inside.max()),
            "wall_time": wall, "steps": steps, "timings": dict(sim.timings),
            "virtual_pair_time": virtual_pair_time(sph),
            "particles": 0 if sph is None else comm.allreduce(solver_particles(sph).n_owned),
            "cells": comm.allreduce(solid.num_cells), "dx": spacing, "history": (t, p)}
