"""Gurney cylinder: terminal wall velocity of an explosive-filled tube against Gurney's formula.

A long tube, 2-D plane-strain cross-section: a ring of FE (304 stainless, the proxy for
HR2 steel) around a disc of HMX particles (the proxy for JO-9159), coupled through the
ring's inner facets with the matching-degree coupling. The charge is initiated on its axis
(the centre of the section: a cylindrical detonation, as from a line initiator) and the
wall is followed until it has expanded to ``expansion`` times its initial inner radius.
The mass-weighted mean radial velocity of the wall is compared with

    V = sqrt(2E) (M/C + 1/2)^(-1/2),   sqrt(2E) = 2.97 km/s for HMX,

M and C the metal and charge masses per unit length (verification.md section 5; the Gurney
constant is a commonly quoted value [U], Kennedy; Cooper, Explosives Engineering).

Run (writes gurney.csv and gurney.png into --output)::

    /usr/bin/python3 benchmarks/gurney.py --resolutions 1.0 0.7 0.5 0.35 0.25 --output out/gurney
"""

import argparse
import csv
import logging
import os
import time

import numpy as np
from mpi4py import MPI

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph.coupling import MasterSlaveCoupling, MatchingDegreeCoupling
from dolfinx_sph.detonation import InitiationPoint, ProgrammedBurn
from dolfinx_sph.fe.shapes import annulus
from dolfinx_sph.materials import (Material, MaterialTable, hmx_jo9159_proxy,
                                   stainless_304_hr2_proxy)
from dolfinx_sph.sph import SPHSolver, ring

#: Gurney constant sqrt(2E) of HMX, m/s: commonly quoted [U] (Kennedy; Cooper,
#: Explosives Engineering), verification.md section 5.
GURNEY_HMX = 2970.0
#: Charge radius and wall thickness, m (cylinder-test proportions: 20 mm charge, 2 mm wall).
RADIUS = 0.010
WALL = 0.002


def gurney_velocity(M, C, *, constant=GURNEY_HMX):
    """Gurney's terminal wall velocity of a cylinder, m/s: sqrt(2E) / sqrt(M/C + 1/2)."""
    if M <= 0 or C <= 0:
        raise ValueError(f"gurney_velocity: masses must be > 0, got M={M:g}, C={C:g}")
    return constant / np.sqrt(M / C + 0.5)


def cylinder(dx, *, radius=RADIUS, wall=WALL, cell_ratio=2.0, product_density=True,
             strength=False, transfer="volume", guard=True, comm=MPI.COMM_SELF):
    """The scene: solid ring, particle disc with its burn, the coupling and the Simulation.

    Args:
        dx: particle spacing, m.
        radius: charge radius (inner radius of the wall), m.
        wall: wall thickness, m.
        cell_ratio: FE cell size along the inner surface over dx.
        product_density: virtual particles at the products' density
            (``virtual_density="particles"``; False: at the steel's, which fails, see
            docs/detonation.md).
        strength: give the wall the proxy's Johnson-Cook strength (default False: the same
            steel without strength, Mie-Grueneisen only, as Gurney's energy balance
            assumes; the strength took 4 % off the velocity at dx = 0.5 to 0.7 mm).
        transfer: the coupling's force transfer ("volume": N^T f, exact interface power;
            "surface": the coupling's default, which gained 5-18 % energy here).
        guard: also the master-slave push-back on the inner facets, a non-penetration
            backstop (demos/detonation_cylinder.py; False: the coupling alone).
        comm: the mesh's communicator (the coupling is serial: COMM_SELF).

    Returns:
        dict: sim, solid, sph, burn, M and C (kg/m), V_gurney (m/s).
    """
    steel, hmx = stainless_304_hr2_proxy(), hmx_jo9159_proxy()
    if not strength:
        steel = Material(steel.name + " without strength", steel.rho0, steel.eos,
                         source=steel.source, proxy=True,
                         description="hydrodynamic proxy: " + steel.description)
    n_around = int(np.ceil(2.0 * np.pi * radius / (cell_ratio * dx)))
    n_radial = max(2, int(round(wall / (cell_ratio * dx))))
    mesh = annulus(comm, radius, radius + wall, n_radial, n_around)
    r_mid = radius + 0.5 * wall / n_radial
    tags = tag_boundary_facets(mesh, {1: lambda x: np.hypot(x[0], x[1]) < r_mid})
    solid = ExplicitSolid(mesh, steel)
    table = MaterialTable([hmx])
    # concentric circles: exact charge mass, particles half a spacing inside the wall
    ps = ring([0.0, 0.0], 0.0, radius, dx, hmx.rho0, e0=hmx.e_initial)
    burn = ProgrammedBurn(ps, table, initiations=[InitiationPoint([0.0, 0.0])])
    # the products' treatment of demos/detonation_cylinder.py: the volume-weighted
    # density rate (the products on the axis thin 300-fold next to denser neighbours and
    # with the mass-weighted rate reached density <= 0 before R = 3 R0 at dx <= 0.5 mm),
    # and h bounded by 4 initial h
    sph = SPHSolver(ps, table, burn=burn, evolve_h=True, h_max=4.0 * float(ps.h.max()),
                    density="continuity_volume")
    coupling = MatchingDegreeCoupling(
        solid, sph, tags, 1, transfer=transfer,
        virtual_density="particles" if product_density else "cell")
    couplings = [coupling] + ([MasterSlaveCoupling(solid, sph, tags, 1)] if guard else [])
    sim = Simulation(solid=solid, particles=sph, couplings=couplings)
    M = steel.rho0 * np.pi * ((radius + wall) ** 2 - radius ** 2)
    C = float(np.sum(ps.m))
    return {"sim": sim, "solid": solid, "sph": sph, "burn": burn, "coupling": coupling,
            "inner": solid.facet_nodes(tags, 1),
            "M": M, "C": C, "V_gurney": gurney_velocity(M, C), "radius": radius,
            "n_cells": solid.num_cells, "n_particles": ps.n_owned}


def beyond_inner_surface(solid, inner, x):
    """Number of points x (N, 2) beyond the wall's inner surface (inside the steel or
    through it): the inner nodes ``inner`` in the order of their angle make a polygon, and
    a point counts when it lies on the outer side of the polygon edge its angle falls on.
    Independent of the coupling's own cell test."""
    xn = solid.x[inner]
    order = np.argsort(np.arctan2(xn[:, 1], xn[:, 0]))
    a = xn[order]
    b = np.roll(a, -1, axis=0)
    ang_a = np.arctan2(a[:, 1], a[:, 0])
    phi = np.arctan2(x[:, 1], x[:, 0])
    k = (np.searchsorted(ang_a, phi) - 1) % len(a)  # edge from node k to node k + 1
    ea, eb = a[k], b[k]
    # outer side: (eb - ea) x (x - ea) < 0 for counter-clockwise nodes
    cross = ((eb[:, 0] - ea[:, 0]) * (x[:, 1] - ea[:, 1])
             - (eb[:, 1] - ea[:, 1]) * (x[:, 0] - ea[:, 0]))
    return int(np.sum(cross < 0.0))


def wall_state(solid):
    """Mass-weighted mean radius and radial velocity of the wall nodes."""
    n = solid.num_owned_nodes
    x, v, m = solid.x[:n], solid.v[:n], solid.mass[:n]
    r = np.linalg.norm(x, axis=1)
    vr = np.einsum("ij,ij->i", x, v) / r
    return float(np.sum(m * r) / np.sum(m)), float(np.sum(m * vr) / np.sum(m))


def run(dx, *, expansion=3.0, check_every=10, **options):
    """Run the cylinder until the wall's mean radius is ``expansion`` x its initial value.

    Args:
        dx: particle spacing, m.
        expansion: stop when the wall's mean radius reaches this multiple of its start.
        check_every: count particles beyond the wall's inner surface every this many steps.
        **options: those of :func:`cylinder`.

    Returns:
        dict: dx, V (final mean radial wall velocity), V_max, V_gurney, ratio, M/C, steps,
        wall (s, the whole loop) and cpu (s, CPU time of the loop without the checks),
        history (t, mean radius, velocity), inside (most particles beyond the inner surface
        at a check), crossings (particles outside the wall's outer radius at the end),
        energy_error (relative drift of the total energy), cells, particles.
    """
    scene = cylinder(dx, **options)
    sim, solid, sph = scene["sim"], scene["solid"], scene["sph"]
    r0, _ = wall_state(solid)
    energy0 = sim.energy()["total"]
    hist = []
    inside = 0
    check = 0.0
    start, cpu_start = time.perf_counter(), time.process_time()
    while True:
        r, vr = wall_state(solid)
        hist.append((sim.t, r, vr))
        if r >= expansion * r0:
            break
        sim.step(sim.stable_time_step())
        if sim.step_count % check_every == 0:
            tc = time.process_time()
            inside = max(inside, beyond_inner_surface(solid, scene["inner"],
                                                      sph.ps.x[:sph.ps.n_owned]))
            check += time.process_time() - tc
    inside = max(inside, beyond_inner_surface(solid, scene["inner"], sph.ps.x[:sph.ps.n_owned]))
    wall_time = time.perf_counter() - start
    cpu_time = time.process_time() - cpu_start - check
    r_outer = np.linalg.norm(solid.x, axis=1).max()
    crossings = int(np.sum(np.linalg.norm(sph.ps.x[:sph.ps.n_owned], axis=1) > r_outer))
    V = hist[-1][2]
    return {"dx": dx, "V": V, "V_gurney": scene["V_gurney"], "ratio": V / scene["V_gurney"],
            "M_over_C": scene["M"] / scene["C"], "steps": sim.step_count, "wall": wall_time,
            "cpu": cpu_time,
            "V_max": max(h[2] for h in hist), "inside": inside,
            "history": np.array(hist), "crossings": crossings, "cells": scene["n_cells"],
            "particles": scene["n_particles"],
            "energy_error": sim.energy()["total"] / energy0 - 1.0}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--resolutions", type=float, nargs="+",
                        default=[1.0, 0.7, 0.5, 0.35, 0.25],
                        help="particle spacings, mm")
    parser.add_argument("--expansion", type=float, default=3.0,
                        help="final mean wall radius over its initial value")
    parser.add_argument("--strength", action="store_true",
                        help="give the wall the 304 proxy's Johnson-Cook strength")
    parser.add_argument("--no-guard", dest="guard", action="store_false",
                        help="the coupling alone, without the non-penetration guard")
    parser.add_argument("--threads", type=int, default=1,
                        help="numba threads (1: steady timings on a shared machine, where "
                             "idle threads spin and multiply the CPU time)")
    parser.add_argument("--output", default="output/gurney")
    args = parser.parse_args(argv)
    import numba
    numba.set_num_threads(max(1, min(args.threads, numba.config.NUMBA_NUM_THREADS)))
    logging.basicConfig(level=logging.WARNING)
    if MPI.COMM_WORLD.size > 1:
        raise SystemExit("gurney.py: the FE-SPH coupling is serial; run it on one rank")
    os.makedirs(args.output, exist_ok=True)
    run(1e-3, expansion=1.01)  # compile the kernels outside the timed runs
    rows = []
    for dx_mm in args.resolutions:
        r = run(dx_mm * 1e-3, expansion=args.expansion, strength=args.strength,
                guard=args.guard)
        rows.append(r)
        print(f"dx {dx_mm:.3f} mm: {r['particles']} particles, {r['cells']} cells, "
              f"{r['steps']} steps, V = {r['V']:.0f} m/s, Gurney {r['V_gurney']:.0f} m/s, "
              f"ratio {r['ratio']:.3f} (max {r['V_max']:.0f}), particles beyond the inner "
              f"surface {r['inside']}, outside the wall {r['crossings']}, energy error "
              f"{r['energy_error']:+.3f}, wall {r['wall']:.1f} s, CPU {r['cpu']:.1f} s",
              flush=True)
    with open(os.path.join(args.output, "gurney.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["dx_mm", "particles", "cells", "steps", "V_m_s", "V_gurney_m_s",
                    "error", "V_max_m_s", "wall_s", "cpu_s", "beyond_inner_surface", "outside_wall",
                    "energy_error"])
        for r in rows:
            w.writerow([r["dx"] * 1e3, r["particles"], r["cells"], r["steps"],
                        f"{r['V']:.1f}", f"{r['V_gurney']:.1f}", f"{r['ratio'] - 1:.4f}",
                        f"{r['V_max']:.1f}", f"{r['wall']:.2f}", f"{r['cpu']:.2f}", r["inside"],
                        r["crossings"],
                        f"{r['energy_error']:.4f}"])
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for r in rows:
        h = r["history"]
        a1.plot(h[:, 1] / h[0, 1], h[:, 2] / r["V_gurney"], label=f"dx = {r['dx'] * 1e3:.2f} mm")
    a1.axhline(1.0, color="k", ls="--", label="Gurney, sqrt(2E) = 2.97 km/s")
    a1.set_xlabel("mean wall radius / initial mean radius")
    a1.set_ylabel("mean radial wall velocity / Gurney velocity")
    a1.legend()
    a2.loglog([r["cpu"] for r in rows], [abs(r["ratio"] - 1) for r in rows], "o-")
    for r in rows:
        a2.annotate(f"{r['dx'] * 1e3:.2f} mm", (r["cpu"], abs(r["ratio"] - 1)))
    a2.set_xlabel("CPU time of the time loop, s (shared machine: wall time is noisier)")
    a2.set_ylabel("|V / V_Gurney - 1|")
    a2.set_title("work-precision")
    fig.tight_layout()
    fig.savefig(os.path.join(args.output, "gurney.png"), dpi=120)
    return rows


if __name__ == "__main__":
    main()
