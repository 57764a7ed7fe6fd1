"""Stability matrix of the FE-SPH coupling on small coupled scenes.

Each cell of the matrix is one short run of a particle body hitting (or, for the gas, lying
on) the tagged face of an FE block, coupled by the matching-degree method. The cell
records whether the run completed, NaN, the energy error, the penetrations (real particles
inside FE cells, the most at any step), the smallest dt over the first one and the wall
time. The sweeps are:

- stiffness: particle modulus / FE modulus from 1e-3 to 1e3 (elastic, 10 m/s);
- ratio: FE cell size / particle spacing L/dx from 1/8 to 8 (elastic, 10 m/s);
- speed: 1 m/s to 6 km/s (Al 6061-T6 on Al 6061-T6; 4340 steel with failure at 6 km/s);
- cfl: 0.1 to 0.9, then 1.2, which must be refused before the first step;
- friction: an oblique impact (Al 6061-T6, 1 km/s onto the face and 1 km/s along it) with
  the contact's Coulomb coefficient from 0 (frictionless) to 1;
- special: a mesh with folded cells (interior nodes moved by up to 1.2 cells; expected:
  refused before the first step with a one-line message), a one-element-thick plate,
  strongly distorted cells (interior nodes moved by up to 0.3 cells), particles
  overhanging the free edge of the face, a hot gas on the face
  expanding into vacuum (virtual particles at the gas's density; the outer particles fly
  apart and keep the continuity density they had when they lost their neighbours, the
  table gives the smallest), a fragmenting steel body (Johnson-Cook damage).

A cell passes when it completes with no NaN, no penetration and an energy error below 1 %
(elastic) or 5 % (plasticity, shocks, gas), or, where a stop is the expected outcome (cfl
above the limit), when it stops before the first step with a one-line error. The
table, a CSV and a heat map go to ``docs/report/`` (or ``--output``); the last line printed
is one JSON object.

Run:
    /usr/bin/python3 benchmarks/stability.py --quick     # the CI subset, about a minute
    /usr/bin/python3 benchmarks/stability.py             # the whole matrix
"""

import argparse
import json
import os
import sys
import time

import numpy as np
from mpi4py import MPI

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph.coupling import MatchingDegreeCoupling
from dolfinx_sph.coupling.kernels import CELL_SIMPLICES
from dolfinx_sph.coupling.matching import count_inside
from dolfinx_sph.fe import shapes
from dolfinx_sph.materials import (Material, MaterialState, MaterialTable, al6061_t6,
                                   elastic, longitudinal_wave_speed, steel_4340)
from dolfinx_sph.materials.eos import IdealGasEOS
from dolfinx_sph.simulation import DEFAULT_CFL
from dolfinx_sph.sph import SPHSolver, box
from dolfinx_sph.sph.solver import DEFAULT_CFL as SPH_CFL

#: FE block edge (m) and cells along it.
SIZE, CELLS = 10.0e-3, 8
#: Elastic reference: aluminium's density and modulus (verification.md section 1).
RHO, E, NU = 2700.0, 70.0e9, 0.3
#: Energy-error bounds (issue 7): elastic runs, runs with plasticity, shocks or gas.
ELASTIC_BOUND, INELASTIC_BOUND = 0.01, 0.05
#: A run "collapses" when dt falls below this fraction of its first value.
DT_COLLAPSE = 1e-3
#: Specific energy of the expanding gas, J/kg (sound speed 1.9 km/s at 10 kg/m^3): its
#: front runs tens of block widths in the run, so the outer particles near vacuum.
GAS_ENERGY = 5.0e6
#: Facet tag of the block's coupled faces (the impact face x = SIZE and the sides).
FACE = 1

SWEEPS = {
    "stiffness": [1e-3, 1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3],
    "ratio": [0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0],
    "speed": [1.0, 10.0, 100.0, 1000.0, 3000.0, 6000.0],
    "cfl": [0.1, 0.3, 0.6, 0.9, 1.2],
    "friction": [0.0, 0.1, 0.3, 1.0],
    "special": ["plate", "distorted", "free_edge", "near_vacuum", "fragmenting", "inverted"],
}
QUICK = {
    "stiffness": [1e-3, 1.0, 1e3],
    "ratio": [0.25, 1.0, 4.0],
    "speed": [10.0, 1000.0],
    "cfl": [0.5, 1.2],
    "friction": [0.3],
    "special": ["plate", "distorted", "free_edge", "inverted"],
}


def _distort(mesh, fraction, seed=1):
    """Move the interior nodes of a mesh by up to ``fraction`` of a cell, at random."""
    x = mesh.geometry.x
    h = SIZE / CELLS
    interior = np.all((x[:, :2] > 1e-12) & (x[:, :2] < SIZE - 1e-12), axis=1)
    rng = np.random.default_rng(seed)
    x[interior, :2] += fraction * h * rng.uniform(-1.0, 1.0, (int(interior.sum()), 2))


def wave_speed(material):
    """Longitudinal wave speed of a material at its reference state, m/s."""
    table = MaterialTable([material])
    state = MaterialState.create(table, np.zeros(1, dtype=np.int32))
    return float(longitudinal_wave_speed(table.params, table.kinds, 0, material.rho0,
                                         state.c[0]))


def build(*, ratio=2.0, speed=10.0, stiffness=1.0, cfl=0.9, special=None, plastic=False,
          slide=0.0, friction=None):
    """The coupled scene of one matrix cell (elastic unless ``plastic`` or a special case
    that needs plasticity, failure or a gas); the particles move at ``slide`` along the
    face, and the contact has Coulomb's ``friction`` (None: the pairs' shear whole).

    Returns:
        (Simulation, coupling, reference energy J/m, end time s, energy bound).
    """
    fe_material = elastic(RHO, E, NU, name="FE block")
    particle_material = elastic(RHO, stiffness * E, NU, name="particles")
    bound = ELASTIC_BOUND
    if plastic:
        fe_material = particle_material = al6061_t6()
        bound = INELASTIC_BOUND
        if speed >= 6000.0:
            particle_material = steel_4340()   # Johnson-Cook damage: the body fails
    if special == "fragmenting":
        fe_material, particle_material = al6061_t6(), steel_4340()
        speed = 1500.0
        bound = INELASTIC_BOUND

    if special == "near_vacuum":
        particle_material = Material("gas", 10.0, IdealGasEOS(gamma=1.4))
        bound = INELASTIC_BOUND
    cell = SIZE / CELLS
    if special == "plate":
        lo, n = [SIZE - cell, 0.0], [1, CELLS]     # one cell thick under the impact
    else:
        lo, n = [0.0, 0.0], [CELLS, CELLS]
    mesh = shapes.box(MPI.COMM_WORLD, lo, [SIZE, SIZE], n)
    if special == "distorted":
        _distort(mesh, 0.3)
    if special == "inverted":
        _distort(mesh, 1.2)   # nodes moved past their neighbours: folded cells
    # every face the particles can reach couples: the impact face and the two sides (at
    # km/s the particles run round the block's corners)
    tags = tag_boundary_facets(mesh, {FACE: lambda x: np.isclose(x[0], SIZE)
                                      | np.isclose(x[1], 0.0) | np.isclose(x[1], SIZE)})
    solid = ExplicitSolid(mesh, fe_material)
    dx = cell / ratio
    y0, y1 = (0.0, SIZE) if special != "free_edge" else (0.5 * SIZE, 1.5 * SIZE)
    width = max(0.5 * SIZE, 4 * dx)
    rho0 = particle_material.rho0
    if special == "near_vacuum":
        # a hot gas at rest on the face: it expands into the vacuum on its right
        ps = box([SIZE, y0], [SIZE + width, y1], dx, rho0, e0=GAS_ENERGY)
        speed = 0.0
    else:
        ps = box([SIZE, y0], [SIZE + width, y1], dx, rho0, velocity=[-speed, slide])
    # one CFL factor for both parts: the particles' Courant number scales with it
    sph = SPHSolver(ps, MaterialTable([particle_material]),
                    cfl=SPH_CFL * min(cfl, 0.99) / DEFAULT_CFL)
    # a gas 270 times lighter than the block: virtual particles at the gas's density
    coupling = MatchingDegreeCoupling(
        solid, sph, tags, FACE, mode="contact",
        virtual_density="particles" if special == "near_vacuum" else "cell",
        friction=friction)
    sim = Simulation(solid=solid, particles=sph, couplings=[coupling], cfl=cfl,
                     dt_collapse=DT_COLLAPSE)
    energy = sim.energy()
    reference = max(energy["sph_kinetic"] + energy["sph_internal"], 1e-30)
    c_slow = min(wave_speed(fe_material), wave_speed(particle_material))
    if special == "near_vacuum":
        c_slow = 0.1 * wave_speed(particle_material)   # let the gas run (40 us cap)
    # two crossings of the block by its slowest wave, at most 40 us
    t_end = min(2.0 * SIZE / c_slow, 40e-6)
    return sim, coupling, reference, t_end, bound


def run_cell(sweep, value, *, quick):
    """One cell of the matrix: its figures as a dict."""
    options = {sweep: value}
    if sweep == "speed":
        options["plastic"] = True
    if sweep == "friction":
        options.update(plastic=True, speed=1000.0, slide=1000.0)
    row = {"sweep": sweep, "value": value, "completed": False, "nan": False,
           "energy_error": None, "penetrations": 0, "min_dt_ratio": None, "steps": 0,
           "wall_time": 0.0, "stopped": None,
           "expected_stop": (sweep == "cfl" and value >= 1) or value == "inverted"}
    start = time.perf_counter()
    try:
        sim, coupling, reference, t_end, bound = build(**options)
    except ValueError as err:          # refused before the first step
        row.update(stopped=str(err), wall_time=time.perf_counter() - start)
        row["passed"] = row["expected_stop"] and "\n" not in str(err)
        return row
    row["bound"] = bound
    simplices = CELL_SIMPLICES[sim.solid.cell_name]
    total0 = sim.energy()["total"]
    worst = {"energy": 0.0, "inside": 0, "dt": [], "t_prev": 0.0}

    def probe(s):
        worst["energy"] = max(worst["energy"], abs(s.energy()["total"] - total0) / reference)
        worst["inside"] = max(worst["inside"], count_inside(s.solid, s.particles.ps, simplices))
        worst["dt"].append(s.t - worst["t_prev"])
        worst["t_prev"] = s.t

    try:
        sim.run(t_end, callback=probe)
        row["completed"] = True
    except FloatingPointError as err:
        row["stopped"] = str(err)
        row["nan"] = "NaN" in str(err)
    ps = sim.particles.ps
    rho0 = sim.particles.table.materials[0].rho0
    row["min_density_ratio"] = float(ps.rho[:ps.n_owned].min() / rho0)
    row["failed_particles"] = int(np.count_nonzero(ps.damage[:ps.n_owned] >= 1.0))
    row.update(energy_error=worst["energy"], penetrations=worst["inside"],
               # (the last step is cut to land on t_end: it does not count)
               min_dt_ratio=min(worst["dt"][:-1], default=np.nan) / sim.dt0
               if sim.dt0 else None,
               steps=sim.step_count, wall_time=time.perf_counter() - start)
    if row["expected_stop"]:
        # a clean stop: one line that names the cause
        message = row["stopped"] or ""
        row["passed"] = not row["completed"] and bool(message) and "\n" not in message
    else:
        row["passed"] = (row["completed"] and not row["nan"] and row["penetrations"] == 0
                         and row["energy_error"] < bound)
    return row


def _label(value):
    return f"{value:g}" if isinstance(value, float) else str(value)


def write_report(rows, folder, *, quick, wall):
    """Markdown table, CSV and heat map of the matrix."""
    os.makedirs(folder, exist_ok=True)
    columns = ["sweep", "value", "passed", "completed", "nan", "energy_error", "bound",
               "penetrations", "min_dt_ratio", "min_density_ratio", "failed_particles", "steps",
               "wall_time", "stopped"]
    with open(os.path.join(folder, "stability.csv"), "w") as out:
        out.write(",".join(columns) + "\n")
        for r in rows:
            out.write(",".join(str(r.get(c, "")).replace(",", ";") for c in columns) + "\n")
    lines = [f"# Stability matrix ({'quick' if quick else 'full'} sweep)", "",
             f"Matching-degree coupling, FE block {SIZE * 1e3:g} mm, {CELLS} cells along it; "
             f"one rank, {os.cpu_count()} cores; {wall:.0f} s in all. Pass: completed, no NaN, "
             "no penetration, energy error under the bound (1 % elastic, 5 % inelastic), or "
             "the expected one-line stop before the first step.", "",
             "| sweep | value | pass | completed | energy error | penetrations | "
             "min dt / dt0 | min rho / rho0 | failed particles | steps | wall (s) | "
             "stop message |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        err = f"{100 * r['energy_error']:.2f} % (< {100 * r['bound']:g} %)" \
            if r.get("energy_error") is not None else "-"
        dt = f"{r['min_dt_ratio']:.3f}" if r.get("min_dt_ratio") else "-"
        rho = f"{r['min_density_ratio']:.3g}" if r.get("min_density_ratio") is not None \
            else "-"
        lines.append(f"| {r['sweep']} | {_label(r['value'])} | "
                     f"{'yes' if r['passed'] else '**no**'} | "
                     f"{'yes' if r['completed'] else 'no'} | {err} | {r['penetrations']} | "
                     f"{dt} | {rho} | {r.get('failed_particles', '-')} | {r['steps']} | "
                     f"{r['wall_time']:.1f} | "
                     f"{r['stopped'] or ''} |")
    lines += ["", "![stability matrix](stability.png)", ""]
    with open(os.path.join(folder, "stability.md"), "w") as out:
        out.write("\n".join(lines))
    _heat_map(rows, os.path.join(folder, "stability.png"))


def _heat_map(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    sweeps = list(dict.fromkeys(r["sweep"] for r in rows))
    width = max(sum(r["sweep"] == s for r in rows) for s in sweeps)
    fig, ax = plt.subplots(figsize=(1.3 * width + 2, 0.8 * len(sweeps) + 1))
    colours = {"pass": "#4caf50", "stop": "#ffb300", "fail": "#e53935"}
    for i, sweep in enumerate(sweeps):
        for j, r in enumerate(r for r in rows if r["sweep"] == sweep):
            state = "pass" if r["passed"] else ("stop" if r["stopped"] and not r["nan"]
                                               else "fail")
            ax.add_patch(plt.Rectangle((j, i), 0.95, 0.9, color=colours[state]))
            text = _label(r["value"])
            if r.get("energy_error") is not None:
                text += f"\n{100 * r['energy_error']:.1f} %"
            ax.text(j + 0.47, i + 0.45, text, ha="center", va="center", fontsize=7)
    ax.set_xlim(0, width)
    ax.set_ylim(len(sweeps), 0)
    ax.set_yticks(np.arange(len(sweeps)) + 0.45)
    ax.set_yticklabels(sweeps)
    ax.set_xticks([])
    ax.set_title("green: pass, amber: clean stop, red: fail (value, energy error)")
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="the CI subset")
    parser.add_argument("--output", default=os.path.join(os.path.dirname(__file__),
                                                         os.pardir, "docs", "report"))
    parser.add_argument("--sweeps", nargs="*", choices=list(SWEEPS), default=None)
    args = parser.parse_args(argv)
    if MPI.COMM_WORLD.size > 1:
        sys.exit("stability.py runs on one rank (its scenes are serial)")
    matrix = QUICK if args.quick else SWEEPS
    rows = []
    start = time.perf_counter()
    for sweep in args.sweeps or matrix:
        for value in matrix[sweep]:
            row = run_cell(sweep, value, quick=args.quick)
            rows.append(row)
            energy = (row['energy_error'] if row['energy_error'] is None
                      else round(100 * row['energy_error'], 3))
            print(f"{sweep:10s} {_label(value):>11s}  {'pass' if row['passed'] else 'FAIL'}  "
                  f"energy {energy} %  "
                  f"penetrations {row['penetrations']}  steps {row['steps']}  "
                  f"{row['wall_time']:.1f} s  {row['stopped'] or ''}", flush=True)
    wall = time.perf_counter() - start
    write_report(rows, args.output, quick=args.quick, wall=wall)
    summary = {"cells": len(rows), "passed": sum(r["passed"] for r in rows), "wall_time": wall,
               "rows": [{k: v for k, v in r.items()} for r in rows]}
    print(json.dumps(summary, default=str))
    return rows


if __name__ == "__main__":
    main()
