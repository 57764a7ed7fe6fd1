"""The detonation-cylinder demo runs end to end (--quick) and shows its physics."""

import os
import re

import numpy as np
import pytest
from mpi4py import MPI

from scripts import load_script


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the FE-SPH coupling is serial so far")
def test_detonation_cylinder_quick(tmp_path):
    """No NaN, no particle through the shell, the fronts meet at L / (2 D) within the time
    the front needs for three particle spacings (the pressure front trails the lighting
    front by the burn ramp), the wall at the collision plane moves out faster than at the
    quarter plane, and the energy account closes within 5 %."""
    demo = load_script("demos", "detonation_cylinder")
    figures = demo.main(["--quick", "--output", str(tmp_path)])
    assert figures["finite"]
    assert figures["crossings"] == 0 and figures["inside_cells_max"] == 0
    lag = 3.0 * figures["dx"] / 9110.0  # HMX proxy's D
    assert abs(figures["t_collision"] - figures["t_collision_expected"]) < lag
    assert figures["v_mid"] > figures["v_quarter"] > 0.0
    assert figures["x_mid"] > figures["x_quarter"] > demo.RADIUS + demo.WALL
    assert abs(figures["energy_error"]) < 0.05
    written = set(os.listdir(tmp_path))
    assert {"history.csv", "summary.md", "cut_05us.png", "wall_radius.png",
            "collision.png", "shell.xdmf", "particles.pvd"} <= written
    assert np.isfinite(figures["wall_time"])
    # the guard is a backstop: the coupling carries the walls (the guard's impulse is
    # 0.5 % of the walls' momentum at 40 across, docs/detonation.md)
    assert figures["guard"] and figures["guard_impulse_share"] < 0.05


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the FE-SPH coupling is serial so far")
def test_detonation_cylinder_3d_quick_holds_its_charge(tmp_path):
    """The full 3-D cylinder at 10 particles across (h = 2.6 mm against a 2 mm wall of
    1 mm cells, where the coupling alone let 448 particles into the wall): with the
    guard no particle is through the shell or inside a cell at any step, the collision
    plane's wall moves out faster than the quarter plane's, and the energy closes within
    5 %."""
    demo = load_script("demos", "detonation_cylinder")
    figures = demo.main(["--dim", "3", "--quick", "--output", str(tmp_path)])
    assert figures["finite"]
    assert figures["crossings"] == 0 and figures["inside_cells_max"] == 0
    assert figures["v_mid"] > figures["v_quarter"] > 0.0
    assert abs(figures["energy_error"]) < 0.05


class _Killed(Exception):
    """The stand-in for a job killed between two checkpoints."""


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the FE-SPH coupling is serial so far")
def test_detonation_cylinder_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    """The quick run stopped by --stop-after, resumed, killed 15 steps after its last
    checkpoint and resumed again ends where the uninterrupted run ends: the same number of
    steps, the walls' velocities and positions to 1e-5 relative, the energy drift to 1e-8 of
    the charge's energy, every history row once (its times to 1e-5 relative, its energy
    account to 1e-5 of the charge's energy) and every output instant once in the XDMF and
    particle series. Not to round-off: the neighbour list is built anew at each restart, and
    the round-off of its new summation order can move a discrete event of the coupling by a
    step (a virtual particle's nearest facet changing hands as the shell moves). Measured
    (2026-12-24, throw-away scripts with this test's steps): the walls 1.1e-6 relative, the
    times 6.2e-7, the kinetic energies 1.2e-6 of the charge's energy, the energy drift 7e-10;
    whether an event moves depends on the round-off (stopped at step 40 the code before the
    vectorised pair loops moved none: times 1.9e-9; stopped at step 30 it moved one: times
    5.5e-7). A state the checkpoint lost shows far above these bounds: resumed without the
    step history (the last dt), the times are 1.9e-3 off and the walls 1.6e-3-5.3e-3."""
    demo = load_script("demos", "detonation_cylinder")
    straight = demo.main(["--quick", "--output", str(tmp_path / "straight")])
    out = str(tmp_path / "parts")
    stopped = demo.main(["--quick", "--output", out, "--stop-after", "40"])
    assert stopped["stopped"] and stopped["steps"] == 40
    step = demo.Simulation.step

    def killed_at_step_90(sim, dt):
        if sim.step_count == 90:
            raise _Killed
        step(sim, dt)

    monkeypatch.setattr(demo.Simulation, "step", killed_at_step_90)
    with pytest.raises(_Killed):
        demo.main(["--quick", "--output", out, "--resume", "--checkpoint-every", "25"])
    monkeypatch.undo()
    resumed = demo.main(["--quick", "--output", out, "--resume"])
    assert resumed["steps"] == straight["steps"]
    for name in ("v_mid", "v_quarter", "x_mid", "x_quarter"):
        assert resumed[name] == pytest.approx(straight[name], rel=1e-5, abs=1e-12), name
    # a drift already in units of the charge's energy (measured: 1e-10 apart)
    assert resumed["energy_error"] == pytest.approx(straight["energy_error"], abs=1e-8)
    assert resumed["crossings"] == straight["crossings"] == 0
    history = [np.genfromtxt(os.path.join(folder, "history.csv"), delimiter=",", names=True)
               for folder in (str(tmp_path / "straight"), out)]
    assert len(history[0]) == len(history[1]) == straight["steps"] + 1
    assert np.allclose(history[1]["t"], history[0]["t"], rtol=1e-5, atol=0.0)
    scale = history[0]["energy_total"][0]
    for name in ("energy_total", "fe_kinetic", "sph_kinetic", "sph_internal"):
        assert np.abs(history[1][name] - history[0][name]).max() <= 1e-5 * scale, name
    for series, pattern in (("shell.xdmf", r'Time Value="([^"]+)"'),
                            ("particles.pvd", r'timestep="([^"]+)"')):
        times = [np.array(re.findall(pattern, open(os.path.join(folder, series)).read()),
                          dtype=float) for folder in (str(tmp_path / "straight"), out)]
        assert len(times[1]) == len(times[0]) and np.allclose(times[1], times[0], rtol=1e-5)


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the FE-SPH coupling is serial so far")
def test_detonation_cylinder_refuses_a_bad_resume(tmp_path):
    """--resume without a checkpoint, or with options of another scene, and a negative
    step count: one-line errors before anything is built."""
    demo = load_script("demos", "detonation_cylinder")
    with pytest.raises(SystemExit, match="no checkpoint in"):
        demo.main(["--quick", "--output", str(tmp_path), "--resume"])
    demo.main(["--quick", "--output", str(tmp_path), "--stop-after", "2"])
    with pytest.raises(SystemExit, match="resume with the options of the run that wrote it"):
        demo.main(["--quick", "--no-guard", "--output", str(tmp_path), "--resume"])
    with pytest.raises(SystemExit):
        demo.parse_args(["--stop-after", "-1"])
