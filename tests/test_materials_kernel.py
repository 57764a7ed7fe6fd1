"""update_points on mixed batches: threads, branching by kind, table helpers, wave speed."""

import math

import numba
import numpy as np
import pytest

from dolfinx_sph.materials import (EOS_JWL, EOS_MIE_GRUNEISEN, FAILURE_JOHNSON_COOK,
                                   KIND_EOS, KIND_FAILURE, KIND_STRENGTH, NPARAM,
                                   STRENGTH_ELASTIC, STRENGTH_JOHNSON_COOK, IdealGasEOS,
                                   Material, MaterialState, MaterialTable, al2024_t4,
                                   al6061_t6, elastic_aluminium, longitudinal_wave_speed,
                                   shear_modulus, steel_4340, tnt, update_points,
                                   update_points_serial)


@pytest.fixture(scope="module")
def table():
    return MaterialTable([al6061_t6(), steel_4340(), tnt(), elastic_aluminium(), al2024_t4(),
                          Material("air", 1.2, IdealGasEOS(1.4))])


def random_batch(table, n, seed=0):
    rng = np.random.default_rng(seed)
    mat = rng.integers(0, len(table), n)
    state = MaterialState.create(table, mat, e=1.0e3)
    L = rng.normal(scale=2e5, size=(n, 3, 3))
    state.rho *= 1.0 + rng.uniform(-0.05, 0.05, n)
    return state, L


def run(kernel, table, state, L, dt, nsteps):
    for _ in range(nsteps):
        kernel(table.params, table.kinds, state.mat, L, dt, state.rho, state.e, state.S,
               state.p, state.c, state.eps_p, state.T, state.damage, state.burn)
    return state


def arrays(state):
    return [state.rho, state.e, state.S, state.p, state.c, state.eps_p, state.T,
            state.damage, state.burn]


def test_parallel_serial_and_one_thread_agree(table):
    ref = run(update_points_serial, table, *random_batch(table, 3000), 1e-7, 20)
    assert ref.eps_p.max() > 0.0 and np.isfinite(ref.S).all()
    par = run(update_points, table, *random_batch(table, 3000), 1e-7, 20)
    nthreads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = run(update_points, table, *random_batch(table, 3000), 1e-7, 20)
    finally:
        numba.set_num_threads(nthreads)
    for a, b, c in zip(arrays(ref), arrays(par), arrays(one)):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)


def test_batch_equals_point_by_point(table):
    state, L = random_batch(table, 37, seed=3)
    singles = []
    for i in range(37):
        s1 = MaterialState(*(np.array(getattr(state, f)[i:i + 1]) for f in
                             ("rho", "e", "S", "p", "c", "eps_p", "T", "damage", "burn",
                              "mat")))
        singles.append(run(update_points_serial, table, s1, L[i:i + 1].copy(), 1e-7, 5))
    run(update_points, table, state, L, 1e-7, 5)
    for name in ("S", "p", "e", "eps_p", "T", "damage", "c"):
        np.testing.assert_array_equal(getattr(state, name),
                                      np.concatenate([getattr(s, name) for s in singles]))


def test_kinds_and_params(table):
    assert table.params.shape == (6, NPARAM) and table.params.dtype == np.float64
    assert table.kinds.shape == (6, 3) and table.kinds.dtype == np.int64
    assert table.kinds[0, KIND_EOS] == EOS_MIE_GRUNEISEN
    assert table.kinds[0, KIND_STRENGTH] == STRENGTH_JOHNSON_COOK
    assert table.kinds[1, KIND_FAILURE] == FAILURE_JOHNSON_COOK
    assert table.kinds[2, KIND_EOS] == EOS_JWL and table.is_explosive(2)
    assert table.kinds[3, KIND_STRENGTH] == STRENGTH_ELASTIC
    assert not table.has_strength(5) and table.has_failure(1)
    assert table.index("TNT") == 2 and table.names[5] == "air"


def test_initial_state(table):
    state = MaterialState.create(table, [0, 2, 5, 3])
    assert state.mat.dtype == np.int32 and state.S.shape == (4, 3, 3)
    np.testing.assert_array_equal(state.rho, [2703.0, 1630.0, 1.2, 2700.0])
    assert state.e[0] == 0.0 and state.e[1] == pytest.approx(6.0e9 / 1630.0)
    assert np.all(state.burn == 1.0) and np.all(state.T == table[0].T_room)
    assert state.p[0] == 0.0 and state.c[0] == pytest.approx(5240.0, rel=1e-14)
    assert state.p[1] == pytest.approx(8.43e9, rel=5e-3)


def test_wave_speed_and_shear_modulus(table):
    state = MaterialState.create(table, [0, 3, 5])
    c_l = table.wave_speed(state)
    assert c_l[0] == pytest.approx(math.sqrt(5240.0 ** 2 + 4 * 27.6e9 / (3 * 2703.0)))
    E, nu = 70e9, 0.33
    assert c_l[1] == pytest.approx(math.sqrt(E * (1 - nu) / ((1 + nu) * (1 - 2 * nu) * 2700)))
    assert c_l[2] == state.c[2]  # fluid: G = 0
    assert longitudinal_wave_speed(table.params, table.kinds, 0, 2703.0, 5240.0) == c_l[0]
    assert shear_modulus(table.params, 0) == 27.6e9 and shear_modulus(table.params, 5) == 0.0


def test_state_update_uses_table(table):
    state = MaterialState.create(table, [3])
    L = np.zeros((1, 3, 3))
    L[0, 0, 1] = 1e3
    state.update(table, L, 1e-8)
    assert state.S[0, 0, 1] == pytest.approx(table[3].G * 1e-5, rel=1e-9)
