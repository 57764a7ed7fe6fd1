"""The work-precision report (benchmarks/report.py --quick): files, no NaN, physics bounds.

Serial only: the coupled cases and the seed scenes run on one rank.
"""

import csv
import math
import os

import pytest
from mpi4py import MPI

from scripts import load_script

CASES = ("fe_bar", "sod", "noh", "rings", "transmission", "slab", "gurney", "hertz",
         "impact_sphere", "detonation_cylinder")

pytestmark = pytest.mark.skipif(MPI.COMM_WORLD.size > 1,
                                reason="the report's coupled cases run on one rank")


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    report = load_script("benchmarks", "report")
    folder = str(tmp_path_factory.mktemp("report"))
    figures = report.main(["--quick", "--output", folder])
    return folder, figures


def _rows(figures, case, method=None):
    rows = figures["cases"][case]["rows"]
    return [r for r in rows if method is None or r["method"] == method]


def _finest(figures, case, method):
    return max(_rows(figures, case, method), key=lambda r: r["resolution"])


def test_files_written_without_nan(quick_report):
    folder, figures = quick_report
    written = set(os.listdir(folder))
    assert "report.md" in written
    for case in CASES:
        assert {f"{case}.csv", f"{case}.png"} <= written, case
        with open(os.path.join(folder, f"{case}.csv")) as f:
            rows = list(csv.DictReader(f))
        assert len(rows) >= 1, case
        for row in rows:
            for key, value in row.items():
                assert value.strip().lower() not in ("nan", "inf", "-inf", ""), (case, key)
                try:
                    assert math.isfinite(float(value)), (case, key)
                except ValueError:
                    pass  # a method name
    text = open(os.path.join(folder, "report.md")).read()
    assert "## Headline" in text and "numba threads" in text and "MPI ranks" in text
    assert "Hertz impact" in text
    for case in CASES:
        assert f"({case}.png)" in text and f"({case}.csv)" in text
    # the statement of where the matching-degree method stands is computed, per case
    assert "| Coupled FE\\|SPH bar: transmission | plain hybrid |" in text
    assert figures["cases"]["fe_bar"]["rates"]
    # each case runs at several resolutions (the seed scenes: one per method in --quick)
    for case in ("fe_bar", "sod", "noh", "rings", "transmission", "slab", "gurney"):
        methods = {r["method"] for r in _rows(figures, case)}
        for m in methods:
            assert len(_rows(figures, case, m)) >= 3, (case, m)


def test_fe_bar_plateau_and_arrival(quick_report):
    _, figures = quick_report
    for method in ("FE only (Q1 quads)", "FE only (P1 triangles)"):
        finest = _finest(figures, "fe_bar", method)
        assert finest["plateau_error"] < 0.02, method
        assert abs(finest["front_error_cells"]) < 2.0, method


def test_sph_sod_and_noh_bounds(quick_report):
    _, figures = quick_report
    sod = _finest(figures, "sod", "SPH only")
    assert sod["plateau_error"] < 0.03      # tests/test_sph_hydro.py bounds
    assert sod["shock_error_dx"] < 2.0
    rows = _rows(figures, "sod")
    assert rows[-1]["l1_density"] < rows[0]["l1_density"]  # converges
    noh = _finest(figures, "noh", "SPH only")
    assert noh["plateau_error"] < 0.01
    assert noh["energy_error"] < 1e-12


def test_rings_bounce_intact_with_energy_kept(quick_report):
    _, figures = quick_report
    for r in _rows(figures, "rings"):
        assert r["energy_error"] < 1e-10
        assert r["components"] == 1
        assert r["rebound"] > 0.3


def test_coupled_transmission_reflection_bound(quick_report):
    _, figures = quick_report
    for r in _rows(figures, "transmission", "matching"):
        # quick pulse (ramp 8, width 8): docs/coupling.md measured R 1.4-9 % there
        assert r["reflected"] < 0.10, r["resolution"]
        assert r["transmission_error"] < 0.10, r["resolution"]


def test_detonation_slab_and_gurney(quick_report):
    _, figures = quick_report
    for r in _rows(figures, "slab"):
        assert r["front_error"] < 0.01
        assert 0.6 < r["peak_over_pcj"] < 1.0  # the weak detonation (docs/detonation.md)
    finest = _finest(figures, "gurney", "matching (virtual density = particles)")
    assert finest["velocity_error"] < 0.10
    assert finest["energy_error"] < 0.06
    assert finest["inside"] == 0


def test_seed_scenes_matching_never_penetrates(quick_report):
    _, figures = quick_report
    impact = {r["method"]: r for r in _rows(figures, "impact_sphere")}
    assert {"matching", "plain hybrid", "master-slave", "FE only", "SPH only"} <= set(impact)
    assert impact["matching"]["max_penetrations"] == 0
    assert impact["matching"]["energy_error"] < 0.05
    for r in _rows(figures, "detonation_cylinder"):
        assert r["crossings"] == 0
        assert r["energy_error"] < 0.05


def test_hertz_every_method_and_the_matching_bound(quick_report):
    """Every method makes contact and rebounds; at the finest quick resolution (12 across,
    block cells twice the spacing) the matching-degree ball's contact time and peak force
    (contact mode's default, the particles' stress) are within 20 % of Hertz (measured
    1.9 % and 7.5 %; with the cells' stress 6.8 % and 15 %) with no particle inside a cell
    at any resolution (measured: none at 4, 8 and 12 across)."""
    _, figures = quick_report
    rows = _rows(figures, "hertz")
    assert {"matching", "matching, cells' stress", "matching, feet", "plain hybrid",
            "master-slave", "FE only (penalty contact)"} <= {r["method"] for r in rows}
    for r in rows:
        assert 0.0 < r["t_c_us"] < 60.0
        assert r["F_max_N"] > 0.0
        assert 0.0 < r["restitution"] <= 1.0
    finest = _finest(figures, "hertz", "matching")
    assert finest["resolution"] == 12
    assert finest["t_c_error"] < 0.2 and finest["F_max_error"] < 0.2
    assert all(r["penetrations"] == 0 for r in _rows(figures, "hertz", "matching"))

def test_coupling_accuracy_quick(tmp_path):
    """benchmarks/coupling_accuracy.py --quick: its files, the matching degree's
    reflection below the plain hybrid's at L/dx = 2 at both pulse resolutions (measured
    0.038 vs 0.066 at 4 spacings per ramp, 0.019 vs 0.038 at 8), and the two coupling
    shares of each Hertz method."""
    summary = load_script("benchmarks", "coupling_accuracy").main(
        ["--quick", "--output", str(tmp_path)])
    for name in ("coupling_transmission", "coupling_hertz"):
        assert (tmp_path / f"{name}.csv").exists() and (tmp_path / f"{name}.png").exists()
    with open(tmp_path / "coupling_transmission.csv") as f:
        rows = list(csv.DictReader(f))
    for ramp in ("4.0", "8.0"):
        by = {r["method"]: float(r["reflected"]) for r in rows if r["resolution"] == ramp}
        assert by["matching"] < by["plain hybrid"]
    hertz = summary["coupling_hertz"]
    assert set(hertz) == {"matching", "matching, cells' stress", "matching, feet",
                          "plain hybrid", "master-slave", "FE only (penalty contact)"}
    assert all(math.isfinite(m["t_c_error"]) for m in hertz.values())
    # the virtual-particle couplings' pair passes run in the SPH stage and count in the
    # second share only; the other methods make no virtual particles
    for name, m in hertz.items():
        if name.startswith(("matching", "plain hybrid")):
            assert m["coupling_pair_share"] > m["coupling_share"] > 0.0, name
        else:
            assert m["coupling_pair_share"] == m["coupling_share"], name
