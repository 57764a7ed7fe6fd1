"""numba threads under MPI: the node's cores are shared, never oversubscribed."""

import os
import platform

import numba
import numpy as np
from mpi4py import MPI

from dolfinx_sph import _jit
from dolfinx_sph._threads import (SPIN_COUNT, share_cores, threads_per_rank, threads_spin,
                                  wait_policy)


def test_threads_per_rank_divides_the_cores():
    assert threads_per_rank(16, 4) == 4
    assert threads_per_rank(2, 2) == 1
    assert threads_per_rank(2, 3) == 1      # oversubscribed ranks still get one thread
    assert threads_per_rank(8, 1) == 8


def test_ranks_on_a_node_do_not_oversubscribe_it():
    comm = MPI.COMM_WORLD
    threads = share_cores(comm)
    assert threads == numba.get_num_threads()
    if "NUMBA_NUM_THREADS" in os.environ:
        return
    node = comm.Split_type(MPI.COMM_TYPE_SHARED)
    total = node.allreduce(threads, op=MPI.SUM)
    if node.size > 1:
        assert total <= max(numba.config.NUMBA_NUM_THREADS, node.size)
    node.Free()


def test_idle_threads_spin_briefly_then_sleep_unless_the_user_chose():
    assert wait_policy({}) == {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": str(SPIN_COUNT)}
    assert wait_policy({"OMP_WAIT_POLICY": "ACTIVE"}) == {"OMP_WAIT_POLICY": "ACTIVE"}
    assert wait_policy({"GOMP_SPINCOUNT": "0"}) == {"GOMP_SPINCOUNT": "0"}
    # set in this process before numba's threading layer loaded
    assert "GOMP_SPINCOUNT" in os.environ or "OMP_WAIT_POLICY" in os.environ


def test_small_loops_run_on_one_thread_by_the_wait_policy(monkeypatch):
    """libgomp's threads spin unless OMP_WAIT_POLICY=PASSIVE comes without a positive
    GOMP_SPINCOUNT; a loop of 10 000 values runs threaded while they spin, on one thread
    while they would sleep at once (a wake-up costs more than the loop)."""
    assert threads_spin({})  # libgomp's default: 300 000 spins
    assert threads_spin({"OMP_WAIT_POLICY": "ACTIVE"})
    assert threads_spin(wait_policy({}))  # this package's default: a brief spin
    assert threads_spin({"OMP_WAIT_POLICY": "passive", "GOMP_SPINCOUNT": "10k"})
    assert not threads_spin({"OMP_WAIT_POLICY": "PASSIVE"})
    assert not threads_spin({"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0"})
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    monkeypatch.setenv("GOMP_SPINCOUNT", "10000")
    assert not _jit.runs_serial(5_000, 2) and _jit.runs_serial(500, 2)
    monkeypatch.delenv("GOMP_SPINCOUNT")
    assert _jit.runs_serial(5_000, 2) and not _jit.runs_serial(100_000, 2)


@numba.njit(parallel=True)
def _stream_then_read(values, floats, ints, n_chunks):
    """Each chunk streams its part of values into floats and ints, and after the fence
    each chunk reads back the part that another one wrote."""
    n = values.shape[0]
    claimed = np.zeros(2, dtype=np.int64)
    for _thread in numba.prange(min(numba.get_num_threads(), n_chunks)):
        while True:
            t = _jit.claim(claimed, 0)
            if t >= n_chunks:
                break
            start, stop = _jit.chunk_range(t, n, n_chunks)
            for i in range(start, stop):
                _jit.stream_store(floats, i, values[i])
                _jit.stream_store(ints, i, np.int32(i))
        _jit.store_fence()
    sums = np.zeros(n_chunks)
    for _thread in numba.prange(min(numba.get_num_threads(), n_chunks)):
        while True:
            t = _jit.claim(claimed, 1)
            if t >= n_chunks:
                break
            start, stop = _jit.chunk_range(n_chunks - 1 - t, n, n_chunks)
            for i in range(start, stop):
                sums[t] += floats[i] * ints[i]
    return sums


def test_streamed_stores_write_what_a_store_writes_and_bypass_the_caches():
    """The pair record's stores (:func:`dolfinx_sph._jit.stream_store`) hold every value
    exactly, for the other threads too after :func:`~dolfinx_sph._jit.store_fence`, and
    compile to non-temporal stores on x86-64 (the metadata is what makes them faster)."""
    values = np.random.default_rng(3).standard_normal(100_003)
    floats = np.zeros_like(values)
    ints = np.zeros(values.shape[0], dtype=np.int32)
    sums = _stream_then_read(values, floats, ints, 8)
    np.testing.assert_array_equal(floats, values)
    np.testing.assert_array_equal(ints, np.arange(values.shape[0], dtype=np.int32))
    expected = values * np.arange(values.shape[0])
    bounds = [_jit.chunk_range(7 - t, values.shape[0], 8) for t in range(8)]
    np.testing.assert_allclose(sums, [expected[a:b].sum() for a, b in bounds], rtol=1e-12)
    if platform.machine() in ("x86_64", "AMD64"):
        assembly = "".join(_stream_then_read.inspect_asm().values())
        assert "movnt" in assembly
