"""Work-precision of the FE-SPH couplings: error against wall time, one curve per method.

Two cases, each at four resolutions per method (coupling.problems):

- transmission: the FE|SPH bar of one material at L/dx = 2 (the matching degree is then
  eps = 2, the plain hybrid's 1), a smooth pulse launched from the FE side; resolution =
  spacings per ramp of a pulse of fixed shape (ramps and flat top in the ratio 8 : 6; the
  elastic bar has no length scale of its own, so this is dx refinement at a fixed pulse).
  Error: the reflection coefficient (R = 0 exactly) and |T - 1|. Methods: matching
  degree, plain hybrid, master-slave (compression only: its first particle row starts on
  the interface). No all-FE or all-SPH curve: the reference of R is the bar of the launch
  side's method alone, whose R is zero by construction.
- hertz: benchmarks/report.py's case, the elastic ball on an elastic block at 30 m/s
  (``hertz_impact``, block cells HERTZ_BLOCK_RATIO x the spacing); resolution = particles
  across the ball. Errors: contact time and peak force against the same figures of the
  exact Hertz history. Methods: matching degree (its default, the cells' stress, and the
  reactions at the particles' feet, ``transfer="foot"``), plain hybrid, master-slave, and
  FE only (an O-grid ball, penalty contact; cells across the ball).

For every run the coupling's share of the step time (``Simulation.timings``) is recorded,
and the share with the particles' pair passes with the virtual particles (which the SPH
stage runs) counted as coupling time too.
Writes ``coupling_transmission.csv``, ``coupling_hertz.csv`` and a PNG of each (figures
against resolution and against wall time) to ``docs/report/`` or ``--output``; the last
line printed is one JSON object with the finest resolution's errors, wall times and
coupling shares per method.

``--ratios`` runs issue 4's transmission cases alone, as the tests run them
(``coupling.problems.TRANSMISSION_CASES``: L/dx = 0.25 ... 8, the pulse from either side,
ramps of 16 spacings) with each of the three couplings, and writes
``coupling_transmission_ratios_fe.csv`` and ``coupling_transmission_ratios_sph.csv`` and
their PNGs; the last line holds R and T per method and L/dx.

``--hourglass-stiffness Q`` runs the Hertz case alone with the FE bodies' stiffness
hourglass control (``ExplicitSolid(hourglass=0, hourglass_stiffness=Q)``) and writes
``coupling_hertz_stiffness.csv`` and its PNG; ``--hourglass-stiffness elastic`` the same
with the control from the elastic moduli, ``coupling_hertz_elastic.csv``.

Run (serially, as the published figures were):
    /usr/bin/python3 benchmarks/coupling_accuracy.py            # about 10 minutes
    /usr/bin/python3 benchmarks/coupling_accuracy.py --quick    # two resolutions, a minute
    /usr/bin/python3 benchmarks/coupling_accuracy.py --ratios   # about 20 minutes
    /usr/bin/python3 benchmarks/coupling_accuracy.py --hourglass-stiffness 0.1
    /usr/bin/python3 benchmarks/coupling_accuracy.py --hourglass-stiffness elastic
"""

import argparse
import json
import os
import sys
import time

import numba
from mpi4py import MPI

from report import (case_hertz, hourglass_stiffness_arg, machine, plot_case, summarise_case,
                    transmission_row, write_csv)

from dolfinx_sph.coupling.problems import (HOLD, RAMP, TRANSMISSION_CASES, transmission,
                                           transmission_case)

#: Bar of the transmission case: L/dx, bar width in spacings, particle spacing (m).
TRANSMISSION_RATIO, TRANSMISSION_WIDTH, TRANSMISSION_DX = 2.0, 24, 1.0e-3
#: Resolutions: spacings per ramp (transmission), particles across (Hertz).
RESOLUTIONS = {"transmission": (4.0, 8.0, 16.0, 32.0), "hertz": (8, 12, 16, 20)}
QUICK = {"transmission": (4.0, 8.0), "hertz": (8, 12)}
#: Methods of each case: label -> problems' name.
TRANSMISSION_METHODS = {"matching": "matching", "plain hybrid": "hybrid",
                        "master-slave": "master-slave"}
#: Goal of issue 4 for the coupling's share of the step time.
SHARE_GOAL = 0.15


def transmission_sweep(resolutions):
    rows = []
    for coupling in TRANSMISSION_METHODS.values():  # the numba compilations, untimed
        transmission(TRANSMISSION_RATIO, coupling=coupling, ramp=resolutions[0],
                     width=TRANSMISSION_WIDTH)
    for label, coupling in TRANSMISSION_METHODS.items():
        for ramp in resolutions:
            r = transmission(TRANSMISSION_RATIO, coupling=coupling, ramp=ramp,
                             hold=ramp * HOLD / RAMP, width=TRANSMISSION_WIDTH,
                             dx=TRANSMISSION_DX)
            rows.append(transmission_row(label, ramp, r))
            _echo("transmission", rows[-1], "reflected")
    return {"name": "coupling_transmission",
            "title": f"FE|SPH bar at L/dx = {TRANSMISSION_RATIO:g}: reflection against "
                     "wall time",
            "resolution_label": "spacings per ramp", "converge": True,
            "metrics": [("reflected", "reflection |sigma_R / sigma_I|", 0.0),
                        ("transmission_error", "|T - 1|", 0.0)],
            "rows": rows}


def ratio_case(side):
    """Issue 4's transmission cases from one side (``TRANSMISSION_CASES``, as the tests
    run them), every L/dx, for each coupling."""
    widths, _ = TRANSMISSION_CASES[side]
    ratios = sorted(widths)
    for coupling in TRANSMISSION_METHODS.values():  # the numba compilations, untimed
        transmission(1.0, side=side, coupling=coupling, width=8)
    rows = []
    for label, coupling in TRANSMISSION_METHODS.items():
        for ratio in ratios:
            rows.append(transmission_row(label, ratio,
                                         transmission_case(ratio, side, coupling=coupling)))
            row = rows[-1]
            print(f"from {side:3s} {label:13s} L/dx {ratio:<5g} R {row['reflected']:.4f}  "
                  f"T {row['transmitted']:.4f}  wall {row['wall_time']:.1f} s", flush=True)
    return {"name": f"coupling_transmission_ratios_{side}",
            "title": f"FE|SPH bar, pulse from the {side.upper()} side: reflection and "
                     "transmission against L/dx (ramps of 16 spacings)",
            "resolution_label": "L/dx", "converge": False, "headline": "worst",
            "metrics": [("reflected", "reflection |sigma_R / sigma_I|", 0.0),
                        ("transmission_error", "|T - 1|", 0.0)],
            "rows": rows}


def hertz_case(resolutions, hourglass_stiffness=0.0):
    """The report's Hertz case (every method of ``hertz_impact``) at these resolutions."""
    case = case_hertz(resolutions, hourglass_stiffness=hourglass_stiffness)
    for row in case["rows"]:
        _echo("hertz", row, "t_c_error")
    if hourglass_stiffness == "elastic":
        return {**case, "name": "coupling_hertz_elastic",
                "title": "Hertz impact at 30 m/s, elastic stiffness hourglass control: "
                         "contact time and peak force against wall time"}
    if hourglass_stiffness:
        return {**case, "name": "coupling_hertz_stiffness",
                "title": "Hertz impact at 30 m/s, stiffness hourglass control "
                         f"{hourglass_stiffness:g}: contact time and peak force against "
                         "wall time"}
    return {**case, "name": "coupling_hertz",
            "title": "Hertz impact at 30 m/s: contact time and peak force against wall time"}


def _echo(case, row, key):
    print(f"{case:13s} {row['method']:26s} {row['resolution']:>5g}  {key} "
          f"{row[key]:.4g}  wall {row['wall_time']:.2f} s  coupling "
          f"{100 * row['coupling_share']:.0f} % (with the virtual pairs "
          f"{100 * row['coupling_pair_share']:.0f} %)", flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="two resolutions per method")
    parser.add_argument("--hourglass-stiffness", type=hourglass_stiffness_arg, default=0.0,
                        help="only the Hertz case, its FE bodies with the stiffness hourglass "
                             "control of this coefficient ('elastic': from the elastic "
                             "moduli) in place of the viscous one "
                             "(coupling_hertz_stiffness.csv or coupling_hertz_elastic.csv)")
    parser.add_argument("--ratios", action="store_true",
                        help="only issue 4's transmission cases: every L/dx from either "
                             "side, each coupling (coupling_transmission_ratios_fe.csv, "
                             "coupling_transmission_ratios_sph.csv)")
    parser.add_argument("--output", default=os.path.join(os.path.dirname(__file__),
                                                         os.pardir, "docs", "report"))
    args = parser.parse_args(argv)
    if MPI.COMM_WORLD.size > 1:
        sys.exit("coupling_accuracy.py runs on one rank (master-slave and the penalty "
                 "contact are serial)")
    numba.set_num_threads(1)  # steady timings on a shared machine
    resolutions = QUICK if args.quick else RESOLUTIONS
    start = time.perf_counter()
    if args.ratios:
        cases = [ratio_case(side) for side in TRANSMISSION_CASES]
    elif args.hourglass_stiffness:
        cases = [hertz_case(resolutions["hertz"], args.hourglass_stiffness)]
    else:
        cases = [transmission_sweep(resolutions["transmission"]),
                 hertz_case(resolutions["hertz"])]
    folder = os.path.abspath(args.output)
    os.makedirs(folder, exist_ok=True)
    summary = {"machine": machine(), "share_goal": SHARE_GOAL}
    for case in cases:
        summarise_case(case)
        write_csv(case, folder)
        plot_case(case, folder)
        if not case["converge"]:  # every L/dx: R and T per method
            summary[case["name"]] = {
                method: {f"{r['resolution']:g}": [r["reflected"], r["transmitted"]]
                         for r in case["rows"] if r["method"] == method}
                for method in TRANSMISSION_METHODS}
            continue
        summary[case["name"]] = {
            method: {key: row[key] for key in ("resolution", *[m[0] for m in case["metrics"]],
                                                "wall_time", "coupling_share",
                                                "coupling_pair_share")}
            for method, row in case["finest"].items()}
    summary["wall_time"] = time.perf_counter() - start
    print(f"coupling_accuracy: {folder} ({summary['wall_time']:.0f} s)")
    print(json.dumps(summary, default=float))
    return summary


if __name__ == "__main__":
    main()
