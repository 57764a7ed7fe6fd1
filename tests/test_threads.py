"""numba threads under MPI: the node's cores are shared, never oversubscribed."""

import os

import numba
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
