"""Work-precision report: every reference case at several resolutions, one page.

Runs the verification cases of /shared/reference/verification.md with the library's own
set-ups (``dolfinx_sph.sph.problems``, ``dolfinx_sph.coupling.problems``,
``benchmarks/gurney.py``, ``demos/impact_sphere.py``, ``demos/detonation_cylinder.py``)
and writes into ``--output`` (default ``docs/report/``):

- ``report.md``: the machine, the numba thread and MPI rank counts, a headline table
  (case, method, error at the finest resolution, wall time, observed rate), and per case
  a table of every run, the observed convergence rates (least-squares slope of log error
  against log resolution), work-precision and convergence plots, and a computed
  statement of where the matching-degree method is better, equal or worse than the
  other methods;
- ``<case>.csv``: one row per run; ``<case>.png``: the plots.

Errors are measured against the reference values of verification.md (sections 1, 3, 4, 5,
7); where no reference exists (rubber rings' rebound, seed scenes) the figure and its
definition are stated. Wall times are the time loops only (set-up, probes and files
excluded where the set-up's own timer allows it), on one numba thread by default.

Run:
    /usr/bin/python3 benchmarks/report.py --quick          # CI sweep, a few minutes
    /usr/bin/python3 benchmarks/report.py                  # the full sweep
"""

import argparse
import contextlib
import csv
import datetime
import importlib.util
import io
import json
import logging
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph.coupling.problems import (HERTZ_BLOCK, HERTZ_BLOCK_RATIO, HERTZ_CORE,
                                           HERTZ_GROWTH, HERTZ_RADIUS, HERTZ_SPEED,
                                           hertz_impact, hertz_reference, transmission)
from dolfinx_sph.detonation import DEFAULT_WIDTH, plane_slab
from dolfinx_sph.materials import elastic, hmx_jo9159_proxy
from dolfinx_sph.sph.problems import NOH, RINGS, SOD, noh_1d, run_rubber_rings, sod_shock_tube

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_OUTPUT = os.path.join(ROOT, "docs", "report")

#: Bar material: aluminium, E 70 GPa, nu 0.33, rho 2700 (verification.md section 2 example,
#: as in tests/test_fe_solid.py); laterally confined, so the wave speed is c_p.
BAR_RHO, BAR_E, BAR_NU = 2700.0, 70.0e9, 0.33
BAR_LENGTH, BAR_SPEED = 0.1, 10.0
#: HMX proxy column of the programmed-burn slab, m (tests/test_detonation.py).
SLAB_LENGTH = 0.02
#: The Hertz impact's runs: label in the report -> (hertz_impact's method, coupling options).
#: "matching" is the coupling's default (contact mode: the particles' stress on the virtual
#: particles); "matching, cells' stress" the published method's virtual stress.
HERTZ_RUNS = {"matching": ("matching", {}),
              "matching, cells' stress": ("matching", {"virtual_stress": "cell"}),
              "matching, feet": ("matching", {"transfer": "foot"}),
              "plain hybrid": ("plain-hybrid", {}), "master-slave": ("master-slave", {}),
              "FE only (penalty contact)": ("fe-penalty", {})}
#: Relative difference under which two methods' figures count as equal.
EQUAL_WITHIN = 0.10

#: Resolutions per case: quick (CI) and full sweeps.
QUICK = {
    "fe_bar": [25, 50, 100],
    "sod": [100, 200, 400],
    "noh": [100, 200, 400],
    "rings": [4.0e-3, 3.33e-3, 2.5e-3],
    "transmission": [0.5, 1.0, 2.0, 4.0],
    "slab": [100, 200, 400],
    "gurney": [1.0e-3, 0.7e-3, 0.5e-3],
    "hertz": [4, 8, 12],
    "impact_sphere": [10],
    "detonation_cylinder": [20],
}
FULL = {
    "fe_bar": [25, 50, 100, 200, 400],
    "sod": [100, 200, 400, 800, 1600],
    "noh": [100, 200, 400, 800, 1600],
    "rings": [4.0e-3, 3.33e-3, 2.5e-3, 2.0e-3, 1.5e-3],
    "transmission": [0.5, 1.0, 2.0, 4.0],
    "slab": [100, 200, 400, 800, 1600],
    "gurney": [1.0e-3, 0.7e-3, 0.5e-3, 0.35e-3, 0.25e-3],
    "hertz": [4, 8, 12, 16, 20],
    "impact_sphere": [10, 14],
    "detonation_cylinder": [20, 28, 40],
}
#: Transmission pulse: quick runs the library's default pulse (ramp 8, width 8 spacings),
#: the full sweep the pulse of docs/coupling.md's tested figures (ramp 16, width 24).
TRANSMISSION_PULSE = {True: {"ramp": 8.0, "width": 8}, False: {"ramp": 16.0, "width": 24}}
#: End time of the seed scenes in the report, s (the demos' quick end times).
IMPACT_T_END, DETONATION_T_END = 8.0e-6, 8.0e-6


# -- loading the demos and benchmarks (not packages) ----------------------------------
def load_script(folder, name):
    """Import ``ROOT/folder/name.py`` as a module."""
    spec = importlib.util.spec_from_file_location(
        f"report_{name}", os.path.join(ROOT, folder, f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# -- fits and comparisons -------------------------------------------------------------
def observed_rate(resolution, error, *, floor=0.0):
    """-slope of the least-squares line through (log resolution, log error): the observed
    order of convergence. None with fewer than two errors above ``floor`` (round-off)."""
    r = np.asarray(resolution, dtype=float)
    e = np.asarray(error, dtype=float)
    keep = (e > max(floor, 0.0)) & np.isfinite(e) & (r > 0.0)
    if keep.sum() < 2 or np.unique(r[keep]).size < 2:
        return None
    return float(-np.polyfit(np.log(r[keep]), np.log(e[keep]), 1)[0])


def verdict(a, b, floor):
    """'better', 'equal' or 'worse' for a figure a against b (lower is better): equal when
    both are at most ``floor`` or they differ by less than EQUAL_WITHIN relative."""
    if a <= floor and b <= floor:
        return "equal"
    if abs(a - b) <= EQUAL_WITHIN * max(abs(a), abs(b)):
        return "equal"
    return "better" if a < b else "worse"


def compare_matching(case):
    """The matching-degree method's figures against each other method's at the same
    resolution, computed from the rows.

    Returns:
        (rows, note): rows of (other method, figure label, {verdict: [text, ...]}) and a
        sentence when there is nothing to compare (else None).
    """
    rows = case["rows"]
    methods = list(dict.fromkeys(r["method"] for r in rows))
    matching = [m for m in methods if m.startswith("matching")]
    if not matching:
        return [], "The matching-degree method does not run in this case."
    others = [m for m in methods if m not in matching]
    if not others:
        return [], (f"Only the matching-degree method ({matching[0]}) runs this case: no "
                    "other method to compare with.")
    ref = matching[0]
    table = []
    metrics = case["metrics"] + [("wall_time", "wall time (s)", 0.0)]
    for other in others:
        for key, label, floor in metrics:
            verdicts = {"better": [], "equal": [], "worse": []}
            for r in rows:
                if r["method"] != ref:
                    continue
                match = [o for o in rows if o["method"] == other
                         and o["resolution"] == r["resolution"]]
                if match:
                    a, b = r[key], match[0][key]
                    verdicts[verdict(a, b, floor)].append(
                        f"{_fmt(r['resolution'])} ({_fmt(a)} vs {_fmt(b)})")
            if any(verdicts.values()):
                table.append((other, label, verdicts))
    return table, None


def comparison_lines(case, *, with_case=False):
    """Markdown table of :func:`compare_matching`'s rows (or its sentence)."""
    table, note = case["comparison"]
    if note:
        return [f"| {_esc(case['title'])} | - | - | {note} | - | - |" if with_case else note]
    lines = [] if with_case else [
        f"Matching degree ({case['resolution_label']}: matching vs other):", "",
        "| against | figure | better at | equal at | worse at |", "|---|---|---|---|---|"]
    for other, label, v in table:
        cells = ["; ".join(v[w]) or "-" for w in ("better", "equal", "worse")]
        lead = f"| {_esc(case['title'])} " if with_case else ""
        lines.append(f"{lead}| {_esc(other)} | {_esc(label)} | " + " | ".join(cells) + " |")
    return lines


def tally(case):
    """One sentence: per other method, how many of the matching method's comparisons are
    better, equal or worse on the accuracy figures and on wall time."""
    sentences = []
    for other in dict.fromkeys(o for o, _, _ in case["comparison"][0]):
        parts = []
        for name, timing in (("accuracy figures", False), ("wall time", True)):
            count = {w: 0 for w in ("better", "equal", "worse")}
            for o, label, v in case["comparison"][0]:
                if o == other and (label == "wall time (s)") == timing:
                    for w in count:
                        count[w] += len(v[w])
            total = sum(count.values())
            if total:
                parts.append(f"{name} better in {count['better']}, equal in "
                             f"{count['equal']}, worse in {count['worse']} of {total}")
        sentences.append(f"against {other}: " + "; ".join(parts))
    return "matching degree " + "; ".join(sentences) + "."


def _esc(text):
    """Text for a markdown table cell (pipes escaped)."""
    return str(text).replace("|", "\\|")


def _fmt(value):
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, str):
        return value
    if value == 0.0:
        return "0"
    if abs(value) >= 1e4 or abs(value) < 1e-3:
        return f"{value:.3e}"
    return f"{value:.4g}"


# -- FE bar wave (verification.md section 1) ------------------------------------------
def fe_bar(n, *, cell="quadrilateral", length=BAR_LENGTH, speed=BAR_SPEED):
    """Laterally confined bar (rollers on the lateral faces: uniaxial strain) stopped at
    x = 0 at t = 0 (the wall-impact set-up of tests/test_fe_solid.py). Measures the stress
    plateau at mid-length against -rho c_p v0 and the front position (last cell from the
    wall above half the plateau) against c_p t at t = 0.8 L / c_p.

    Args:
        n: cells along the bar (one cell across).
        cell: "quadrilateral" or "triangle".
        length: bar length, m.
        speed: impact speed, m/s.

    Returns:
        dict: plateau_error, arrival_error (front error / L), front error in cells,
        wall_time (both runs of the loop), steps.
    """
    comm = MPI.COMM_WORLD
    dx = length / n
    kind = getattr(dolfinx.mesh.CellType, cell)
    mesh = dolfinx.mesh.create_rectangle(comm, [[0, 0], [length, dx]], [n, 1], kind)
    tags = tag_boundary_facets(mesh, {3: lambda x: np.isclose(x[1], 0.0),
                                      4: lambda x: np.isclose(x[1], dx),
                                      1: lambda x: np.isclose(x[0], 0.0)})
    solid = ExplicitSolid(mesh, elastic(BAR_RHO, BAR_E, BAR_NU), bulk_viscosity=(0.0, 0.06))
    solid.fix(tags, (3, 4), components=(1,))
    solid.fix(tags, 1, components=(0,))
    solid.set_initial_velocity(np.array([-speed, 0.0]))
    K = BAR_E / (3 * (1 - 2 * BAR_NU))
    G = BAR_E / (2 * (1 + BAR_NU))
    c_p = float(np.sqrt((K + 4 * G / 3) / BAR_RHO))
    expected = -BAR_RHO * c_p * speed
    centres = solid.X0[solid.cells].mean(axis=1)[:, 0]
    order = np.argsort(centres, kind="stable")
    mid = int(np.argmin(np.abs(centres - 0.5 * length)))
    history = []
    sim = Simulation(solid=solid, cfl=0.9)

    def record(s):
        history.append((s.t, s.solid.cauchy_stress()[mid, 0, 0]))

    start = time.perf_counter()
    steps = sim.run(0.8 * length / c_p, callback=record)
    wall = time.perf_counter() - start
    sxx = solid.cauchy_stress()[order, 0, 0]
    front = centres[order][np.flatnonzero(sxx < 0.5 * expected).max()]
    front_error = front - c_p * solid.t
    start = time.perf_counter()
    steps += sim.run(1.4 * length / c_p, callback=record)
    wall += time.perf_counter() - start
    h = np.array(history)
    window = (h[:, 0] > 0.7 * length / c_p) & (h[:, 0] < 1.35 * length / c_p)
    plateau = float(h[window, 1].mean())
    return {"plateau_ratio": plateau / expected,
            "plateau_error": abs(plateau / expected - 1.0),
            "arrival_error": abs(front_error) / length,
            "front_error_cells": front_error / dx, "wall_time": wall, "steps": steps}


def case_fe_bar(resolutions):
    rows = []
    for cell in ("quadrilateral", "triangle"):  # compile outside the timed runs
        fe_bar(resolutions[0], cell=cell)
    for cell, method in (("quadrilateral", "FE only (Q1 quads)"),
                         ("triangle", "FE only (P1 triangles)")):
        for n in resolutions:
            rows.append({"method": method, "resolution": n, **fe_bar(n, cell=cell)})
    return {"name": "fe_bar", "title": "FE bar wave: plateau and arrival",
            "reference": "verification.md section 1: laterally confined bar stopped at a "
                         "wall, stress plateau rho c_p v0, front at c_p t (Al, E 70 GPa, "
                         "nu 0.33, rho 2700, L = 0.1 m, v0 = 10 m/s)",
            "resolution_label": "cells along L", "converge": True,
            "metrics": [("plateau_error", "|plateau / (rho c_p v0) - 1|", 1e-12),
                        ("arrival_error", "|front - c_p t| / L at t = 0.8 L/c_p", 1e-12)],
            "rows": rows}


# -- SPH Sod and Noh (verification.md section 3) --------------------------------------
def sod_exact_density(x, t):
    """Exact density of Sod's tube (Toro test 1) at time t from the reference states of
    verification.md section 3; the rarefaction fan is the isentropic similarity solution
    (Toro 2009, section 4.4)."""
    s = SOD
    g = s["gamma"]
    x = np.asarray(x, dtype=float)
    c_l = np.sqrt(g * s["p_l"] / s["rho_l"])
    scale = t / s["t"]
    x0 = s["x0"]
    head = x0 + (s["x_head"] - x0) * scale
    tail = x0 + (s["x_tail"] - x0) * scale
    contact = x0 + (s["x_contact"] - x0) * scale
    shock = x0 + (s["x_shock"] - x0) * scale
    u_fan = 2.0 / (g + 1.0) * (c_l + (x - x0) / t)
    c_fan = c_l - 0.5 * (g - 1.0) * u_fan
    rho_fan = s["rho_l"] * np.maximum(c_fan / c_l, 0.0) ** (2.0 / (g - 1.0))
    return np.select([x < head, x < tail, x < contact, x < shock],
                     [s["rho_l"], rho_fan, s["rho_star_l"], s["rho_star_r"]], s["rho_r"])


def _crossing(x, f, level, lo, hi):
    """Last position in (lo, hi) where f crosses level (linear interpolation), or nan."""
    m = (x > lo) & (x < hi)
    xs, fs = x[m], f[m]
    k = np.nonzero((fs[:-1] - level) * (fs[1:] - level) <= 0.0)[0]
    if k.size == 0:
        return float("nan")
    i = k[-1]
    return float(xs[i] + (level - fs[i]) * (xs[i + 1] - xs[i]) / (fs[i + 1] - fs[i]))


def sod(n_left):
    """Sod tube (``sod_shock_tube``) to t = 0.2: L1 density error against the exact
    solution, worst plateau error (rho*_L, rho*_R, p*, u* in the windows of
    tests/test_sph_hydro.py) and the shock position error in right-state spacings."""
    setup = sod_shock_tube(n_left=n_left)
    solver = setup.solver()
    start = time.perf_counter()
    steps = solver.run(setup.t_end)
    wall = time.perf_counter() - start
    ps = solver.ps
    gas = ps.flags[:ps.n_owned] == 0
    order = np.argsort(ps.x[:ps.n_owned][gas, 0])
    x = ps.x[:ps.n_owned][gas, 0][order]
    rho, p = ps.rho[:ps.n_owned][gas][order], ps.p[:ps.n_owned][gas][order]
    u = ps.v[:ps.n_owned][gas, 0][order]
    volume = ps.m[:ps.n_owned][gas][order] / rho
    s = SOD
    l1 = float(np.sum(volume * np.abs(rho - sod_exact_density(x, setup.t_end))))
    left, right = (x > 0.52) & (x < 0.66), (x > 0.72) & (x < 0.82)
    plateau = max(abs(rho[left].mean() / s["rho_star_l"] - 1),
                  abs(rho[right].mean() / s["rho_star_r"] - 1),
                  abs(p[left | right].mean() / s["p_star"] - 1),
                  abs(u[left | right].mean() / s["u_star"] - 1))
    x_shock = _crossing(x, rho, 0.5 * (s["rho_star_r"] + s["rho_r"]), 0.75, 0.95)
    return {"l1_density": l1, "plateau_error": float(plateau),
            "shock_error_dx": abs(x_shock - s["x_shock"]) / setup.info["dx_right"],
            "wall_time": wall, "steps": steps, "particles": int(gas.sum())}


def noh(n):
    """1-D Noh (``noh_1d``) to t = 0.6: L1 density error against rho = 4 (|x| < t/3) and
    1 (ahead of the shock) inside the gas less 4 h at its free ends, the plateau error
    (mean rho in t/9 < |x| < t/3 - 2h, as tests/test_sph_hydro.py) and the energy drift."""
    setup = noh_1d(n=n)
    solver = setup.solver()
    e0 = solver.kinetic_energy() + solver.internal_energy()
    start = time.perf_counter()
    steps = solver.run(setup.t_end)
    wall = time.perf_counter() - start
    ps = solver.ps
    x = np.abs(ps.x[:ps.n_owned, 0])
    rho = ps.rho[:ps.n_owned]
    h = float(ps.h[:ps.n_owned].max())
    x_shock = NOH["shock_speed"] * setup.t_end
    exact = np.where(x < x_shock, NOH["rho_post"][1], NOH["rho0"])
    inside = x < x.max() - 4.0 * h
    volume = ps.m[:ps.n_owned] / rho
    l1 = float(np.sum(volume[inside] * np.abs(rho[inside] - exact[inside])))
    plateau = (x > x_shock / 3.0) & (x < x_shock - 2.0 * h)
    e1 = solver.kinetic_energy() + solver.internal_energy()
    return {"l1_density": l1,
            "plateau_error": abs(float(rho[plateau].mean()) / NOH["rho_post"][1] - 1.0),
            "energy_error": abs(e1 - e0) / e0, "wall_time": wall, "steps": steps,
            "particles": int(ps.n_owned)}


def _single_method_case(run, resolutions, **meta):
    """A case run by one method at several resolutions (the first run warms the kernels
    up and is not timed)."""
    run(resolutions[0])
    rows = [{"method": "SPH only", "resolution": n, **run(n)} for n in resolutions]
    return {**meta, "converge": True, "rows": rows}


#: The hydrodynamics cases: run, title, reference, resolution label, metrics
#: (key, label, exact value).
HYDRO_CASES = {
    "sod": (sod, "SPH Sod shock tube",
            "verification.md section 3 (Toro test 1 at t = 0.2); resolution = particles in "
            "the left half (the right half has 1/8 of them)", "n_left",
            [("l1_density", "L1 density error", 0.0),
             ("plateau_error", "worst plateau error (rho*, p*, u*)", 0.0),
             ("shock_error_dx", "|x_shock - 0.8504| / dx_right", 0.0)]),
    "noh": (noh, "SPH Noh problem (1-D)",
            "verification.md section 3: gamma 5/3, shock at t/3, post-shock density 4 in "
            "1-D; t = 0.6; resolution = particles on [-1, 1]", "particles",
            [("l1_density", "L1 density error (wall heating included)", 0.0),
             ("plateau_error", "|mean plateau rho / 4 - 1|", 0.0),
             ("energy_error", "|E(t) / E(0) - 1|", 1e-13)]),
}


def case_hydro(name, resolutions):
    """Sod or Noh at several resolutions (:data:`HYDRO_CASES`)."""
    run, title, reference, label, metrics = HYDRO_CASES[name]
    return _single_method_case(run, resolutions, name=name, title=title,
                               reference=reference, resolution_label=label, metrics=metrics)


# -- SPH rubber rings (verification.md section 4) -------------------------------------
def rings(dx, *, t_end=0.012):
    """Colliding rubber rings (``rubber_rings``, artificial stress on) to t_end: worst
    energy drift, rebound (centre-of-mass velocity after / before, per ring, mean),
    the smallest fraction of its initial neighbours a particle keeps, ring components."""
    r = run_rubber_rings(dx=dx, t_end=t_end)
    return {"energy_error": r["energy_error"], "rebound": r["rebound"],
            "neighbours_kept": r["kept"], "components": max(r["parts"]),
            "wall_time": r["wall"], "steps": r["steps"],
            "particles": int(r["solver"].ps.n_owned)}


def case_rings(resolutions):
    rings(resolutions[0], t_end=1e-3)
    wall = RINGS["r_outer"] - RINGS["r_inner"]
    rows = [{"method": "SPH only", "resolution": wall / dx, "dx_mm": dx * 1e3, **rings(dx)}
            for dx in resolutions]
    # no published rebound figure: its error is the distance to the finest run
    finest = rows[-1]["rebound"]
    for r in rows:
        r["rebound_change"] = abs(r["rebound"] - finest)
        r["shape_loss"] = 1.0 - r["neighbours_kept"]
    return {"name": "rings", "title": "SPH colliding rubber rings (artificial stress)",
            "reference": "verification.md section 4 (Gray, Monaghan & Swift 2001): the "
                         "rings bounce apart intact; energy conserved (goal 2 %). No "
                         "published rebound figure: its error is the difference to the "
                         "finest run (zero there by definition); to t = 12 ms",
            "resolution_label": "spacings through the ring wall", "converge": True,
            "metrics": [("energy_error", "worst |E / E0 - 1|", 1e-13),
                        ("shape_loss", "1 - neighbours kept by the worst particle", 0.0),
                        ("rebound_change", "|rebound - rebound(finest)|", 0.0)],
            "rows": rows}


# -- coupled transmission (verification.md section 1: R = 0 in one material) ----------
def transmission_row(method, resolution, r):
    """A row of a transmission case from ``coupling.problems.transmission``'s result."""
    return {"method": method, "resolution": resolution, "reflected": r["reflected"],
            "transmitted": r["transmitted"],
            "transmission_error": abs(r["transmitted"] - 1.0),
            "wall_time": r["wall_time"], "steps": r["steps"], **coupling_shares(r),
            "particles": r["particles"], "cells": r["cells"]}


def case_transmission(ratios, *, quick):
    pulse = TRANSMISSION_PULSE[quick]
    methods = (("matching", "matching"), ("hybrid", "plain hybrid"),
               ("master-slave", "master-slave"))
    for coupling, _ in methods:  # the numba compilations, untimed
        transmission(ratios[0], coupling=coupling, **pulse)
    rows = []
    for coupling, method in methods:
        for ratio in ratios:
            rows.append(transmission_row(method, ratio,
                                         transmission(ratio, coupling=coupling, **pulse)))
    return {"name": "transmission", "title": "Coupled FE|SPH bar: transmission",
            "reference": "verification.md section 1: one material across the interface, "
                         "R = 0 and T = 1 exactly; R measured against the all-FE bar at the "
                         f"coupled step (coupling.problems.transmission), ramp "
                         f"{pulse['ramp']:g}, width {pulse['width']} spacings, dx = 1 mm; "
                         "master-slave: the first particle row on the interface "
                         "(compression only)",
            "resolution_label": "L/dx", "converge": False, "headline": "worst",
            "metrics": [("reflected", "reflection |sigma_R / sigma_I|", 0.0),
                        ("transmission_error", "|T - 1|", 0.0)],
            "rows": rows}


# -- programmed-burn slab (verification.md section 5) ---------------------------------
def slab(n, *, length=SLAB_LENGTH, width=DEFAULT_WIDTH):
    """1-D HMX column of n particles initiated by a plane at x = 0, run until the front
    has crossed 80 % (the definitions of tests/test_detonation.py::slab): front speed
    (fit over the second half of the front position, p > P_CJ / 2) against D, peak
    pressure (mean over the last quarter of the largest pressure) against P_CJ."""
    hmx = hmx_jo9159_proxy()
    r = plane_slab(hmx, n, length=length, width=width)
    front, D, peak, wall, steps = r["front"], r["D"], r["peak"], r["wall"], r["steps"]
    return {"front_error": abs(front / D - 1.0), "peak_over_pcj": peak / hmx.eos.p_cj,
            "pcj_error": abs(peak / hmx.eos.p_cj - 1.0), "wall_time": wall,
            "steps": steps}


def case_slab(resolutions):
    slab(resolutions[0])
    rows = [{"method": "SPH only", "resolution": n, **slab(n)} for n in resolutions]
    return {"name": "slab", "title": "Programmed-burn slab: D and P_CJ",
            "reference": "verification.md section 5: the slab must reproduce D and P_CJ "
                         "of the JWL set (HMX proxy, D 9110 m/s, P_CJ 42.0 GPa [U]); 20 mm "
                         "column, resolution = particles",
            "resolution_label": "particles", "converge": True,
            "metrics": [("front_error", "|front speed / D - 1|", 0.0),
                        ("pcj_error", "|peak / P_CJ - 1|", 0.0)],
            "rows": rows}


# -- Gurney cylinder (verification.md section 5) --------------------------------------
def case_gurney(spacings):
    gurney = load_script("benchmarks", "gurney")
    gurney.run(spacings[0], expansion=1.01)
    rows = []
    for dx in spacings:
        r = gurney.run(dx)
        rows.append({"method": "matching (virtual density = particles)", "resolution": 1e-3 / dx,
                     "dx_mm": dx * 1e3, "V": r["V"], "V_gurney": r["V_gurney"],
                     "ratio": r["ratio"], "velocity_error": abs(r["ratio"] - 1.0),
                     "energy_error": abs(r["energy_error"]), "inside": r["inside"],
                     "wall_time": r["wall"], "steps": r["steps"],
                     "particles": r["particles"], "cells": r["cells"]})
    return {"name": "gurney", "title": "Gurney cylinder: wall velocity",
            "reference": "verification.md section 5: V = sqrt(2E) (M/C + 1/2)^(-1/2), "
                         "sqrt(2E) = 2.97 km/s for HMX [U: commonly quoted, not confirmed]; "
                         "benchmarks/gurney.py, wall followed to three times its radius",
            "resolution_label": "particles per mm", "converge": True,
            "metrics": [("velocity_error", "|V / V_Gurney - 1|", 0.0),
                        ("energy_error", "|energy drift|", 0.0),
                        ("inside", "particles beyond the inner surface (max)", 0.0)],
            "rows": rows}


# -- Hertz impact (verification.md section 2) -----------------------------------------
def coupling_share(timings, virtual_pair_time=0.0):
    """Coupling seconds over the step's (FE + SPH + coupling) seconds
    (``Simulation.timings``); with virtual_pair_time (the particles' passes with the
    virtual particles, part of the SPH seconds) counted as coupling seconds too."""
    total = sum(timings.values())
    return (timings["coupling"] + virtual_pair_time) / total if total > 0.0 else 0.0


def coupling_shares(r):
    """The two shares of a coupled run's result r: "coupling_share" (the coupling's own
    stage: virtual particles made, forces returned) and "coupling_pair_share" (with the
    particles' pair passes with the virtual particles, which the SPH stage runs)."""
    return {"coupling_share": coupling_share(r["timings"]),
            "coupling_pair_share": coupling_share(r["timings"], r["virtual_pair_time"])}


def hourglass_stiffness_arg(text):
    """The command-line form of ``ExplicitSolid(hourglass_stiffness=)``: 'elastic' or Q_s."""
    return text if text == "elastic" else float(text)


def case_hertz(resolutions, *, hourglass_stiffness=0.0):
    """Every method of ``coupling.problems.hertz_impact`` at each resolution (particles,
    or FE ball cells, across the diameter; the FE ball needs a multiple of 4).
    hourglass_stiffness ("elastic" or Q_s > 0): the FE bodies' stiffness hourglass
    control in place of the viscous one."""
    hourglass = ({"hourglass": 0.0, "hourglass_stiffness": hourglass_stiffness}
                 if hourglass_stiffness else {})
    for method, options in HERTZ_RUNS.values():  # the numba compilations, untimed
        hertz_impact(method, 4 * max(1, resolutions[0] // 4), run=0.1,
                     coupling_options=options, **hourglass)
    rows = []
    for n in resolutions:
        for label, (method, options) in HERTZ_RUNS.items():
            if method == "fe-penalty" and n % 4:
                continue
            r = hertz_impact(method, n, coupling_options=options, **hourglass,
                             **({} if method == "fe-penalty" else {"ratio": HERTZ_BLOCK_RATIO}))
            rows.append({"method": label, "resolution": n,
                         **{k: v for k, v in r.items()
                            if k not in ("method", "n", "history", "timings",
                                         "virtual_pair_time")},
                         **coupling_shares(r)})
    ref = hertz_reference()
    return {"name": "hertz", "title": "Hertz impact: contact time and peak force",
            "reference": f"verification.md section 2 at {HERTZ_SPEED:g} m/s (the worked "
                         f"example's Al ball, R = {HERTZ_RADIUS * 1e3:g} mm, E 70 GPa, nu "
                         f"0.33, rho 2700, elastic, on a same-material block): t_c = "
                         f"{ref['t_c'] * 1e6:.2f} us, F_max = {ref['F_max']:.0f} N, "
                         f"delta_max = {ref['delta_max'] * 1e6:.0f} um, contact radius "
                         f"{np.sqrt(HERTZ_RADIUS * ref['delta_max']) * 1e3:.2f} mm (at 1 m/s "
                         "it is 0.24 mm, below any affordable spacing). The errors are "
                         "against the same measures of the exact Hertz history (1 % momentum "
                         f"thresholds: t_c = {ref['t_c_measured'] * 1e6:.2f} us, windowed "
                         f"F_max = {ref['F_max_measured']:.0f} N; "
                         "coupling.problems.contact_figures). 3-D, block "
                         f"{HERTZ_BLOCK[0] * HERTZ_RADIUS * 1e3:g} x "
                         f"{HERTZ_BLOCK[1] * HERTZ_RADIUS * 1e3:g} x "
                         f"{HERTZ_BLOCK[0] * HERTZ_RADIUS * 1e3:g} mm fixed at its bottom, "
                         f"cells {HERTZ_BLOCK_RATIO:g} x the particle spacing (FE only: the "
                         f"ball's cell size) within {HERTZ_CORE * HERTZ_RADIUS * 1e3:g} mm of "
                         f"the pole, growing by {HERTZ_GROWTH:g} per cell beyond; resolution "
                         "= particles (FE ball: "
                         "cells) across the diameter; matching and plain hybrid in contact "
                         "mode",
            "resolution_label": "particles per diameter", "converge": True,
            "metrics": [("t_c_error", "|t_c / t_c(Hertz) - 1|", 0.0),
                        ("F_max_error", "|F_max / F_max(Hertz) - 1|", 0.0),
                        ("penetrations", "particles inside FE cells (max)", 0.0)],
            "rows": rows}


# -- seed scenes (verification.md section 7) ------------------------------------------
def case_impact_sphere(resolutions, folder):
    demo = load_script("demos", "impact_sphere")
    rows = []
    for n in resolutions:
        out = os.path.join(folder, f"impact_{n}")
        with contextlib.redirect_stdout(io.StringIO()):
            summaries = demo.main(["--method", "all", "--resolution", str(n),
                                   "--t-end", repr(IMPACT_T_END), "--output", out])
        for s in summaries:
            rows.append({"method": {"plain-hybrid": "plain hybrid", "fe-only": "FE only",
                                    "sph-only": "SPH only"}.get(s["method"], s["method"]),
                         "resolution": n, "hf_force": s["hf_force"],
                         "hf_velocity": s["hf_velocity"],
                         "max_penetrations": s["max_penetrations"],
                         "energy_error": s["energy_error"], "peak_force": s["peak_force"],
                         "v_ball_end": s["v_ball_end"], "v_target_end": s["v_target_end"],
                         "t_end": s["t_end"], "stopped": int(bool(s["stopped"])),
                         "wall_time": s["wall_time"], "steps": s["steps"],
                         "particles": s["particles"], "cells": s["cells"]})
    return {"name": "impact_sphere", "title": "Seed scene 1: Al ball into Al target, 500 m/s",
            "reference": "verification.md section 7 (no published numbers): smoothness of "
                         "the interface force (energy fraction above 2 MHz), penetrations, "
                         f"energy error; 2-D, to {IMPACT_T_END * 1e6:g} us; resolution = "
                         "target cells per ball diameter (demos/impact_sphere.py)",
            "resolution_label": "cells per diameter", "converge": False,
            "metrics": [("hf_force", "HF fraction of the interface force", 0.0),
                        ("max_penetrations", "particles inside FE cells (max)", 0.0),
                        ("energy_error", "energy error / initial kinetic", 0.0)],
            "rows": rows, "files": [os.path.join(f"impact_{resolutions[-1]}", "2d", name)
                                    for name in ("force.png", "velocity.png")]}


def case_detonation_cylinder(resolutions, folder):
    demo = load_script("demos", "detonation_cylinder")
    rows = []
    for n in resolutions:
        out = os.path.join(folder, f"detonation_{n}")
        with contextlib.redirect_stdout(io.StringIO()):
            f = demo.main(["--resolution", str(n), "--t-end", repr(DETONATION_T_END),
                           "--output", out])
        v_gurney = f["gurney"]  # the demo's estimate (2-D: the symmetric sandwich)
        rows.append({"method": "matching (virtual density = particles)", "resolution": n,
                     "collision_error": abs(f["t_collision"] / f["t_collision_expected"] - 1),
                     "energy_error": abs(f["energy_error"]), "crossings": f["crossings"],
                     "v_mid_over_gurney": f["v_mid"] / v_gurney,
                     "v_quarter_over_gurney": f["v_quarter"] / v_gurney,
                     "vented": f["vented"], "wall_time": f["wall_time"], "steps": f["steps"],
                     "particles": f["particles"], "cells": f["cells"]})
    return {"name": "detonation_cylinder",
            "title": "Seed scene 2: steel shell detonated at both ends (2-D section)",
            "reference": "verification.md sections 5 and 7 (proxies for JO-9159 and HR2): "
                         "time the fronts meet against L / 2D, particles through the shell, "
                         f"energy drift; to {DETONATION_T_END * 1e6:g} us; resolution = "
                         "particles across the charge (demos/detonation_cylinder.py)",
            "resolution_label": "particles across", "converge": True,
            "metrics": [("collision_error", "|t_collision / (L / 2D) - 1|", 0.0),
                        ("energy_error", "|energy drift|", 0.0),
                        ("crossings", "particles through the shell (max)", 0.0)],
            "rows": rows}


# -- writing ---------------------------------------------------------------------------
def machine():
    """The machine, interpreter and parallel layout the report ran on."""
    import numba
    info = {"cpu_count": os.cpu_count(), "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(), "numba": numba.__version__,
            "numba_threads": int(numba.get_num_threads()),
            "dolfinx": dolfinx.__version__, "mpi_ranks": MPI.COMM_WORLD.size,
            "load_average": [round(v, 2) for v in os.getloadavg()],
            "date_utc": datetime.datetime.now(datetime.timezone.utc).strftime(
                "%Y-%m-%d %H:%M UTC")}
    try:
        commit = subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", ROOT, "status", "--porcelain",
                                "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
        info["commit"] = commit + (" (working tree modified)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        info["commit"] = "unknown"
    return info


def write_csv(case, folder):
    keys = list(dict.fromkeys(k for r in case["rows"] for k in r))
    path = os.path.join(folder, f"{case['name']}.csv")
    with open(path, "w", newline="") as out:
        w = csv.DictWriter(out, fieldnames=keys)
        w.writeheader()
        for r in case["rows"]:
            w.writerow({k: (repr(float(v)) if isinstance(v, (float, np.floating)) else v)
                        for k, v in r.items()})
    return path


def plot_case(case, folder):
    """Top row: each figure against resolution; bottom row: against wall time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    metrics = case["metrics"]
    fig, axes = plt.subplots(2, len(metrics), figsize=(4.2 * len(metrics), 7), squeeze=False)
    methods = list(dict.fromkeys(r["method"] for r in case["rows"]))
    for j, (key, label, _) in enumerate(metrics):
        for k, method in enumerate(methods):
            rows = [r for r in case["rows"] if r["method"] == method]
            res = [r["resolution"] for r in rows]
            err = [r[key] for r in rows]
            wall = [r["wall_time"] for r in rows]
            for i, x in enumerate((res, wall)):
                axes[i, j].plot(x, err, "o-", color=f"C{k}", label=method)
            for x, y, r in zip(wall, err, res):  # which resolution each point is
                axes[1, j].annotate(_fmt(r), (x, y), fontsize=6, color=f"C{k}",
                                    textcoords="offset points", xytext=(3, 3))
        for i, xlabel in enumerate((case["resolution_label"], "wall time (s)")):
            ax = axes[i, j]
            values = [r[key] for r in case["rows"]]
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            if min(values) > 0.0:
                ax.set_yscale("log")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(label, fontsize=8)
            ax.grid(alpha=0.3, which="both")
        axes[0, j].legend(fontsize=7)
    axes[0, 0].set_title("convergence" if case["converge"] else "against the sweep",
                         fontsize=9, loc="left")
    axes[1, 0].set_title("work-precision", fontsize=9, loc="left")
    fig.suptitle(case["title"], fontsize=10)
    fig.tight_layout()
    path = os.path.join(folder, f"{case['name']}.png")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def summarise_case(case):
    """Rates per method and metric, the finest row of each method, the comparison."""
    methods = list(dict.fromkeys(r["method"] for r in case["rows"]))
    rates = {}
    finest = {}
    for method in methods:
        rows = [r for r in case["rows"] if r["method"] == method]
        if case.get("headline") == "worst":
            key = case["metrics"][0][0]
            finest[method] = max(rows, key=lambda r: r[key])
        else:
            finest[method] = max(rows, key=lambda r: r["resolution"])
        rates[method] = {key: observed_rate([r["resolution"] for r in rows],
                                            [r[key] for r in rows], floor=floor)
                         for key, _, floor in case["metrics"]}
    case["rates"] = rates
    case["finest"] = finest
    case["comparison"] = compare_matching(case)
    return case


def _table(rows, keys):
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(_esc(_fmt(r[k])) if k in r else "" for k in keys)
                     + " |")
    return lines


def _rate_text(value):
    return "n/a" if value is None else f"{value:.2f}"


def write_report(cases, info, folder, *, quick, wall):
    """report.md: machine, headline table, one section per case, stability matrix."""
    mode = "quick (CI) sweep" if quick else "full sweep"
    lines = ["# Work-precision report", "",
             f"Generated by `benchmarks/report.py{' --quick' if quick else ''}` ({mode}) on "
             f"{info['date_utc']} in {wall:.0f} s. Every number below comes from this run.",
             "",
             "| machine | |", "|---|---|",
             f"| CPUs (os.cpu_count) | {info['cpu_count']} |",
             f"| platform | {info['platform']} ({info['processor']}) |",
             f"| Python / numba / DOLFINx | {info['python']} / {info['numba']} / "
             f"{info['dolfinx']} |",
             f"| numba threads | {info['numba_threads']} |",
             f"| MPI ranks | {info['mpi_ranks']} |",
             f"| load average at start / end (1, 5, 15 min) | {info['load_average']} / "
             f"{info.get('load_average_end', '-')} |",
             f"| commit | {info['commit']} |", "",
             "Wall times are of the time loops on a machine that may be shared; compare them "
             "within one report only.", "",
             "## Headline", "",
             "Error = the case's first figure (defined in its section) at the method's finest "
             "resolution (for the transmission: the worst over the L/dx sweep); rate = "
             "observed order, the least-squares slope of log error against log resolution "
             "(n/a: fewer than two errors above round-off; \"trend\": a sweep whose error "
             "has no exact limit, the transmission against L/dx and the seed scene's "
             "figures, not a convergence rate).", "",
             "| case | method | at | error | figure | wall time (s) | rate |",
             "|---|---|---|---|---|---|---|"]
    for case in cases:
        key, label, _ = case["metrics"][0]
        for method, row in case["finest"].items():
            rate = case["rates"][method][key]
            lines.append(f"| {_esc(case['title'])} | {_esc(method)} | "
                         f"{case['resolution_label']} "
                         f"{_fmt(row['resolution'])} | {_fmt(row[key])} | {_esc(label)} | "
                         f"{row['wall_time']:.2f} | {_rate_text(rate)}"
                         f"{'' if case['converge'] or rate is None else ' (trend)'} |")
    lines += ["", "## Where the matching-degree method is better, equal or worse", "",
              f"Lower is better for every figure; equal means within {EQUAL_WITHIN:.0%} "
              "relative (or both at the figure's floor, e.g. zero penetrations). Computed "
              "from the tables below.", ""]
    compared = [c for c in cases if not c["comparison"][1]]
    for case in compared:
        lines.append(f"- **{case['title']}**: {tally(case)}")
    lines += ["", "At each resolution of the case (its own unit, in its section): matching's "
              "figure vs the other method's.", "",
              "| case | against | figure | better at | equal at | worse at |",
              "|---|---|---|---|---|---|"]
    for case in compared:
        lines += comparison_lines(case, with_case=True)
    lines += ["", "No comparison in: " + "; ".join(
        f"{c['title']} ({c['comparison'][1][0].lower()}{c['comparison'][1][1:].rstrip('.')})"
        for c in cases if c["comparison"][1])]
    for case in cases:
        lines += ["", f"## {case['title']}", ""]
        lines += [f"Reference: {case['reference']}.", ""]
        keys = list(dict.fromkeys(k for r in case["rows"] for k in r))
        keys.remove("resolution")
        keys.insert(1, "resolution")
        lines += _table(case["rows"], keys)
        lines += ["", f"`resolution` = {case['resolution_label']}. Observed rates:", "",
                  "| method | " + " | ".join(_esc(label) for _, label, _ in case["metrics"])
                  + " |",
                  "|---|" + "---|" * len(case["metrics"])]
        for method, rates in case["rates"].items():
            lines.append(f"| {_esc(method)} | " + " | ".join(_rate_text(rates[k])
                                                        for k, _, _ in case["metrics"]) + " |")
        lines += [""] + comparison_lines(case) + ["",
                  f"![{case['name']}]({case['name']}.png)", "",
                  f"Data: [{case['name']}.csv]({case['name']}.csv)"]
        for extra in case.get("files", []):
            lines += ["", f"![{os.path.basename(extra)}]({extra.replace(os.sep, '/')})"]
    lines += ["", "## Stability matrix", ""]
    if os.path.exists(os.path.join(folder, "stability.md")):
        lines += ["Written by `benchmarks/stability.py` into this folder (not run by this "
                  "report): [stability.md](stability.md).", ""]
        if os.path.exists(os.path.join(folder, "stability.png")):
            lines += ["![stability matrix](stability.png)"]
    else:
        lines += ["Not present in this folder: run `benchmarks/stability.py --output "
                  "<this folder>`, then this report again."]
    path = os.path.join(folder, "report.md")
    with open(path, "w") as out:
        out.write("\n".join(lines) + "\n")
    return path


def run_cases(sweeps, folder, *, quick, only=None):
    """Run the cases (in order), yield each summarised case dict."""
    work = os.path.join(folder, "runs")
    calls = [
        ("fe_bar", lambda r: case_fe_bar(r)),
        ("sod", lambda r: case_hydro("sod", r)),
        ("noh", lambda r: case_hydro("noh", r)),
        ("rings", lambda r: case_rings(r)),
        ("transmission", lambda r: case_transmission(r, quick=quick)),
        ("slab", lambda r: case_slab(r)),
        ("gurney", lambda r: case_gurney(r)),
        ("hertz", lambda r: case_hertz(r)),
        ("impact_sphere", lambda r: case_impact_sphere(r, work)),
        ("detonation_cylinder", lambda r: case_detonation_cylinder(r, work)),
    ]
    for name, call in calls:
        if only and name not in only:
            continue
        start = time.perf_counter()
        case = summarise_case(call(sweeps[name]))
        case["case_wall"] = time.perf_counter() - start
        yield case


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="the reduced CI sweep")
    parser.add_argument("--output", default=DEFAULT_OUTPUT, help="report folder")
    parser.add_argument("--cases", nargs="+", default=None,
                        help=f"run only these cases (of {', '.join(QUICK)})")
    parser.add_argument("--threads", type=int, default=1,
                        help="numba threads (1: steady timings on a shared machine)")
    args = parser.parse_args(argv)
    import numba
    numba.set_num_threads(max(1, min(args.threads, numba.config.NUMBA_NUM_THREADS)))
    logging.basicConfig(level=logging.WARNING)
    if MPI.COMM_WORLD.size > 1:
        raise SystemExit("report.py: the coupled cases are serial; run it on one rank")
    if args.cases:
        unknown = sorted(set(args.cases) - set(QUICK))
        if unknown:
            parser.error(f"unknown case(s) {unknown}: choose from {', '.join(QUICK)}")
    folder = os.path.abspath(args.output)
    os.makedirs(folder, exist_ok=True)
    info = machine()
    sweeps = QUICK if args.quick else FULL
    start = time.perf_counter()
    cases = []
    with tempfile.TemporaryDirectory(prefix="report_runs_") as scratch:
        for case in run_cases(sweeps, scratch, quick=args.quick, only=args.cases):
            write_csv(case, folder)
            copied = []
            for extra in case.get("files", []):  # the demos' own comparison plots
                copied.append(case["name"] + "_" + os.path.basename(extra))
                shutil.copyfile(os.path.join(scratch, "runs", extra),
                                os.path.join(folder, copied[-1]))
            case["files"] = copied
            plot_case(case, folder)
            key = case["metrics"][0][0]
            for method, row in case["finest"].items():
                print(f"{case['name']:20s} {method:28s} {key} {_fmt(row[key]):>10s}  "
                      f"rate {_rate_text(case['rates'][method][key]):>5s}  "
                      f"wall {row['wall_time']:.2f} s", flush=True)
            cases.append(case)
    wall = time.perf_counter() - start
    info["load_average_end"] = [round(v, 2) for v in os.getloadavg()]
    path = write_report(cases, info, folder, quick=args.quick, wall=wall)
    print(f"report: {path} ({wall:.0f} s)", flush=True)
    figures = {"machine": info, "wall_time": wall, "quick": args.quick,
               "cases": {c["name"]: ({"rows": c["rows"], "rates": c["rates"],
                                      "comparison": [
                                          {"against": o, "figure": f, **v}
                                          for o, f, v in c["comparison"][0]],
                                      "case_wall": c["case_wall"]})
                         for c in cases}}
    print(json.dumps(figures, default=float))
    return figures


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
