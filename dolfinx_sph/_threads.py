"""numba threads per MPI rank: the node's cores shared among the ranks on it.

numba's parallel kernels start one thread per core in every process. Under mpirun with
several ranks per node that oversubscribes the cores, and the OpenMP threads then spin on
each other's barriers (a run became 7 times slower on a 2-core machine with 2 ranks). On
import under MPI, each rank therefore takes cores // ranks-on-this-node threads, unless the
user chose a count (``NUMBA_NUM_THREADS`` in the environment).
"""

import logging
import os

logger = logging.getLogger(__name__)

# numba's OpenMP threads spin at their barriers by default. On a machine that other jobs
# share, a spinning thread takes the core from the one it waits for: the quick 2-D
# plain-hybrid ball impact took 71 s with spinning and 8.6 s with sleeping threads, on
# this 2-core machine with one other job. Set before numba loads its threading layer (at
# the first parallel kernel); a value the user set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def threads_per_rank(cores, ranks_on_node):
    """numba threads for each of ``ranks_on_node`` ranks sharing ``cores`` cores (>= 1)."""
    return max(1, int(cores) // max(1, int(ranks_on_node)))


def share_cores(comm):
    """Set numba's thread count for this rank (no-op serially or when the user set it).

    Returns:
        The thread count in effect.
    """
    import numba

    if comm.size == 1 or "NUMBA_NUM_THREADS" in os.environ:
        return numba.get_num_threads()
    from mpi4py import MPI

    node = comm.Split_type(MPI.COMM_TYPE_SHARED)
    ranks_on_node = node.size
    node.Free()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    # the affinity mask of one rank can be a single core when mpirun binds: then the node's
    # cores are unknown here and numba's own count (the machine's cores) is the bound
    threads = min(numba.config.NUMBA_NUM_THREADS,
                  threads_per_rank(max(cores, numba.config.NUMBA_NUM_THREADS), ranks_on_node))
    numba.set_num_threads(threads)
    if comm.rank == 0:
        logger.info("%d ranks per node: %d numba threads each", ranks_on_node, threads)
    return threads

