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

#: Spins of a waiting OpenMP thread before it sleeps (libgomp's GOMP_SPINCOUNT; libgomp
#: estimates 100 000 spins a millisecond, so about 0.1 ms): long enough to span the gaps
#: between a step's parallel regions, short enough to give a shared core back soon.
SPIN_COUNT = 10_000


def wait_policy(environ):
    """Set libgomp's waiting in ``environ`` unless the user set it (returns the dict).

    numba's OpenMP threads spin about 3 ms at a barrier by default. When other jobs share
    the machine, a spinning thread takes the core from the one it waits for: the quick
    2-D plain-hybrid ball impact took 71 s spinning and 8.6 s with sleeping threads, on
    this 2-core machine with one other job. A thread that sleeps at once pays a wake-up
    at every parallel region, which on this VM cost the rings' two-thread step almost
    all of its gain (medians 9.5-10.7 ms against 10.5-11.2 on one thread). With a short
    spin (:data:`SPIN_COUNT`, then sleep) it is 5.9-6.1 ms; with one other CPU-bound job
    16 ms against 11 with sleeping threads. On a shared machine set
    ``OMP_WAIT_POLICY=PASSIVE`` (sleep at once); a user's ``OMP_WAIT_POLICY`` or
    ``GOMP_SPINCOUNT`` is kept as it is.
    """
    if "OMP_WAIT_POLICY" not in environ and "GOMP_SPINCOUNT" not in environ:
        environ["OMP_WAIT_POLICY"] = "PASSIVE"  # after the spin: sleep
        environ["GOMP_SPINCOUNT"] = str(SPIN_COUNT)
    return environ


def threads_spin(environ):
    """True when libgomp's threads, as ``environ`` sets them, spin a while at a barrier
    before they sleep (unless ``OMP_WAIT_POLICY=PASSIVE`` without a ``GOMP_SPINCOUNT``
    above 0): a parallel region soon after another then starts in microseconds."""
    if environ.get("OMP_WAIT_POLICY", "").strip().upper() != "PASSIVE":
        return True
    try:
        return int(environ.get("GOMP_SPINCOUNT", "0")) > 0
    except ValueError:  # libgomp's suffixed or "infinite" forms: spinning
        return True


# before numba loads its threading layer (at the first parallel kernel)
wait_policy(os.environ)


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

