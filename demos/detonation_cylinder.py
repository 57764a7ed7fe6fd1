"""Explosive detonated at both ends inside a steel shell: 2-D plane-strain axial section.

The axial section of a cylinder test (verification.md section 5 and 7): a charge of HMX
particles (the proxy for JO-9159) between two FE steel walls (304 stainless, the proxy for
HR2), detonated on the axis at the top and at the bottom. The two detonation waves meet at
mid-length and drive the walls outward; near the collision plane they are pushed harder
than at a quarter of the length. Plane strain makes the section a slab charge between two
plates (no hoop stress): the Gurney estimate is the symmetric sandwich's
``V = sqrt(2E) (M/C + 1/3)^(-1/2)`` (M one plate, C the charge, per unit area).

Geometry (usual cylinder-test proportions, chosen here since the source gives none):
charge diameter 20 mm, length 60 mm (3 diameters), wall 2 mm, walls as long as the charge.
Coupling: the matching-degree coupling with virtual particles at the products' density
(``virtual_density="particles"``) and the variational force transfer, as in
benchmarks/gurney.py (docs/detonation.md says why).

Writes into --output: history.csv (outer wall position at the collision and the quarter
planes, detonation-front and collision-site positions, energies), cut_05us.png,
cut_10us.png, cut_17us.png (mesh and particles), wall_radius.png, collision.png,
shell.xdmf (mesh fields) and particles.pvd (ParaView), summary.md.

Run:
    /usr/bin/python3 demos/detonation_cylinder.py --quick
    /usr/bin/python3 demos/detonation_cylinder.py --resolution 40 --output out/det
"""

import argparse
import csv
import logging
import os
import time

import numpy as np
from mpi4py import MPI

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph.coupling import MatchingDegreeCoupling
from dolfinx_sph.detonation import InitiationPoint, ProgrammedBurn
from dolfinx_sph.fe.shapes import box_geometry, from_pieces
from dolfinx_sph.io import ParticleOutput, XDMFOutput
from dolfinx_sph.materials import MaterialTable, hmx_jo9159_proxy, stainless_304_hr2_proxy
from dolfinx_sph.sph import SPHSolver, box

#: Charge radius, length and wall thickness, m.
RADIUS, LENGTH, WALL = 0.010, 0.060, 0.002
#: Gurney constant sqrt(2E) of HMX, m/s, commonly quoted [U] (verification.md section 5).
GURNEY_HMX = 2970.0
#: Times of the PNG cuts, s (the issue's 5, 10 and 17 us).
CUTS = (5e-6, 10e-6, 17e-6)
#: End time of --quick, s.
QUICK_END = 8e-6


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dim", type=int, choices=(2,), default=2,
                        help="2: plane-strain axial section (3-D not available yet)")
    parser.add_argument("--resolution", type=int, default=40,
                        help="particles across the charge diameter")
    parser.add_argument("--t-end", type=float, default=17e-6, help="end time, s")
    parser.add_argument("--output", default="output/detonation_cylinder")
    parser.add_argument("--quick", action="store_true",
                        help="coarse run: 20 particles across, to 8 us (under a minute)")
    return parser.parse_args(argv)


def build(n_across):
    """Mesh (two walls), particles, burn, coupling and the Simulation."""
    dx = 2.0 * RADIUS / n_across
    cell = 2.0 * dx  # FE cell size along the walls (L/dx = 2)
    n_axial = int(round(LENGTH / cell))
    n_thick = max(2, int(round(WALL / cell)))
    pieces = [box_geometry([RADIUS, 0.0], [RADIUS + WALL, LENGTH], [n_thick, n_axial]),
              box_geometry([-RADIUS - WALL, 0.0], [-RADIUS, LENGTH], [n_thick, n_axial])]
    mesh = from_pieces(MPI.COMM_SELF, pieces)
    # every wall face couples: products also flow round the wall ends
    tags = tag_boundary_facets(mesh, {1: lambda x: np.full(x.shape[1], True)})
    steel, hmx = stainless_304_hr2_proxy(), hmx_jo9159_proxy()
    solid = ExplicitSolid(mesh, steel)
    table = MaterialTable([hmx])
    ps = box([-RADIUS, 0.0], [RADIUS, LENGTH], dx, hmx.rho0, e0=hmx.e_initial)
    burn = ProgrammedBurn(ps, table, initiations=[InitiationPoint([0.0, 0.0]),
                                                  InitiationPoint([0.0, LENGTH])])
    sph = SPHSolver(ps, table, burn=burn, evolve_h=True)
    coupling = MatchingDegreeCoupling(solid, sph, tags, 1, transfer="volume",
                                      virtual_density="particles")
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling])
    return sim, solid, sph, coupling, dx, steel, hmx


def outer_nodes(solid, y):
    """Outer-surface node of each wall nearest to height y (reference configuration)."""
    X = solid.X0
    out = []
    for side in (1.0, -1.0):
        on = np.flatnonzero(np.isclose(side * X[:, 0], RADIUS + WALL))
        out.append(on[np.argmin(np.abs(X[on, 1] - y))])
    return np.array(out)


def wall_surface(solid, face):
    """Current x of each wall's ``face`` ("inner" or "outer") as (heights, |x|) per wall."""
    X, cur = solid.X0, solid.x
    offset = RADIUS if face == "inner" else RADIUS + WALL
    out = []
    for side in (1.0, -1.0):
        on = np.flatnonzero(np.isclose(side * X[:, 0], offset))
        on = on[np.argsort(X[on, 1])]
        out.append((side, cur[on, 1], side * cur[on, 0]))
    return out


def crossed_walls(solid, ps, vented):
    """Particles that went through a wall: beyond its inner surface at their height
    without having left the charge round the ends of the walls (``vented``, by global id,
    updated here: a particle beyond the end of a wall is marked for good)."""
    n = ps.n_owned
    x, gid = ps.x[:n], ps.gid[:n]
    count = 0
    for side, ys, xs in wall_surface(solid, "inner"):
        beside = (x[:, 1] > ys.min()) & (x[:, 1] < ys.max())
        vented[gid[~beside & (side * x[:, 0] > 0.0)]] = True
        beyond = beside & (side * x[:, 0] > np.interp(x[:, 1], ys, xs))
        count += int(np.sum(beyond & ~vented[gid]))
    return count


def fronts(ps, dx, p_cut):
    """Detonation fronts on the axis (bottom wave's top, top wave's bottom) and the height
    of the largest pressure there."""
    n = ps.n_owned
    axis = np.abs(ps.x[:n, 0]) < 2.0 * dx
    y, p = ps.x[:n, 1][axis], ps.p[:n][axis]
    hot = p > p_cut
    low = y[hot & (y < 0.5 * LENGTH)]
    high = y[hot & (y >= 0.5 * LENGTH)]
    return (float(low.max()) if low.size else np.nan,
            float(high.min()) if high.size else np.nan, float(y[np.argmax(p)]))


def plot_cut(path, solid, ps, t):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    fig, ax = plt.subplots(figsize=(5, 7))
    polys = solid.x[solid.cells[:, [0, 1, 3, 2]]] * 1e3
    ax.add_collection(PolyCollection(polys, facecolor="lightsteelblue", edgecolor="k",
                                     linewidth=0.3))
    n = ps.n_owned
    sc = ax.scatter(ps.x[:n, 0] * 1e3, ps.x[:n, 1] * 1e3, c=ps.p[:n] / 1e9, s=2,
                    cmap="inferno", vmin=0.0)
    fig.colorbar(sc, ax=ax, label="pressure, GPa")
    ax.set_aspect("equal")
    ax.autoscale()
    ax.set_xlabel("x, mm")
    ax.set_ylabel("y (axial), mm")
    ax.set_title(f"t = {t * 1e6:.1f} us")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    """Run the demo; return its figures (wall velocities, crossings, energy, wall time)."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if MPI.COMM_WORLD.size > 1:
        raise SystemExit("detonation_cylinder.py: the FE-SPH coupling is serial; run it on "
                         "one rank")
    n_across = 20 if args.quick else args.resolution
    # the coarse run stops before the walls have doubled their distance from the axis:
    # from there on particles leak through them at this resolution (docs/detonation.md)
    t_end = min(args.t_end, QUICK_END) if args.quick else args.t_end
    out = args.output
    os.makedirs(out, exist_ok=True)
    sim, solid, sph, coupling, dx, steel, hmx = build(n_across)
    ps = sph.ps
    mid, quarter = outer_nodes(solid, 0.5 * LENGTH), outer_nodes(solid, 0.25 * LENGTH)
    xdmf = XDMFOutput(solid, os.path.join(out, "shell.xdmf"),
                      fields=("displacement", "velocity", "pressure", "plastic_strain"))
    parts = ParticleOutput(sph, os.path.join(out, "particles.pvd"),
                           fields=("velocity", "pressure", "density", "burn"),
                           comm=MPI.COMM_SELF)
    energy0 = sim.energy()
    rows, cuts_done, inside, crossed = [], set(), 0, 0
    now_crossed = now_inside = 0
    vented = np.zeros(int(ps.gid[:ps.n_owned].max()) + 1, dtype=bool)
    next_write, write_every = 0.0, 1e-6
    start = time.perf_counter()
    while True:
        t = sim.t
        e = sim.energy()
        lo, hi, peak = fronts(ps, dx, 0.5 * hmx.eos.p_cj)
        rows.append({"t": t, "x_mid": float(np.abs(solid.x[mid, 0]).mean()),
                     "x_quarter": float(np.abs(solid.x[quarter, 0]).mean()),
                     "v_mid": float(np.abs(solid.v[mid, 0]).mean()),
                     "v_quarter": float(np.abs(solid.v[quarter, 0]).mean()),
                     "front_bottom": lo, "front_top": hi, "peak_y": peak,
                     "through_shell": now_crossed, "inside_cells": now_inside,
                     "energy_total": e["total"], "fe_kinetic": e["fe_kinetic"],
                     "sph_kinetic": e["sph_kinetic"], "sph_internal": e["sph_internal"]})
        if t >= next_write - 1e-15:
            xdmf.write(t)
            parts.write(t)
            next_write += write_every
        for tc in CUTS:
            if tc not in cuts_done and t >= tc * (1.0 - 1e-9):
                plot_cut(os.path.join(out, f"cut_{tc * 1e6:02.0f}us.png"), solid, ps, t)
                cuts_done.add(tc)
        if t >= t_end * (1.0 - 1e-12):
            break
        dt = min(sim.stable_time_step(), t_end - t)
        for tc in CUTS:  # land on the cut times
            if t < tc < t + dt:
                dt = tc - t
        sim.step(dt)
        now_inside = coupling.penetrations()
        now_crossed = crossed_walls(solid, ps, vented)
        inside, crossed = max(inside, now_inside), max(crossed, now_crossed)
        if not np.isfinite(ps.x[:ps.n_owned]).all() or not np.isfinite(solid.v).all():
            raise FloatingPointError(f"NaN at t = {sim.t:.3e} s")
    wall_time = time.perf_counter() - start
    xdmf.close()
    with open(os.path.join(out, "history.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    h = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    # collision: the first time the two fronts are less than two spacings apart
    gap = h["front_top"] - h["front_bottom"]
    met = np.flatnonzero(np.isfinite(gap) & (gap < 2.0 * dx))
    t_collision = float(h["t"][met[0]]) if met.size else np.nan
    M = steel.rho0 * WALL
    C = hmx.rho0 * 2.0 * RADIUS
    v_sandwich = GURNEY_HMX / np.sqrt(M / C + 1.0 / 3.0)
    energy = sim.energy()
    figures = {
        "v_mid": float(h["v_mid"][-1]), "v_quarter": float(h["v_quarter"][-1]),
        "x_mid": float(h["x_mid"][-1]), "x_quarter": float(h["x_quarter"][-1]),
        "gurney_sandwich": float(v_sandwich), "t_collision": t_collision,
        "t_collision_expected": 0.5 * LENGTH / hmx.eos.D_cj,
        "crossings": crossed, "inside_cells_max": inside,
        "vented": int(vented.sum()),
        "energy_error": energy["total"] / energy0["total"] - 1.0,
        "wall_time": wall_time, "steps": sim.step_count, "particles": ps.n_owned,
        "cells": solid.num_cells, "dx": dx, "finite": bool(np.isfinite(h["x_mid"]).all()),
    }
    _plots(out, h, figures)
    _summary(out, figures, t_end, n_across)
    print(open(os.path.join(out, "summary.md")).read())
    return figures


def _plots(out, h, fig_values):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = h["t"] * 1e6
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(t, h["x_mid"] * 1e3, label="collision plane (y = L/2)")
    ax.plot(t, h["x_quarter"] * 1e3, label="quarter plane (y = L/4)")
    ax.set_xlabel("t, us")
    ax.set_ylabel("outer wall position |x|, mm")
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
        "# Detonation cylinder (2-D plane-strain axial section)", "",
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
        f"| Gurney, symmetric sandwich | {f['gurney_sandwich']:.0f} m/s |",
        f"| particles through the shell (max at any step) | {f['crossings']} |",
        f"| particles inside FE cells (max at any step) | {f['inside_cells_max']} |",
        f"| particles vented round the wall ends | {f['vented']} |",
        f"| energy balance (total drift) | {f['energy_error']:+.3%} |", ""]
    with open(os.path.join(out, "summary.md"), "w") as fh:
        fh.write("\n".join(lines))


if __name__ == "__main__":
    main()
