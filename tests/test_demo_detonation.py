"""The detonation-cylinder demo runs end to end (--quick) and shows its physics."""

import os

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
