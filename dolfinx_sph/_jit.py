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
"""

import types

from numba import njit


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
        dispatcher = njit(cache=True, **options)(fn)
        if hasattr(dispatcher, "_set_uuid"):
            dispatcher._set_uuid(f"{fn.__module__}.{fn.__qualname__}")
        return dispatcher
    return build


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
