"""Programmed burn: lighting times, the 1-D slab (front speed, CJ state), bad input.

The slab runs with the serial SPHSolver; under mpirun every rank runs its own copy (the
burn has no collective part unless it is given a communicator).
"""

import numpy as np
import pytest
from mpi4py import MPI

from dolfinx_sph.detonation import (DEFAULT_WIDTH, InitiationPlane, InitiationPoint, plane_slab,
                                    ProgrammedBurn, chapman_jouguet)
from dolfinx_sph.materials import MaterialTable, comp_b, elastic_steel, hmx_jo9159_proxy
from dolfinx_sph.sph import SPHSolver, box, disk, merge

from scripts import load_script

HMX = hmx_jo9159_proxy()
SLAB = 0.02  # slab length, m


def slab(n, *, speed=None, width=DEFAULT_WIDTH):
    """The HMX column of :func:`dolfinx_sph.detonation.plane_slab`, 20 mm long."""
    return plane_slab(HMX, n, length=SLAB, speed=speed, width=width)


def test_chapman_jouguet_of_the_jwl_sets():
    """The CJ point the JWL constants imply lies within 1.5 % (D) and 5 % (P) of the
    tabulated D and P_CJ (the sets are fits; the tangency is not exact in them)."""
    for mat in (HMX, comp_b()):
        cj = chapman_jouguet(mat)
        assert abs(cj["D"] / mat.eos.D_cj - 1) < 0.015
        assert abs(cj["p"] / mat.eos.p_cj - 1) < 0.05
        # the Rayleigh line is tangent to the Hugoniot: a second, independent check
        assert np.isclose(cj["p"], mat.rho0 * cj["D"] * cj["u"], rtol=1e-9)


def test_lighting_times_are_distance_over_speed():
    """Two detonators and a plane: t_light = min (t_k + d_k / D), burn ramps over width dx."""
    table = MaterialTable([HMX])
    dx = 1e-3
    ps = box([0.0, 0.0], [0.02, 0.01], dx, HMX.rho0, e0=HMX.e_initial)
    a, b = np.array([0.002, 0.005]), np.array([0.018, 0.005])
    burn = ProgrammedBurn(ps, table, initiations=[
        InitiationPoint(a), InitiationPoint(b, time=1e-6),
        InitiationPlane([0.0, 0.0], [0.0, 1.0], time=3e-6)], width=2.0)
    D = HMX.eos.D_cj
    expected = np.minimum.reduce([np.linalg.norm(ps.x - a, axis=1) / D,
                                  1e-6 + np.linalg.norm(ps.x - b, axis=1) / D,
                                  3e-6 + ps.x[:, 1] / D])
    assert np.allclose(burn.lighting_times(ps.gid), expected, rtol=1e-14, atol=0.0)
    burn.reset(ps)
    t = 1.5e-6
    burn.apply(ps, t)
    assert np.allclose(ps.burn, np.clip(D * (t - expected) / (2.0 * dx), 0.0, 1.0))
    # the fraction never decreases, and the lookup follows reordering by global id
    order = np.random.default_rng(1).permutation(ps.n)
    ps.permute(order)
    burn.apply(ps, 0.5e-6)
    assert np.allclose(ps.burn, np.clip(D * (t - expected[order]) / (2.0 * dx), 0.0, 1.0))
    assert np.isclose(burn.burn_out_time, (expected + 2.0 * dx / D).max())


def test_only_explosive_particles_burn():
    """A steel disc next to an explosive one keeps burn = 1 (its EOS ignores it) and the
    unlit explosive carries no pressure."""
    steel = elastic_steel()
    table = MaterialTable([HMX, steel])
    dx = 1e-3
    hmx = disk([0.0, 0.0], 0.005, dx, HMX.rho0, e0=HMX.e_initial, material=0)
    wall = disk([0.012, 0.0], 0.004, dx, steel.rho0, material=1, body=1)
    ps = merge(hmx, wall)
    burn = ProgrammedBurn(ps, table, initiations=[InitiationPoint([-0.004, 0.0])])
    solver = SPHSolver(ps, table, burn=burn)
    explosive = solver.ps.mat == 0
    assert burn.n_explosive == hmx.n_owned
    assert np.all(solver.ps.burn[~explosive] == 1.0)
    unlit = explosive & (solver.ps.burn == 0.0)
    assert unlit.sum() > 0.9 * explosive.sum()
    assert np.all(solver.ps.p[unlit] == 0.0)


@pytest.fixture(scope="module")
def slabs():
    return {n: slab(n) for n in (100, 200, 400)}


@pytest.mark.parametrize("n", [100, 200, 400])
def test_slab_front_speed(slabs, n, record_property):
    """The pressure front (p = P_CJ / 2) runs at D within 1 % at every resolution."""
    r = slabs[n]
    error = r["front"] / r["D"] - 1.0
    record_property("front_speed_error", error)
    record_property("peak_over_pcj", r["peak"] / HMX.eos.p_cj)
    record_property("wall_s", r["wall"])
    assert abs(error) < 0.01


def test_slab_state_behind_the_front(slabs, record_property):
    """Behind the front the state satisfies the jump conditions of a steady wave at D
    (mass u = D (1 - V), momentum p = rho0 D u, energy e - e0 = p (1 - V) / (2 rho0)), the
    peak converges with resolution, energy is conserved, and the burn is complete behind
    the front. The peak is that of a weak detonation, below P_CJ (docs/detonation.md:
    the unburnt explosive carries no pressure, so no von Neumann spike forms)."""
    peaks = [slabs[n]["peak"] for n in (100, 200, 400)]
    for n, pk in zip((100, 200, 400), peaks):
        record_property(f"peak_GPa_n{n}", pk / 1e9)
    r = slabs[400]
    D = r["D"]
    assert abs(r["u"] / (D * (1.0 - r["V"])) - 1.0) < 0.03
    assert abs(r["p"] / (HMX.rho0 * D * r["u"]) - 1.0) < 0.03
    de = r["e"] - HMX.e_initial
    assert abs(de / (0.5 * r["p"] * (1.0 - r["V"]) / HMX.rho0) - 1.0) < 0.03
    assert abs(peaks[2] / peaks[1] - 1.0) < 0.01  # converged
    assert peaks[0] < peaks[1] < peaks[2] < HMX.eos.p_cj
    assert abs(r["energy"] / r["energy0"] - 1.0) < 1e-10
    assert np.all(r["burn"][r["x"] < 0.75 * SLAB] == 1.0)  # behind the front: all burnt


#: SPH convergence sequence of the slab: dx halves while h / dx grows (h -> 0 and the
#: neighbour count -> infinity, the limit in which SPH is consistent).
CONVERGENCE = ((400, 1.3), (800, 2.0), (1600, 3.0))


def test_slab_peak_approaches_the_jwl_cj_pressure(record_property):
    """Burnt at the JWL set's own CJ speed (chapman_jouguet: the Rayleigh line tangent to
    its products Hugoniot), the peak rises towards that P_CJ as the SPH resolution
    increases (dx down, h / dx up; Wendland C2, free of pairing at large h / dx): measured
    0.83, 0.87, 0.91 of it. It stays below it: the weak-detonation branch of an inert
    unburnt explosive, which meets the CJ point only tangentially (docs/detonation.md)."""
    cj = chapman_jouguet(HMX)
    ratios = []
    for n, eta in CONVERGENCE:
        r = plane_slab(HMX, n, length=SLAB, speed=cj["D"], eta=eta, kernel="wendland_c2")
        ratios.append(r["peak"] / cj["p"])
        record_property(f"peak_over_jwl_pcj_n{n}_eta{eta:g}", ratios[-1])
        assert abs(r["front"] / cj["D"] - 1.0) < 0.01
    assert ratios[0] < ratios[1] < ratios[2] < 1.0
    assert ratios[2] > 0.88
    # the gap to P_CJ shrinks by at least a third over the sequence
    assert 1.0 - ratios[2] < (2.0 / 3.0) * (1.0 - ratios[0])


def test_bad_input():
    table = MaterialTable([HMX])
    ps = box([0.0], [0.01], 1e-3, HMX.rho0, e0=HMX.e_initial)
    plane = InitiationPlane([0.0], [1.0])
    with pytest.raises(ValueError, match="inside"):
        ProgrammedBurn(ps, table, initiations=[InitiationPoint([0.05])])
    with pytest.raises(ValueError, match="inside"):
        ProgrammedBurn(ps, table, initiations=[InitiationPlane([-0.01], [1.0])])
    with pytest.raises(ValueError, match="speed must be > 0"):
        ProgrammedBurn(ps, table, initiations=[plane], speed=0.0)
    with pytest.raises(ValueError, match="speed must be > 0"):
        ProgrammedBurn(ps, table, initiations=[plane], speed=-9000.0)
    with pytest.raises(ValueError, match="width must be > 0"):
        ProgrammedBurn(ps, table, initiations=[plane], width=0.0)
    with pytest.raises(ValueError, match="at least one initiation"):
        ProgrammedBurn(ps, table, initiations=[])
    with pytest.raises(ValueError, match="2 coordinates but the particles are 1-D"):
        ProgrammedBurn(ps, table, initiations=[InitiationPoint([0.0, 0.0])])
    with pytest.raises(ValueError, match="time must be >= 0"):
        InitiationPoint([0.0], time=-1.0)
    with pytest.raises(ValueError, match="normal must be non-zero"):
        InitiationPlane([0.0], [0.0])
    steel = elastic_steel()
    inert = box([0.0], [0.01], 1e-3, steel.rho0)
    with pytest.raises(ValueError, match="no explosive"):
        ProgrammedBurn(inert, MaterialTable([steel]), initiations=[plane])
    with pytest.raises(ValueError, match="no JWL EOS"):
        chapman_jouguet(steel)


@pytest.mark.skipif(MPI.COMM_WORLD.size < 2, reason="needs several ranks")
def test_burn_over_ranks_matches_serial():
    """Particles split over the ranks, burn built with the communicator: every rank sees
    the lighting times of all explosive particles, equal to the serial ones."""
    comm = MPI.COMM_WORLD
    table = MaterialTable([HMX])
    full = box([0.0, 0.0], [0.01, 0.004], 5e-4, HMX.rho0, e0=HMX.e_initial)
    mine = full.select(np.arange(full.n) % comm.size == comm.rank)
    ini = [InitiationPoint([0.001, 0.002])]
    split = ProgrammedBurn(mine, table, initiations=ini, comm=comm)
    serial = ProgrammedBurn(full, table, initiations=ini)
    assert split.n_explosive == full.n
    assert np.array_equal(split.lighting_times(full.gid), serial.lighting_times(full.gid))


serial = pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="the FE-SPH coupling is serial so far")


@serial
def test_gurney_cylinder(record_property):
    """HMX disc in a steel tube (2-D section, axis initiation, matching-degree coupling):
    the mean radial wall velocity at three times the initial radius (the products expanded
    about ten-fold) is within 5 % of Gurney's terminal sqrt(2E) (M/C + 1/2)^(-1/2) with
    sqrt(2E) = 2.97 km/s (a commonly quoted value; measured 0.991), no particle is left
    beyond the wall, and the energy account closes within 1 %."""
    gurney = load_script("benchmarks", "gurney")
    r = gurney.run(0.5e-3, expansion=3.0, check_every=1)
    record_property("V_over_gurney", r["ratio"])
    record_property("energy_error", r["energy_error"])
    record_property("wall_s", r["wall"])
    assert abs(r["ratio"] - 1.0) < 0.05
    assert r["crossings"] == 0 and r["inside"] == 0
    assert abs(r["energy_error"]) < 0.01
    # the wall is still (slowly) accelerating at the end: Gurney is the terminal velocity
    h = r["history"]
    assert h[-1, 2] >= h[:, 2].max() - 1e-9


def test_distributed_burn_matches_serial():
    """The slab on DistributedSPH (all particles start on rank 0, the layer spreads them;
    the burn built with the communicator) equals the serial run particle by particle."""
    from dolfinx_sph.parallel.sph_step import DistributedSPH

    comm = MPI.COMM_WORLD
    table = MaterialTable([HMX])
    ini = [InitiationPlane([0.0], [1.0])]

    def particles():
        return box([0.0], [0.01], 5e-5, HMX.rho0, e0=HMX.e_initial)

    steps = 120
    serial = SPHSolver(particles(), table, burn=ProgrammedBurn(particles(), table,
                                                              initiations=ini))
    for _ in range(steps):
        serial.step()
    mine = particles()
    if comm.rank:
        mine = mine.select(np.zeros(0, dtype=np.int64))
    burn = ProgrammedBurn(mine, table, initiations=ini, comm=comm)
    dist = DistributedSPH(comm, mine, table, burn=burn)
    for _ in range(steps):
        dist.step()
    fields = dist.gather(("gid", "p", "rho", "burn", "x"))
    if comm.rank == 0:
        order = np.argsort(serial.ps.gid)
        assert np.array_equal(fields["gid"], serial.ps.gid[order])
        assert 0.2 < np.mean(serial.ps.burn) < 0.9  # the front is inside the slab
        for name in ("p", "rho", "burn", "x"):
            ref = getattr(serial.ps, name)[order]
            assert np.max(np.abs(fields[name] - ref)) <= 1e-10 * np.max(np.abs(ref)), name
