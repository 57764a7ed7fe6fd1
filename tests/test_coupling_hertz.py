"""Hertz impact of an elastic ball on an elastic block (verification.md section 2):
coupling.problems.hertz_impact against hertz_reference, for the couplings and the
FE-only penalty contact (issue 4: contact time and peak force within 15 %)."""

import numpy as np
import pytest
from mpi4py import MPI

from dolfinx_sph.coupling.problems import HERTZ_SPEED, hertz_impact, hertz_reference
from scripts import load_script

#: Test resolutions: particles (FE ball: cells) across the diameter. The contact radius is
#: 0.95 mm, the spacing 0.83 mm at 12 and the FE cell 0.63 mm at 16.
N_PARTICLES, N_FE = 12, 16
#: Issue 4's bound on the contact time and the peak force.
HERTZ_TOLERANCE = 0.15


def test_reference_reproduces_the_worked_example():
    """verification.md section 2 at 1 m/s: t_c = 34.70 us, F_max = 149.9 N; and the 1 %
    momentum thresholds of contact_figures measure 0.858 of the exact t_c."""
    ref = hertz_reference(speed=1.0)
    assert ref["t_c"] == pytest.approx(34.70e-6, rel=2e-3)
    assert ref["F_max"] == pytest.approx(149.9, rel=2e-3)
    assert ref["t_c_measured"] / ref["t_c"] == pytest.approx(0.858, abs=0.005)
    assert ref["F_max_measured"] == pytest.approx(ref["F_max"], rel=5e-3)
    # delta_max ~ v^(4/5) for one ball: the scene's 30 m/s
    fast = hertz_reference(speed=HERTZ_SPEED)
    assert fast["delta_max"] / ref["delta_max"] == pytest.approx(HERTZ_SPEED ** 0.8, rel=1e-9)


def _check(r, record_property):
    for key in ("t_c_us", "t_c_error", "F_max_N", "F_max_error", "restitution",
                "energy_error", "penetrations", "wall_time"):
        record_property(f"{r['method']}_{key}", r[key])
    assert r["t_c_error"] < HERTZ_TOLERANCE
    assert r["F_max_error"] < HERTZ_TOLERANCE
    # an elastic impact: the ball comes back with most of its momentum, and the total
    # energy is kept (the rest is in the bodies' vibrations)
    assert 0.6 < r["restitution"] <= 1.0
    assert r["energy_error"] < 0.03


def test_matching_degree_ball_on_block(record_property):
    """The default contact (the particles' stress on the virtual particles, the volume
    transfer). Measured (n = 12, block cells = spacing): t_c error 0.5 %, F_max error
    3.3 %, restitution 0.93, no particle inside a cell, and what the virtual pairs leave
    in the block's cells at the end is -1.2 % of the impact energy; the same on 2 ranks to
    round-off."""
    r = hertz_impact("matching", N_PARTICLES)
    _check(r, record_property)
    record_property("matching_interface_heat", r["interface_heat"])
    assert r["penetrations"] == 0
    assert r["particles"] == 898
    assert np.isfinite(r["history"][1]).all()
    assert abs(r["interface_heat"]) < 0.03
    assert r["restitution"] > 0.9
    assert r["t_c_error"] < 0.03 and r["F_max_error"] < 0.08


def test_matching_degree_with_the_cells_stress(record_property):
    """virtual_stress="cell": the virtual particles carry their cells' stress (the
    published method; tied mode's default). Measured (n = 12): t_c 2.0 % long, F_max
    8.2 % low, restitution 0.86, no particle inside a cell; the virtual pairs leave 14 %
    of the impact energy in the block's cells (a cell's one stress is the mean over its
    depth, a fraction of the contact pressure: docs/coupling.md, "Hertz impact")."""
    r = hertz_impact("matching", N_PARTICLES, coupling_options={"virtual_stress": "cell"})
    r["method"] = "matching_cells_stress"
    _check(r, record_property)
    record_property("matching_cells_stress_interface_heat", r["interface_heat"])
    assert r["penetrations"] == 0


def test_coarse_block_takes_the_contact_in_its_linear_modes(record_property):
    """Block cells twice the spacing (the work-precision set-up), the defaults: the
    reactions reach the hexahedra through the virtual particles' own weights, the linear
    part of Q1, so none of the load goes into the cells' hourglass modes. Measured: t_c
    0.9 % short, F_max 3.7 % low, restitution 0.92. With the surface transfer the face
    nodes alone take the contact patch's uneven sub-cell loads: the block's viscous
    hourglass control dissipates 11 % of the impact energy, t_c 1.9 % long, F_max 7.5 %
    low (benchmarks/hertz_contact.py)."""
    r = hertz_impact("matching", N_PARTICLES, ratio=2.0)
    r["method"] = "matching_coarse_block"
    _check(r, record_property)
    assert r["t_c_error"] < 0.03 and r["F_max_error"] < 0.05
    assert r["restitution"] > 0.9
    assert r["penetrations"] == 0
    surface = hertz_impact("matching", N_PARTICLES, ratio=2.0,
                           coupling_options={"transfer": "surface"})
    assert surface["F_max_error"] > r["F_max_error"] + 0.02


def test_stiffness_hourglass_control_keeps_the_coarse_block_stiff(record_property):
    """Block cells twice the spacing, the particles' stress with the surface transfer,
    whose face-node loads the hexahedra take partly in their hourglass modes: the viscous
    control dissipates that (t_c 1.9 % long, F_max 7.5 % low); the stiffness control
    (hourglass_stiffness 0.1 in place of it) stores it. Measured: t_c 1.2 % short, F_max
    2.5 % low, restitution 0.93, total energy kept to 2e-4."""
    r = hertz_impact("matching", N_PARTICLES, ratio=2.0, hourglass=0.0,
                     hourglass_stiffness=0.1,
                     coupling_options={"virtual_stress": "particles", "transfer": "surface"})
    r["method"] = "matching_stiffness_hourglass"
    _check(r, record_property)
    assert r["t_c_error"] < 0.03 and r["F_max_error"] < 0.05
    assert r["restitution"] > 0.9
    assert r["energy_error"] < 0.005
    assert r["penetrations"] == 0


def test_reactions_at_the_touching_particles_feet(record_property):
    """transfer="foot", block cells twice the spacing: each touching particle's resultant
    from its virtual particles goes to the block at its foot (the linear weights of the
    cell under it), and its virtual neighbours move with the block there. Measured
    (n = 12): t_c 4.0 % long, F_max 7.8 % low, restitution 0.92, total energy kept to
    2e-4 (the volume transfer: 0.9 % short, 3.7 % low; the feet converge from above,
    docs/coupling.md, "Which side is off")."""
    r = hertz_impact("matching", N_PARTICLES, ratio=2.0, coupling_options={"transfer": "foot"})
    r["method"] = "matching_feet"
    _check(r, record_property)
    assert 0.0 < r["t_c_us"] * 1e-6 / hertz_reference()["t_c_measured"] - 1.0 < 0.06
    assert r["F_max_error"] < 0.1
    assert r["restitution"] > 0.9
    assert r["energy_error"] < 0.002
    assert r["penetrations"] == 0


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the probe reads one rank's particles")
def test_feet_give_the_block_its_share_of_the_energy():
    """At the largest compression Hertz puts half the impact energy in each body. At 8
    across, cells twice the spacing, the block (elastic + hourglass) holds 0.18 with the
    volume transfer, which spreads each touching particle's load over its kernel support,
    and 0.31 with the reactions at the feet (benchmarks/hertz_contact.py)."""
    summary = load_script("benchmarks", "hertz_contact").main(
        ["--n", "8", "--ratio", "2", "--runs", "feet", "particles"])
    block = {}
    for run in ("feet", "particles"):
        at = summary[run]["at_largest_compression"]
        assert sum(at.values()) == pytest.approx(1.0, abs=0.005)
        block[run] = at["block_elastic"] + at["block_hourglass"]
    assert abs(block["feet"] - 0.5) < abs(block["particles"] - 0.5) - 0.08


@pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the probe reads one rank's particles")
def test_contact_probe_accounts_for_the_impact_energy():
    """benchmarks/hertz_contact.py at 8 across: its energy account (block kinetic and
    elastic, the block's hourglass work, what the coupling gave the cells, ball kinetic and
    internal) sums to the impact energy at the largest compression and at the end
    (measured within 0.03 %), the viscous hourglass forces only take energy, and the
    ball's pole particle starts half a spacing above the face."""
    summary = load_script("benchmarks", "hertz_contact").main(
        ["--n", "8", "--runs", "particles"])
    run = summary["particles"]
    for when in ("at_largest_compression", "at_end"):
        assert sum(run[when].values()) == pytest.approx(1.0, abs=0.005)
    assert 0.0 <= run["at_largest_compression"]["block_hourglass"] \
        <= run["at_end"]["block_hourglass"]
    assert run["at_end"]["ball_kinetic"] > 0.5
    assert run["pole_height"]["start"] == pytest.approx(0.5, abs=0.02)
    assert 0.0 < run["pole_height"]["lowest"] <= run["pole_height"]["start"]


def test_master_slave_ball_on_block(record_property):
    """Measured (n = 12): t_c 1.6 % long, F_max 3.1 % low, restitution 0.94."""
    r = hertz_impact("master-slave", N_PARTICLES)
    _check(r, record_property)
    assert r["penetrations"] == 0


def test_fe_ball_on_block_with_penalty_contact(record_property):
    """Measured (n = 16): t_c 10.0 % long, F_max 10.4 % low, restitution 0.84."""
    r = hertz_impact("fe-penalty", N_FE)
    _check(r, record_property)


def test_bad_input():
    with pytest.raises(ValueError, match="not one of"):
        hertz_impact("penalty", 8)
    with pytest.raises(ValueError, match="at least 2"):
        hertz_impact("matching", 0)
    with pytest.raises(ValueError, match="multiple of 4"):
        hertz_impact("fe-penalty", 10)
    with pytest.raises(ValueError, match="coupling_options"):
        hertz_impact("master-slave", 8, coupling_options={"virtual_stress": "particles"})
