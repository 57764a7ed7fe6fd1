"""Explosive detonated at both ends inside a steel shell: 2-D axial section or 3-D cylinder.

The axial section of a cylinder test (verification.md section 5 and 7): a charge of HMX
particles (the proxy for JO-9159) between two FE steel walls (304 stainless, the proxy for
HR2), detonated on the axis at the top and at the bottom. The two detonation waves meet at
mid-length and drive the walls outward; near the collision plane they are pushed harder
than at a quarter of the length. Plane strain makes the section a slab charge between two
plates (no hoop stress): the Gurney estimate is the symmetric sandwich's
``V = sqrt(2E) (M/C + 1/3)^(-1/2)`` (M one plate, C the charge, per unit area). With
``--dim 3`` the scene is the full cylinder (an FE tube around a particle cylinder) and the
estimate the cylinder's ``V = sqrt(2E) (M/C + 1/2)^(-1/2)`` per unit length.

Geometry (usual cylinder-test proportions, chosen here since the source gives none):
charge diameter 20 mm, length 60 mm (3 diameters), wall 2 mm, walls as long as the charge.
Coupling: the matching-degree coupling with virtual particles at the products' density
(``virtual_density="particles"``) and the variational force transfer, as in
benchmarks/gurney.py (docs/detonation.md says why). The walls' inner faces also carry a
non-penetration guard (the master-slave push-back: a product particle found behind an inner
facet is put back on it with a momentum-conserving plastic impulse, its energy accounted);
``--no-guard`` runs the coupling alone. The smoothing length of the products is bounded by
4 initial h (``h_max``): products venting round the wall ends into vacuum would grow it
without limit.

Writes into --output: history.csv (outer wall position at the collision and the quarter
planes, detonation-front and collision-site positions, energies), cut_05us.png,
cut_10us.png, cut_17us.png (mesh and particles), wall_radius.png, collision.png,
shell.xdmf (mesh fields) and particles.pvd (ParaView), summary.md. With --checkpoint-every
or --stop-after it keeps a checkpoint in OUTPUT/checkpoint (the scene and the loop's
history); --resume goes on from it, appending to the same files.

Run:
    /usr/bin/python3 demos/detonation_cylinder.py --quick
    /usr/bin/python3 demos/detonation_cylinder.py --resolution 40 --output out/det
    /usr/bin/python3 demos/detonation_cylinder.py --dim 3 --quick --output out/det3
    /usr/bin/python3 demos/detonation_cylinder.py --dim 3 --resolution 28 --output out/d28 \
        --checkpoint-every 200 --stop-after 2000      # then the same with --resume
"""

import argparse
import csv
import json
import logging
import os
import time

import numpy as np
from mpi4py import MPI

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph.coupling import MasterSlaveCoupling, MatchingDegreeCoupling
from dolfinx_sph.detonation import InitiationPoint, ProgrammedBurn
from dolfinx_sph.fe.shapes import box_geometry, from_pieces, tube
from dolfinx_sph.io import ParticleOutput, XDMFOutput
from dolfinx_sph.materials import MaterialTable, hmx_jo9159_proxy, stainless_304_hr2_proxy
from dolfinx_sph.sph import SPHSolver, box, cylinder

#: Charge radius, length and wall thickness, m.
RADIUS, LENGTH, WALL = 0.010, 0.060, 0.002
#: Gurney constant sqrt(2E) of HMX, m/s, commonly quoted [U] (verification.md section 5).
GURNEY_HMX = 2970.0
#: Times of the PNG cuts, s (the issue's 5, 10 and 17 us).
CUTS = (5e-6, 10e-6, 17e-6)
#: End time of --quick, s.
QUICK_END = 8e-6
#: Particles across the charge in --quick runs, by dimension.
QUICK_ACROSS = {2: 20, 3: 10}
#: Facet tags: the walls' inner faces, and every other wall face.
INNER, OTHER = 1, 2
#: Bound of the products' smoothing length, in initial smoothing lengths (h_max).
H_MAX_FACTOR = 4.0


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dim", type=int, choices=(2, 3), default=2,
                        help="2: plane-strain axial section; 3: the full cylinder")
    parser.add_argument("--resolution", type=int, default=40,
                        help="particles across the charge diameter")
    parser.add_argument("--t-end", type=float, default=17e-6, help="end time, s")
    parser.add_argument("--output", default="output/detonation_cylinder")
    parser.add_argument("--quick", action="store_true",
                        help="coarse run: 20 particles across, to 8 us (under a minute)")
    parser.add_argument("--no-guard", dest="guard", action="store_false",
                        help="no non-penetration guard on the inner faces (the coupling alone)")
    parser.add_argument("--checkpoint-every", type=_steps, default=0, metavar="STEPS",
                        help="write OUTPUT/checkpoint every STEPS steps (0: only at --stop-after)")
    parser.add_argument("--stop-after", type=_steps, default=0, metavar="STEPS",
                        help="stop after STEPS steps of this call, with a checkpoint (a batch "
                             "job's time limit); go on with --resume")
    parser.add_argument("--resume", action="store_true",
                        help="go on from OUTPUT/checkpoint (same --dim, --resolution or "
                             "--quick, and guard)")
    return parser.parse_args(argv)


def _steps(text):
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} steps: give 0 or more")
    return value


def build(n_across, dim, *, guard=True):
    """Mesh (two walls in 2-D, a tube in 3-D), particles, burn, coupling, Simulation; the
    last item is the non-penetration guard (None without ``guard``)."""
    dx = 2.0 * RADIUS / n_across
    cell = 2.0 * dx  # FE cell size along the walls (L/dx = 2)
    n_axial = int(round(LENGTH / cell))
    n_thick = max(2, int(round(WALL / cell)))
    steel, hmx = stainless_304_hr2_proxy(), hmx_jo9159_proxy()
    if dim == 2:
        pieces = [box_geometry([RADIUS, 0.0], [RADIUS + WALL, LENGTH], [n_thick, n_axial]),
                  box_geometry([-RADIUS - WALL, 0.0], [-RADIUS, LENGTH], [n_thick, n_axial])]
        mesh = from_pieces(MPI.COMM_SELF, pieces)
        ps = box([-RADIUS, 0.0], [RADIUS, LENGTH], dx, hmx.rho0, e0=hmx.e_initial)
    else:
        n_around = 4 * int(np.ceil(2.0 * np.pi * RADIUS / cell / 4))  # nodes on y = 0
        mesh = tube(MPI.COMM_SELF, RADIUS, RADIUS + WALL, LENGTH, n_thick, n_around, n_axial)
        # the inner surface is a polygon inscribed in the circle: the charge stays half a
        # spacing inside its flat facets
        r_charge = RADIUS * np.cos(np.pi / n_around) - 0.5 * dx
        ps = cylinder([0.0, 0.0, 0.5 * LENGTH], r_charge, LENGTH, dx, hmx.rho0,
                      e0=hmx.e_initial)
    # every wall face couples: products also flow round the wall ends
    tags = tag_boundary_facets(mesh, {OTHER: lambda x: np.full(x.shape[1], True),
                                      INNER: lambda x: np.isclose(radial(x[:dim].T), RADIUS)})
    solid = ExplicitSolid(mesh, steel)
    table = MaterialTable([hmx])
    ends = [np.zeros(dim), np.zeros(dim)]
    ends[1][dim - 1] = LENGTH
    burn = ProgrammedBurn(ps, table, initiations=[InitiationPoint(e) for e in ends])
    # the volume-weighted density rate: products expanded next to the dense charge
    # (and at the axis) otherwise take its rate and reach density <= 0 (docs/detonation.md)
    sph = SPHSolver(ps, table, burn=burn, evolve_h=True, density="continuity_volume",
                    h_max=H_MAX_FACTOR * float(ps.h.max()))
    coupling = MatchingDegreeCoupling(solid, sph, tags, (INNER, OTHER), transfer="volume",
                                      virtual_density="particles")
    couplings = [coupling]
    if guard:
        couplings.append(MasterSlaveCoupling(solid, sph, tags, INNER))
    sim = Simulation(solid=solid, particles=sph, couplings=couplings)
    return sim, solid, sph, coupling, dx, steel, hmx, couplings[1] if guard else None


def radial(x):
    """Distance from the charge's axis (|x| in the 2-D section, the x-y radius in 3-D)."""
    return np.abs(x[:, 0]) if x.shape[1] == 2 else np.hypot(x[:, 0], x[:, 1])


def radial_velocity(x, v):
    """Outward radial velocity."""
    r = np.maximum(radial(x), 1e-30)
    return (x[:, 0] * v[:, 0] + (x[:, 1] * v[:, 1] if x.shape[1] == 3 else 0.0)) / r


def _sides(x):
    """The walls as groups of points: the two walls of the 2-D section, the one tube."""
    if x.shape[1] == 2:
        return [x[:, 0] > 0.0, x[:, 0] < 0.0]
    return [np.ones(len(x), dtype=bool)]


def outer_nodes(solid, height):
    """Outer-surface nodes of the wall(s) in the axial layer nearest to ``height``."""
    X = solid.X0
    axial = X[:, -1]
    on = np.flatnonzero(np.isclose(radial(X), RADIUS + WALL))
    layer = np.abs(axial[on] - height)
    return on[layer <= layer.min() + 1e-9 * LENGTH]


def _surface_layers(solid, side, radius):
    """One wall's surface nodes that started at ``radius`` (RADIUS: the inner surface,
    RADIUS + WALL: the outer one), and the axial layer of each (0 at the bottom)."""
    X = solid.X0
    on = np.flatnonzero(np.isclose(radial(X), radius) & _sides(X)[side])
    return on, np.unique(np.round(X[on, -1] / LENGTH, 9), return_inverse=True)[1]


def surface_profile(solid, side, radius):
    """Current (axial positions, radius) of one wall's surface (see :func:`_surface_layers`),
    per axial layer."""
    on, index = _surface_layers(solid, side, radius)
    cur = solid.x[on]
    count = np.bincount(index)
    return (np.bincount(index, weights=cur[:, -1]) / count,
            np.bincount(index, weights=radial(cur)) / count)


def surface_radius(solid, x, side, radius):
    """Radius of one wall's surface (see :func:`_surface_layers`) interpolated at the points
    x from its nodes: along the height between axial layers (2-D: the wall is a line
    there), and in 3-D also around the tube between the nodes of a layer, so that a tube
    that bulges unevenly around its circumference is followed node by node."""
    z, r = surface_profile(solid, side, radius)
    if x.shape[1] == 2:
        return np.interp(x[:, -1], z, r)
    on, layer = _surface_layers(solid, side, radius)
    cur = solid.x
    angle = np.arctan2(x[:, 1], x[:, 0])
    # the radius of every layer at every point's angle (layers x points)
    around = np.empty((len(z), len(x)))
    for k in range(len(z)):
        nodes = on[layer == k]
        theta = np.arctan2(cur[nodes, 1], cur[nodes, 0])
        around[k] = np.interp(angle, theta, radial(cur[nodes]), period=2.0 * np.pi)
    upper = np.clip(np.searchsorted(z, x[:, -1]), 1, len(z) - 1)
    w = np.clip((x[:, -1] - z[upper - 1]) / (z[upper] - z[upper - 1]), 0.0, 1.0)
    points = np.arange(len(x))
    return (1.0 - w) * around[upper - 1, points] + w * around[upper, points]


#: Margin of the "beyond the outer surface" test, in particle spacings: the interpolated
#: surface of :func:`surface_radius` is exact only at the nodes (a 3-D layer's nodes do not
#: stay at one height; where a wall end flares, particles on the inner facets sat 1 % of a
#: spacing beyond the interpolated inner surface).
BEYOND_MARGIN = 0.05


def crossed_walls(solid, ps, vented, dx):
    """Particles that went through a wall: beyond its outer surface at their height
    (:func:`surface_radius`, by more than :data:`BEYOND_MARGIN` dx) without having left
    the charge round the ends of the walls (``vented``, by global id, updated here: a
    particle beyond the end of a wall's inner surface is marked for good). A particle on
    its way through is inside a cell, which the coupling counts exactly
    (:meth:`~dolfinx_sph.coupling.MatchingDegreeCoupling.penetrations`)."""
    n = ps.n_owned
    x, gid = ps.x[:n], ps.gid[:n]
    count = 0
    for side, mine in enumerate(_sides(x)):
        z_inner, _ = surface_profile(solid, side, RADIUS)
        beside = (x[:, -1] > z_inner.min()) & (x[:, -1] < z_inner.max())
        vented[gid[~beside & mine]] = True
        r_outer = surface_radius(solid, x, side, RADIUS + WALL)
        beyond = mine & beside & (radial(x) > r_outer + BEYOND_MARGIN * dx)
        count += int(np.sum(beyond & ~vented[gid]))
    return count


def fronts(ps, dx, p_cut):
    """Detonation fronts on the axis (bottom wave's top, top wave's bottom) and the axial
    position of the largest pressure there."""
    n = ps.n_owned
    axis = radial(ps.x[:n]) < 2.0 * dx
    y, p = ps.x[:n, -1][axis], ps.p[:n][axis]
    hot = p > p_cut
    low = y[hot & (y < 0.5 * LENGTH)]
    high = y[hot & (y >= 0.5 * LENGTH)]
    return (float(low.max()) if low.size else np.nan,
            float(high.min()) if high.size else np.nan,
            float(y[np.argmax(p)]) if y.size else np.nan)


def plot_cut(path, solid, ps, t, dx):
    """Mesh and particles in the plane of the section (3-D: the cut y = 0)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    fig, ax = plt.subplots(figsize=(5, 7))
    x, cells = solid.x, solid.cells
    if x.shape[1] == 2:
        polys = x[cells[:, [0, 1, 3, 2]]]
        n = ps.n_owned
        pts, keep = ps.x[:n], np.ones(n, dtype=bool)
    else:
        # the cell faces lying on the reference plane y = 0, drawn in (x, z)
        on = np.abs(solid.X0[:, 1]) < 1e-9 * LENGTH
        faces = [c[on[c]] for c in cells if on[c].sum() == 4]
        polys = []
        for f in faces:
            p = x[f][:, [0, 2]]
            order = np.argsort(np.arctan2(*(p - p.mean(axis=0)).T[::-1]))
            polys.append(p[order])
        polys = np.array(polys).reshape(-1, 4, 2)
        n = ps.n_owned
        pts, keep = ps.x[:n][:, [0, 2]], np.abs(ps.x[:n, 1]) < 0.5 * dx
    ax.add_collection(PolyCollection(polys * 1e3, facecolor="lightsteelblue", edgecolor="k",
                                     linewidth=0.3))
    sc = ax.scatter(pts[keep, 0] * 1e3, pts[keep, 1] * 1e3, c=ps.p[:n][keep] / 1e9, s=2,
                    cmap="inferno", vmin=0.0)
    fig.colorbar(sc, ax=ax, label="pressure, GPa")
    ax.set_aspect("equal")
    ax.autoscale()
    ax.set_xlabel("x, mm")
    ax.set_ylabel("axial position, mm")
    ax.set_title(f"t = {t * 1e6:.1f} us" + (" (cut y = 0)" if x.shape[1] == 3 else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    """Run the demo; return its figures (wall velocities, crossings, energy, wall time), or
    where --stop-after stopped it, {"stopped": True, "t": ..., "steps": ...}."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if MPI.COMM_WORLD.size > 1:
        raise SystemExit("detonation_cylinder.py: the FE-SPH coupling is serial; run it on "
                         "one rank")
    n_across = QUICK_ACROSS[args.dim] if args.quick else args.resolution
    # the coarse run stops before the walls have doubled their distance from the axis:
    # from there on particles leak through them at this resolution (docs/detonation.md)
    t_end = min(args.t_end, QUICK_END) if args.quick else args.t_end
    out = args.output
    checkpoint = os.path.join(out, "checkpoint")
    if args.resume and not os.path.exists(os.path.join(checkpoint, _SCENE_FILE)):
        raise SystemExit(f"detonation_cylinder.py --resume: no checkpoint in '{checkpoint}'; "
                         "write one first with --checkpoint-every or --stop-after")
    scene = {"dim": args.dim, "across": n_across, "guard": args.guard}
    if args.resume:
        _check_scene(checkpoint, scene)
    os.makedirs(out, exist_ok=True)
    sim, solid, sph, coupling, dx, steel, hmx, guard = build(n_across, args.dim,
                                                             guard=args.guard)
    ps = sph.ps
    mid, quarter = outer_nodes(solid, 0.5 * LENGTH), outer_nodes(solid, 0.25 * LENGTH)
    loop = _LoopState(int(ps.gid[:ps.n_owned].max()) + 1, sim.energy()["total"])
    if args.resume:
        loop.restore(sim.load_checkpoint(checkpoint))
    c = loop.counters
    xdmf = XDMFOutput(solid, os.path.join(out, "shell.xdmf"),
                      fields=("displacement", "velocity", "pressure", "plastic_strain"),
                      append=args.resume)
    parts = ParticleOutput(sph, os.path.join(out, "particles.pvd"),
                           fields=("velocity", "pressure", "density", "burn"),
                           comm=MPI.COMM_SELF, times=loop.written)
    write_every = 1e-6
    start, steps_here = time.perf_counter(), 0
    while True:
        t = sim.t
        e = sim.energy()
        lo, hi, peak = fronts(ps, dx, 0.5 * hmx.eos.p_cj)
        loop.rows.append({
            "t": t, "x_mid": float(radial(solid.x[mid]).mean()),
            "x_quarter": float(radial(solid.x[quarter]).mean()),
            "v_mid": float(radial_velocity(solid.x[mid], solid.v[mid]).mean()),
            "v_quarter": float(radial_velocity(solid.x[quarter], solid.v[quarter]).mean()),
            "front_bottom": lo, "front_top": hi, "peak_y": peak,
            "through_shell": c["now_crossed"], "inside_cells": c["now_inside"],
            "pushed_back": c["now_pushed"], "energy_total": e["total"],
            "fe_kinetic": e["fe_kinetic"], "sph_kinetic": e["sph_kinetic"],
            "sph_internal": e["sph_internal"]})
        if t >= c["next_write"] - 1e-15:
            xdmf.write(t)
            parts.write(t)
            c["next_write"] += write_every
        for tc in CUTS:
            if tc not in loop.cuts_done and t >= tc * (1.0 - 1e-9):
                plot_cut(os.path.join(out, f"cut_{tc * 1e6:02.0f}us.png"), solid, ps, t, dx)
                loop.cuts_done.append(tc)
        if t >= t_end * (1.0 - 1e-12):
            break
        dt = min(sim.stable_time_step(), t_end - t)
        for tc in CUTS:  # land on the cut times
            if t < tc < t + dt:
                dt = tc - t
        sim.step(dt)
        steps_here += 1
        c["now_inside"] = coupling.penetrations()
        c["now_crossed"] = crossed_walls(solid, ps, loop.vented, dx)
        c["inside"] = max(c["inside"], c["now_inside"])
        c["crossed"] = max(c["crossed"], c["now_crossed"])
        if guard is not None:
            c["now_pushed"] = guard.diagnostics["penetrations"]
            c["pushed"] = max(c["pushed"], c["now_pushed"])
            c["pushed_steps"] += c["now_pushed"] > 0
            c["guard_impulse"] += guard.diagnostics["impulse"]
        if not np.isfinite(ps.x[:ps.n_owned]).all() or not np.isfinite(solid.v).all():
            raise FloatingPointError(f"NaN at t = {sim.t:.3e} s")
        stop = args.stop_after and steps_here >= args.stop_after
        if stop or (args.checkpoint_every and sim.step_count % args.checkpoint_every == 0):
            loop.save(sim, checkpoint, scene, parts.times, time.perf_counter() - start)
        if stop:
            xdmf.close()
            print(f"stopped after {steps_here} steps at t = {sim.t:.4e} s "
                  f"(step {sim.step_count}); go on with --resume")
            return {"stopped": True, "t": sim.t, "steps": sim.step_count}
    wall_time = c["wall_time"] + time.perf_counter() - start
    xdmf.close()
    rows = loop.rows
    with open(os.path.join(out, "history.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    h = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    # collision: the first time the two fronts are less than two spacings apart
    gap = h["front_top"] - h["front_bottom"]
    met = np.flatnonzero(np.isfinite(gap) & (gap < 2.0 * dx))
    t_collision = float(h["t"][met[0]]) if met.size else np.nan
    if args.dim == 2:
        # a slab charge between two plates: the symmetric sandwich, per unit area
        M, C = steel.rho0 * WALL, hmx.rho0 * 2.0 * RADIUS
        v_gurney = GURNEY_HMX / np.sqrt(M / C + 1.0 / 3.0)
    else:
        # the cylinder, per unit length (verification.md section 5)
        M = steel.rho0 * np.pi * ((RADIUS + WALL) ** 2 - RADIUS ** 2)
        C = hmx.rho0 * np.pi * RADIUS ** 2
        v_gurney = GURNEY_HMX / np.sqrt(M / C + 0.5)
    energy = sim.energy()
    outward = float(np.sum(solid.mass * radial_velocity(solid.x, solid.v)))
    figures = {
        "v_mid": float(h["v_mid"][-1]), "v_quarter": float(h["v_quarter"][-1]),
        "x_mid": float(h["x_mid"][-1]), "x_quarter": float(h["x_quarter"][-1]),
        "gurney": float(v_gurney), "dim": args.dim, "t_collision": t_collision,
        "t_collision_expected": 0.5 * LENGTH / hmx.eos.D_cj,
        "crossings": c["crossed"], "inside_cells_max": c["inside"], "guard": guard is not None,
        "pushed_back_max": c["pushed"], "pushed_back_steps": c["pushed_steps"],
        # what the guard gave the walls, against the outward momentum they have (none
        # yet in a run stopped before the shell moves: no share to give)
        "guard_impulse_share": c["guard_impulse"] / outward if outward > 0.0 else float("nan"),
        "vented": int(loop.vented.sum()),
        "energy_error": energy["total"] / c["energy0"] - 1.0,
        "wall_time": wall_time, "steps": sim.step_count, "particles": ps.n_owned,
        "cells": solid.num_cells, "dx": dx, "finite": bool(np.isfinite(h["x_mid"]).all()),
    }
    _plots(out, h, figures)
    _summary(out, figures, t_end, n_across)
    print(open(os.path.join(out, "summary.md")).read())
    return figures


#: History columns that count particles (restored as integers from a checkpoint).
_COUNT_COLUMNS = ("through_shell", "inside_cells", "pushed_back")
#: The scene's options in a checkpoint folder, checked before a resumed run builds it.
_SCENE_FILE = "scene.json"


class _LoopState:
    """What the loop keeps besides the scene: history rows, counters (crossings,
    penetrations, the guard's pushes and impulse, the next output instant, the wall time
    of earlier calls, the initial energy), the vented particles, the cuts drawn and the
    particle instants written. Saved with the scene's checkpoint."""

    def __init__(self, n_ids, energy0):
        self.rows, self.cuts_done, self.written = [], [], []
        self.vented = np.zeros(n_ids, dtype=bool)
        self.counters = {"energy0": energy0, "inside": 0, "crossed": 0, "now_inside": 0,
                         "now_crossed": 0, "now_pushed": 0, "pushed": 0, "pushed_steps": 0,
                         "guard_impulse": 0.0, "next_write": 0.0, "wall_time": 0.0}

    def save(self, sim, folder, scene, written, elapsed):
        """Checkpoint the scene with this state (elapsed: this call's wall time so far)."""
        counters = dict(self.counters, wall_time=self.counters["wall_time"] + elapsed)
        keys = list(self.rows[0])
        sim.save_checkpoint(folder, extra={
            "row_keys": np.array(keys),
            "rows": np.array([[row[k] for k in keys] for row in self.rows], dtype=float),
            "counter_keys": np.array(list(counters)),
            "counters": np.array(list(counters.values()), dtype=float),
            "vented": self.vented, "cuts_done": np.array(self.cuts_done, dtype=float),
            "written": np.array(written, dtype=float)})
        with open(os.path.join(folder, _SCENE_FILE), "w") as f:
            json.dump(scene, f)

    def restore(self, extra):
        """Take the state saved with a checkpoint (``Simulation.load_checkpoint``'s
        return), with the types of a fresh state."""
        keys = [str(k) for k in extra["row_keys"]]
        self.rows = [{k: int(v) if k in _COUNT_COLUMNS else float(v) for k, v in zip(keys, row)}
                     for row in extra["rows"]]
        self.counters = {str(k): type(self.counters[str(k)])(v)
                         for k, v in zip(extra["counter_keys"], extra["counters"])}
        self.vented = extra["vented"].copy()
        self.cuts_done = [float(t) for t in extra["cuts_done"]]
        self.written = [float(t) for t in extra["written"]]


def _check_scene(folder, scene):
    """Refuse to resume a checkpoint of another scene, before anything is built."""
    path = os.path.join(folder, _SCENE_FILE)
    with open(path) as f:
        saved = json.load(f)
    if saved != scene:
        raise SystemExit(f"detonation_cylinder.py --resume: the checkpoint in '{folder}' is "
                         f"of the scene {saved}, these options give {scene}: resume with "
                         "the options of the run that wrote it")


def _plots(out, h, fig_values):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = h["t"] * 1e6
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(t, h["x_mid"] * 1e3, label="collision plane (y = L/2)")
    ax.plot(t, h["x_quarter"] * 1e3, label="quarter plane (y = L/4)")
    ax.set_xlabel("t, us")
    ax.set_ylabel("outer wall radius, mm")
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "wall_radius.png"), dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(t, h["front_bottom"] * 1e3, label="front from the bottom")
    ax.plot(t, h["front_top"] * 1e3, label="front from the top")
    ax.plot(t, h["peak_y"] * 1e3, ".", ms=2, label="largest pressure on the axis")
    ax.axhline(0.5 * LENGTH * 1e3, color="k", ls=":", lw=0.8)
    ax.set_xlabel("t, us")
    ax.set_ylabel("axial position, mm")
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "collision.png"), dpi=110)
    plt.close(fig)


def _summary(out, f, t_end, n_across):
    lines = [
        "# Detonation cylinder (" + ("2-D plane-strain axial section" if f["dim"] == 2
                                     else "3-D, the full cylinder") + ")", "",
        f"charge 2 x {RADIUS * 1e3:.0f} mm wide, {LENGTH * 1e3:.0f} mm long (HMX, proxy for "
        f"JO-9159); walls {WALL * 1e3:.0f} mm (304 stainless, proxy for HR2); detonators on "
        f"the axis at both ends", "",
        "| quantity | value |", "|---|---|",
        f"| particles across the charge | {n_across} (dx = {f['dx'] * 1e3:.2f} mm) |",
        f"| particles / FE cells | {f['particles']} / {f['cells']} |",
        f"| steps to t = {t_end * 1e6:.1f} us | {f['steps']} |",
        f"| wall time | {f['wall_time']:.1f} s |",
        f"| collision of the fronts | {f['t_collision'] * 1e6:.2f} us (L / 2D = "
        f"{f['t_collision_expected'] * 1e6:.2f} us) |",
        f"| outer wall at the collision plane | x = {f['x_mid'] * 1e3:.2f} mm, "
        f"v = {f['v_mid']:.0f} m/s |",
        f"| outer wall at the quarter plane | x = {f['x_quarter'] * 1e3:.2f} mm, "
        f"v = {f['v_quarter']:.0f} m/s |",
        f"| Gurney ({'symmetric sandwich' if f['dim'] == 2 else 'cylinder'}) | "
        f"{f['gurney']:.0f} m/s |",
        f"| particles through the shell (max at any step) | {f['crossings']} |",
        f"| particles inside FE cells (max at any step) | {f['inside_cells_max']} |",
        *([f"| put back by the guard (max per step; steps with any) | "
           f"{f['pushed_back_max']}; {f['pushed_back_steps']} of {f['steps']} |",
           f"| the guard's impulse (of the walls' outward momentum) | "
           f"{f['guard_impulse_share']:.2e} |"] if f["guard"] else
          ["| non-penetration guard | off (--no-guard) |"]),
        f"| particles vented round the wall ends | {f['vented']} |",
        f"| energy balance (total drift) | {f['energy_error']:+.3%} |", ""]
    with open(os.path.join(out, "summary.md"), "w") as fh:
        fh.write("\n".join(lines))


if __name__ == "__main__":
    main()
