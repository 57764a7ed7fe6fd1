"""numba builds that its disk cache and its linker must tell apart.

numba names a compiled function after its module, its qualified name, its argument types
and a counter of the process that compiled it. The builds of one closure for other
constants (a cell type; an SPH kernel and a dimension) share all but the counter, and two
processes that compiled as many functions before them give them one symbol. A process that
loads both from the disk cache then links that symbol to the body it loaded first (numba
issue 10486): the tetrahedron's internal force ran the triangle's code, after a test file
had cached them in separate processes, and divided by zero. Each build is therefore named
after its constants, and so is each of the two builds of a function with and without
threads, whose cache files would otherwise be one (numba issue 6845).

It also holds the pieces that let LLVM vectorise a pair loop (:func:`stack_rows`), the
atomic counter by which threads take a loop's chunks in turn (:func:`claim`,
:func:`chunks_for`), the size below which a memory-bound loop runs on one thread
(:func:`runs_serial`) and a store past the caches (:func:`stream_store`).
"""

import functools
import os
import types

import numba
from numba import carray, njit
from numba import types as nbtypes
from numba.core import cgutils
from numba.extending import intrinsic

from ._threads import threads_spin

#: numba options of a pair loop that LLVM may vectorise: sums reassociated (its
#: reductions), products fused, and divisions that do not test for zero (a test is a
#: branch to an exception, which stops the vectoriser).
VECTOR_LOOP = dict(fastmath={"reassoc", "contract", "nsz"}, error_model="numpy")


def _fixed_uuid(dispatcher, name):
    """Give ``dispatcher`` (or an intrinsic) the uuid ``name``, the same in every process:
    numba pickles it with its uuid into the cache key of a closure that holds it."""
    if hasattr(dispatcher, "_set_uuid"):
        dispatcher._set_uuid(name)
    return dispatcher


@intrinsic
def _stack_doubles(typingctx, size):
    """A pointer to ``size`` (a literal) float64 on the stack of the calling function."""
    if not isinstance(size, nbtypes.IntegerLiteral):
        return None
    count = size.literal_value

    def codegen(context, builder, signature, args):
        return cgutils.alloca_once(builder, context.get_value_type(nbtypes.float64),
                                   size=count)
    return nbtypes.CPointer(nbtypes.float64)(size), codegen


_fixed_uuid(_stack_doubles, f"{__name__}._stack_doubles")


def _item_pointer(context, builder, signature, args):
    """In an intrinsic's codegen: the pointer to ``array[index]``, its first two
    arguments."""
    array_type = signature.args[0]
    array = context.make_array(array_type)(context, builder, args[0])
    where = context.cast(builder, args[1], signature.args[1], nbtypes.intp)
    return cgutils.get_item_pointer(context, builder, array_type, array, [where])


@intrinsic
def claim(typingctx, counter, index):
    """Add one to ``counter[index]`` (int64) atomically and return the value before it.

    Threads that take the items of a loop with it (one ``prange`` iteration per thread,
    each claiming items until they run out) share the items at the pace of each thread:
    a thread slowed by other work on its core takes fewer, where a static schedule makes
    every thread wait for the slowest.
    """
    if not (isinstance(counter, nbtypes.Array) and counter.dtype == nbtypes.int64
            and isinstance(index, nbtypes.Integer)):
        return None

    def codegen(context, builder, signature, args):
        pointer = _item_pointer(context, builder, signature, args)
        one = context.get_constant(nbtypes.int64, 1)
        return builder.atomic_rmw("add", pointer, one, "monotonic")
    return nbtypes.int64(counter, index), codegen


_fixed_uuid(claim, f"{__name__}.claim")


@intrinsic
def stream_store(typingctx, array, index, value):
    """``array[index] = value`` as a non-temporal store: the line goes to memory without
    being read first or kept in the caches.

    For data written once and read only after the caches have turned over (the pair
    record of the 1e6 block, 530 MB a step), which would otherwise evict the particles'
    rows that the same pass reads again a cell layer later. The stores are weakly
    ordered: :func:`store_fence` before other threads read them.
    """
    if not (isinstance(array, nbtypes.Array) and isinstance(index, nbtypes.Integer)):
        return None

    def codegen(context, builder, signature, args):
        pointer = _item_pointer(context, builder, signature, args)
        item = context.cast(builder, args[2], signature.args[2], signature.args[0].dtype)
        store = builder.store(item, pointer)
        store.set_metadata("nontemporal", builder.module.add_metadata(
            [context.get_constant(nbtypes.int32, 1)]))
        return context.get_dummy_value()
    return nbtypes.void(array, index, value), codegen


_fixed_uuid(stream_store, f"{__name__}.stream_store")


@intrinsic
def store_fence(typingctx):
    """A full memory fence: this thread's :func:`stream_store` stores are visible to all
    threads after it (x86 orders them by a fence, not by its usual store order)."""
    def codegen(context, builder, signature, args):
        builder.fence("seq_cst")
        return context.get_dummy_value()
    return nbtypes.void(), codegen


_fixed_uuid(store_fence, f"{__name__}.store_fence")


def specialisation(tag, **options):
    """Decorator: ``njit(cache=True, **options)`` of a closure built for the constants ``tag``.

    The function is renamed ``<qualname>_<tag>`` so that its symbol, its cache files and
    its dispatcher's uuid belong to this build alone. The uuid is fixed because numba keys
    a closure's cache on its pickled closure variables and a dispatcher pickles with its
    uuid, drawn per process: a closure calling other builds would recompile in every process.

    Args:
        tag: What the closure's constants are, as an identifier ("tetrahedron",
            "cubic_spline_3d").
        options: Further ``numba.njit`` options (``parallel``, ``fastmath``).
    """
    def build(fn):
        fn.__qualname__ = f"{fn.__qualname__}_{tag}"
        return _fixed_uuid(njit(cache=True, **options)(fn), f"{fn.__module__}.{fn.__qualname__}")
    return build


#: Chunks of a parallel loop per thread when there are several: the threads claim them in
#: turn (:func:`claim`), so a thread slowed by other work on its core does fewer. On this
#: 2-core VM one of two busy cores ran 1.5-1.6x slower than the other for minutes at a
#: time (a throw-away FMA loop), which a chunk per thread turns into the whole loop's time.
CHUNKS_PER_THREAD = 4


def chunks_for(threads):
    """Chunks of a claimed loop for ``threads`` threads: one for one thread, else
    :data:`CHUNKS_PER_THREAD` each."""
    return 1 if threads <= 1 else CHUNKS_PER_THREAD * threads


@njit(inline="always")
def chunk_range(chunk, n, n_chunks):
    """(start, stop) of chunk ``chunk`` of ``n_chunks`` about equal parts of range(n)."""
    return chunk * n // n_chunks, (chunk + 1) * n // n_chunks


#: Below this many values (points x components) a memory-bound loop over points runs on
#: one thread, while numba's threads spin between parallel regions (the default,
#: :mod:`._threads`): the rings' kick-drift, 2 values a point, took 7.0 / 8.1 us on two
#: threads / one at 1 000 points, 10.0 / 14.3 at 2 000, 58 / 62 at 17 594 (medians, a
#: parallel region just before, 2026-12-25).
SERIAL_VALUES_SPINNING = 2_000

#: The same while the threads sleep at once (``OMP_WAIT_POLICY=PASSIVE`` chosen by the
#: user): a wake-up costs 50-100 us on the 2-core VM of docs/sph.md, the time such a loop
#: takes for about 1e5 values. The kick-drift of the rings' 17 600 particles took 116 us
#: on two threads and 54-59 us on one, of 60 000 3-D particles 293-299 against 269-272 us,
#: of 200 000 3-D particles 844-872 against 1024-1352 us.
SERIAL_VALUES_SLEEPING = 150_000


def runs_serial(n_points, width):
    """True when a memory-bound loop over n_points points of width values each is faster
    on one thread (:data:`SERIAL_VALUES_SPINNING`, or :data:`SERIAL_VALUES_SLEEPING` where
    the threads sleep at once)."""
    limit = SERIAL_VALUES_SPINNING if threads_spin(os.environ) else SERIAL_VALUES_SLEEPING
    return n_points * width < limit


def run_claimed(builds, n_points, width, *args):
    """Call a claimed-chunk loop ``form(threads, n_chunks, *args)`` through its two builds
    (``builds``: :func:`parallel_and_serial`'s pair): on one thread in one chunk below
    :func:`runs_serial`'s size, else on numba's threads in :func:`chunks_for` chunks."""
    threaded, serial = builds
    if runs_serial(n_points, width):
        return serial(1, 1, *args)
    threads = numba.get_num_threads()
    return threaded(threads, chunks_for(threads), *args)


def parallel_and_serial(func):
    """Two cached numba builds of ``func``: (parallel=True, one thread).

    The serial build is a copy of ``func``, built by :func:`specialisation` as
    ``<qualname>_serial`` (see the module's docstring).
    """
    serial = types.FunctionType(func.__code__, func.__globals__, func.__name__ + "_serial",
                                func.__defaults__, func.__closure__)
    serial.__qualname__ = func.__qualname__
    serial.__doc__ = func.__doc__
    return njit(parallel=True, cache=True)(func), specialisation("serial")(serial)


@functools.lru_cache(maxsize=None)
def stack_rows(rows, columns):
    """An njit function returning a (rows, columns) float64 array on its caller's stack.

    A pair loop that stores its per-pair results into such an array can be vectorised:
    LLVM cannot tell two argument arrays apart (numba marks none ``noalias``), so a store
    into one beside loads from another indexed by the neighbour list keeps the loop
    scalar, while a stack array is known to be apart from every argument. The array lives
    as long as the calling function's frame (one per thread of a parallel loop); its
    entries start undefined.

    One dispatcher per shape, with a fixed uuid: a caller's cache key pickles it (numba
    keys a closure on its cells), and with a uuid drawn per process (its own, and the
    intrinsic's that it calls) each process missed the cache and compiled the half
    passes again, 5 s each.

    Args:
        rows, columns: the array's shape (compile-time constants of the caller).
    """
    size = rows * columns

    @njit(inline="always")
    def scratch():
        return carray(_stack_doubles(size), (rows, columns))
    return _fixed_uuid(scratch, f"{__name__}.stack_rows_{rows}x{columns}")
