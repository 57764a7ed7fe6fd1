"""The ball-impact scene (demos/impact_sphere.py): every method's --quick 2-D run."""

import json
import os

import numpy as np
import pytest
from mpi4py import MPI

from dolfinx_sph.coupling import matching as matching_module
from scripts import load_script

serial = pytest.mark.skipif(MPI.COMM_WORLD.size > 1,
                            reason="the scene's contact and coupling run on one rank")


@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory):
    folder = str(tmp_path_factory.mktemp("impact"))
    demo = load_script("demos", "impact_sphere")
    summaries = demo.main(["--quick", "--method", "all", "--output", folder])
    return demo, os.path.join(folder, "2d"), {s["method"]: s for s in summaries}


@serial
def test_every_method_writes_its_files_without_nan(quick_runs):
    demo, folder, summaries = quick_runs
    assert set(summaries) == set(demo.METHODS)
    for method, summary in summaries.items():
        written = set(os.listdir(os.path.join(folder, method)))
        assert {"history.csv", "summary.json", "snapshot.png"} <= written, method
        assert ({"mesh.xdmf"} if method != "sph-only" else {"particles.pvd"}) <= written
        assert summary["finite"], method
        history = np.loadtxt(os.path.join(folder, method, "history.csv"), delimiter=",",
                             skiprows=1)
        assert np.isclose(history[-1, 0], summary["t_end"])
    for name in ("velocity.png", "force.png", "penetrations.png", "energy.png", "summary.md"):
        assert os.path.getsize(os.path.join(folder, name)) > 0
    table = open(os.path.join(folder, "summary.md")).read()
    assert all(f"| {m} |" in table for m in demo.METHODS)


@serial
def test_matching_degree_run_has_no_penetration_and_keeps_its_energy(quick_runs):
    _, folder, summaries = quick_runs
    matching = summaries["matching"]
    assert matching["max_penetrations"] == 0
    assert matching["energy_error"] < 0.05
    # the plain hybrid baseline lets the finer particles through (the point of the method)
    assert summaries["plain-hybrid"]["max_penetrations"] > 0
    with open(os.path.join(folder, "matching", "summary.json")) as f:
        assert json.load(f)["max_penetrations"] == 0


@serial
def test_contact_point_leaves_the_impact_speed_for_good(quick_runs):
    """Identical materials: the interface takes about half the impact speed at once and the
    ball decelerates; a contact that gave the ball back its 500 m/s (the elastic take-off
    of an FE slip line) would fail this."""
    demo, folder, _ = quick_runs
    history = np.loadtxt(os.path.join(folder, "matching", "history.csv"), delimiter=",",
                         skiprows=1)
    t, v_ball = history[:, 0], history[:, 1]
    after = t > 1.0e-6
    assert np.all(np.abs(v_ball[after]) < 0.8 * demo.SPEED)
    assert np.all(v_ball[after] < 0.0)                    # still moving into the target
    assert abs(v_ball[-1]) < 0.5 * demo.SPEED


@pytest.mark.skipif(MPI.COMM_WORLD.size == 1, reason="the refusal under mpirun")
def test_refuses_to_run_under_mpi():
    with pytest.raises(SystemExit, match="one rank"):
        load_script("demos", "impact_sphere").main(["--quick", "--output", "unused"])


@serial
def test_particles_stress_first_contact_is_smooth_only_with_the_blend(tmp_path, monkeypatch,
                                                                     record_property):
    """The quick 2-D seed impact with the particles' stress on the virtual particles. It
    blends in over three wave transits of each newly active cell, so the first contact of
    the 500 m/s ball on nodes that have not moved yet stays smooth: the high-frequency
    fractions of the pole particle's velocity and of the interface force stay below 0.05
    and 0.12 (measured 0.019 and 0.093; 0.027 and 0.042 with the cells' stress), and
    nothing gets into the target. Without the blend the particles' stress pushes the nodes
    off at once and the contact point chatters between -500 and -160 m/s (fractions
    measured 0.171 and 0.140)."""
    demo = load_script("demos", "impact_sphere")
    runs, default = {}, matching_module.BLEND_TRANSITS
    for transits in (default, 1e-9):
        monkeypatch.setattr(matching_module, "BLEND_TRANSITS", transits)
        (runs[transits],) = demo.main(["--quick", "--method", "matching", "--virtual-stress",
                                       "particles", "--output", str(tmp_path / str(transits))])
    blended, at_once = runs[default], runs[1e-9]
    for name, run in (("blended", blended), ("at_once", at_once)):
        for key in ("hf_velocity", "hf_force"):
            record_property(f"{name}_{key}", run[key])
    assert blended["hf_velocity"] < 0.05
    assert blended["hf_force"] < 0.12
    assert blended["max_penetrations"] == 0 and blended["finite"]
    assert at_once["hf_velocity"] > 0.1


@serial
def test_push_back_keeps_the_crater_lip_free_of_particles(tmp_path, record_property):
    """The full 2-D run to 10 us: ball particles sliding over the crater's lip ride on its
    crest node, and the matching coupling alone leaves up to four just inside the cells
    (from 8.2 us; recorded, not asserted). With --push-back (the coupling's push_back)
    none is inside at any step, and the contact stays that of the matching
    run: the impulse given to the target within 1e-4 (measured 2e-6), the face's
    velocity within 1 % (0.35 %), the energy kept to 0.1 %. (The ball's lowest particle,
    one particle, differs by 2.7 %.)"""
    demo = load_script("demos", "impact_sphere")
    runs, momentum = {}, {}
    for extra in ([], ["--push-back"]):
        folder = tmp_path / str(bool(extra))
        (runs[bool(extra)],) = demo.main(["--method", "matching", "--t-end", "1e-5",
                                          "--output", str(folder), *extra])
        history = np.loadtxt(folder / "2d" / "matching" / "history.csv", delimiter=",",
                             skiprows=1)
        momentum[bool(extra)] = history[-1, 3]
    alone, pushed = runs[False], runs[True]
    record_property("penetrations_without_push_back", alone["max_penetrations"])
    record_property("impulse_difference", momentum[True] / momentum[False] - 1.0)
    assert pushed["max_penetrations"] == 0 and pushed["finite"]
    assert momentum[True] == pytest.approx(momentum[False], rel=1e-4)
    assert pushed["v_target_end"] == pytest.approx(alone["v_target_end"], rel=0.01)
    assert pushed["energy_error"] < 1e-3


@serial
def test_friction_option_reaches_the_couplings_and_is_checked():
    """--friction MU: the matching coupling caps its pairs' shear with it, master-slave
    and fe-only's penalty contacts take it as their Coulomb coefficient; a negative one
    is refused before any run."""
    demo = load_script("demos", "impact_sphere")
    with pytest.raises(SystemExit):
        demo.parse_args(["--quick", "--friction", "-0.1"])
    args = demo.parse_args(["--quick", "--friction", "0.2"])
    for method in ("matching", "master-slave", "fe-only"):
        scene = demo.Scene(method, 2, args.resolution, args.ratio, MPI.COMM_WORLD,
                           friction=args.friction)
        assert all(coupling.friction == 0.2 for coupling in scene.couplings)
    default = demo.Scene("master-slave", 2, args.resolution, args.ratio, MPI.COMM_WORLD)
    assert default.couplings[0].friction == 0.0


@serial
def test_transfer_option_reaches_the_couplings_and_is_checked():
    """--transfer foot: the matching coupling returns each particle's resultant at its
    foot; with --friction it is refused before any run (the feet take no friction)."""
    demo = load_script("demos", "impact_sphere")
    with pytest.raises(SystemExit):
        demo.parse_args(["--quick", "--transfer", "foot", "--friction", "0.1"])
    args = demo.parse_args(["--quick", "--transfer", "foot"])
    scene = demo.Scene("matching", 2, args.resolution, args.ratio, MPI.COMM_WORLD,
                       transfer=args.transfer)
    assert scene.couplings[0].transfer == "foot"
    default = demo.Scene("matching", 2, args.resolution, args.ratio, MPI.COMM_WORLD)
    assert default.couplings[0].transfer == "volume"
