"""Checkpoints: a coupled FE + SPH run (and a particle-only one) stopped at a checkpoint and
resumed in a scene built anew matches the uninterrupted run; bad restarts are refused."""

import os

import numpy as np
import pytest
from mpi4py import MPI

from dolfinx_sph import Simulation
from dolfinx_sph.coupling import MatchingDegreeCoupling
from dolfinx_sph.coupling.problems import block_and_particles
from dolfinx_sph.materials import elastic

SIZE, SPEED = 0.01, 100.0
#: Two spacings of travel after first touch: the particles press on the block.
T_END = 1.5 * SIZE / 4 / 6 / SPEED + 2e-6


def _scene(with_solid=True, virtual_stress=None):
    solid, sph, tags = block_and_particles(size=SIZE, n=4, ratio=6.0, speed=SPEED,
                                           material=elastic(2700.0, 70e9, 0.33))
    if not with_solid:
        return Simulation(particles=sph)
    options = {} if virtual_stress is None else {"virtual_stress": virtual_stress}
    return Simulation(solid=solid, particles=sph,
                      couplings=[MatchingDegreeCoupling(solid, sph, tags, 2, **options)])


def _particles(sim):
    """(x, v, e) of every particle sorted by global id, on every rank."""
    sph = sim.particles
    if hasattr(sph, "gather"):
        got = sph.gather(["x", "v", "e"])
        got = MPI.COMM_WORLD.bcast(got, root=0)
        return got["x"], got["v"], got["e"]
    ps = sph.ps
    order = np.argsort(ps.gid[:ps.n_owned])
    return ps.x[order], ps.v[order], ps.e[order]


@pytest.mark.parametrize("with_solid, virtual_stress",
                         [(True, None), (True, "particles"), (False, None)],
                         ids=["coupled", "coupled-particles-stress", "particles"])
def test_resumed_run_matches_the_uninterrupted_one(tmp_path_factory, with_solid,
                                                   virtual_stress):
    """Run to T_END (stopping at half of it), and to half of it with a checkpoint, then resume
    from it in a new scene: the same number of steps, the particles' positions to 1e-12 of the
    block size and their velocities and energies to 1e-9 relative (the neighbour list is built
    anew on restart, so its sums run in another order: round-off), the FE nodes alike, and the
    energy account (coupled: with the interface's absorbed work) to 1e-10. With the
    particles' stress the checkpoint falls while it blends in (three wave transits of a
    cell, 1.2 us here): the cells' activity times come back with it."""
    folder = MPI.COMM_WORLD.bcast(str(tmp_path_factory.mktemp("ckpt")), root=0)
    straight = _scene(with_solid, virtual_stress)
    straight.run(0.5 * T_END)  # run() shortens its last step to land on the end time
    straight.run(T_END)
    first = _scene(with_solid, virtual_stress)
    first.run(0.5 * T_END, checkpoint=folder)
    resumed = _scene(with_solid, virtual_stress)
    resumed.load_checkpoint(folder)
    assert resumed.t == first.t and resumed.step_count == first.step_count
    # the energy account of the last step, before any new one (a resumed loop's first row)
    assert resumed.energy() == pytest.approx(first.energy(), rel=1e-12, abs=1e-12)
    resumed.run(T_END)
    assert resumed.step_count == straight.step_count
    x, v, e = _particles(resumed)
    x_ref, v_ref, e_ref = _particles(straight)
    assert np.abs(x - x_ref).max() <= 1e-12 * SIZE
    assert np.abs(v - v_ref).max() <= 1e-9 * SPEED
    assert np.abs(e - e_ref).max() <= 1e-9 * np.abs(e_ref).max()
    if with_solid:
        assert np.abs(resumed.solid.x - straight.solid.x).max() <= 1e-12 * SIZE
        assert np.abs(straight.solid.v).max() > 0.1  # the block was hit
    energy, energy_ref = resumed.energy(), straight.energy()
    assert energy["total"] == pytest.approx(energy_ref["total"], rel=1e-10)


def test_a_checkpoint_of_another_scene_is_refused(tmp_path_factory):
    """A coupled scene's checkpoint loaded into a particle-only scene: a one-line error."""
    folder = MPI.COMM_WORLD.bcast(str(tmp_path_factory.mktemp("ckpt")), root=0)
    sim = _scene(True)
    sim.run(0.2 * T_END, checkpoint=folder)
    with pytest.raises(ValueError, match="holds solid and this scene lacks them"):
        _scene(False).load_checkpoint(folder)


def test_the_callers_arrays_come_back_with_the_checkpoint(tmp_path_factory):
    """``save_checkpoint(extra=)`` stores a loop's own arrays with the scene and
    ``load_checkpoint`` returns them as written; the file is renamed into place, so no
    partial file is left beside it."""
    folder = MPI.COMM_WORLD.bcast(str(tmp_path_factory.mktemp("ckpt")), root=0)
    sim = _scene(False)
    sim.run(0.2 * T_END)
    rows = np.arange(12.0).reshape(4, 3) * sim.t
    sim.save_checkpoint(folder, extra={"rows": rows, "keys": np.array(["t", "v", "e"]),
                                       "done": np.array([True, False])})
    MPI.COMM_WORLD.barrier()
    assert not [name for name in os.listdir(folder) if name.endswith(".part")]
    resumed = _scene(False)
    extra = resumed.load_checkpoint(folder)
    assert resumed.t == sim.t
    assert set(extra) == {"rows", "keys", "done"}
    assert np.array_equal(extra["rows"], rows)
    assert list(extra["keys"]) == ["t", "v", "e"]
    assert extra["done"].tolist() == [True, False]


def test_a_checkpoint_without_activity_times_is_refused_only_where_they_matter():
    """Checkpoints written before the coupling kept its cells' activity times: the cells'
    stress does not use them and resumes; the particles' stress blends with them and
    refuses with a one-line error."""
    old = {"scalars": np.array([0.0, 0.0])}
    _scene(True, "cell").couplings[0].restore_state(old)
    with pytest.raises(ValueError, match="activity times"):
        _scene(True, "particles").couplings[0].restore_state(old)
