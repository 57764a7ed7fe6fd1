"""numba threads under MPI: the node's cores are shared, never oversubscribed."""

import os

import numba
from mpi4py import MPI

from dolfinx_sph._threads import SPIN_COUNT, share_cores, threads_per_rank, wait_policy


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
