"""The specialised numba builds, compiled in separate processes, load back apart.

numba issue 10486: two builds of one closure compiled in two processes as the first of
their kind got one symbol, and a third process loading both from the disk cache ran the
first one's code for the second (the tetrahedron's FE force came out wrong, or divided by
zero, after the triangle's, in a test run). Here each build is compiled in a fresh process
of its own, into an empty cache, then both are loaded in one process and checked.
"""

import itertools
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from mpi4py import MPI

pytestmark = pytest.mark.skipif(MPI.COMM_WORLD.size > 1,
                                reason="starts its own serial processes")

#: The FE cells (vertex coordinates), their stress and pressure.
CELLS = {"triangle": [[0.0, 0.0], [2.0, 0.0], [0.0, 3.0]],
         "tetrahedron": [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 5.0]]}
STRESS = [[1.0, 0.2, 0.1], [0.2, -0.5, 0.3], [0.1, 0.3, 0.4]]
PRESSURE = 0.25

#: Prints, per build named on the command line, its figures and whether they came from
#: the disk cache (a cache hit and no compilation).
CHILD = f"""
import json, sys
import numpy as np
from dolfinx_sph.fe.kernels import cell_kernels
CELLS, STRESS, PRESSURE = {CELLS!r}, {STRESS!r}, {PRESSURE!r}
""" + """
out = {}
for name in sys.argv[1:]:
    x = np.array(CELLS[name])
    f = np.zeros_like(x)
    build = cell_kernels(name).internal_force
    build(x, np.zeros_like(x), np.arange(len(x))[None, :], np.array([STRESS]),
          np.array([PRESSURE]), np.zeros(0), np.zeros((0, 0, x.shape[1])), f,
          np.zeros_like(x))
    hits = sum(build.stats.cache_hits.values())
    misses = sum(build.stats.cache_misses.values())
    out[name] = {"figures": f.tolist(), "from_cache": hits > 0 and misses == 0}
print(json.dumps(out))
"""


#: Runs the 1-D half force pass once and prints whether it came from the disk cache.
CHILD_HALF_PASS = """
import json
import numpy as np
from dolfinx_sph.sph import half_pairs
from dolfinx_sph.sph.neighbours import neighbour_pairs, upper_pairs
n = 20
x = np.linspace(0.0, 0.019, n)[:, None]
h = np.full(n, 0.0013)
off, ind = upper_pairs(*neighbour_pairs(x, h, n_query=n, skin=0.0), n)
ones = np.ones(n)
P = np.zeros((n, 1))
buffers = half_pairs.ScatterBuffers.for_pass(None, off, ind, n, 1, False, False, False)
record = half_pairs.PairRecord(ind.shape[0], n, True, n)
half_pairs.force_pass(0, 1, n, off, ind, x, np.zeros((n, 1)), ones, 1000.0 * ones, h, ones,
                      P, P, ones, ones, 1.0, 2.0, False, 0, 1.0, 0.0, 0.0, np.zeros((n, 1)),
                      np.zeros(n), np.zeros((n, 1)), buffers=buffers, record=record)
build = half_pairs.force_kernel(0, 1, True, 0, False, False)
hits = sum(build.stats.cache_hits.values())
misses = sum(build.stats.cache_misses.values())
print(json.dumps({"from_cache": hits > 0 and misses == 0}))
"""


def _run(names, cache_dir, child=CHILD):
    """The child's output for ``names`` in a fresh serial process using ``cache_dir``."""
    import dolfinx_sph
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_"))}
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    # the package as this process imports it (pytest may have put the checkout on sys.path)
    package_root = os.path.dirname(os.path.dirname(os.path.abspath(dolfinx_sph.__file__)))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [package_root, env.get("PYTHONPATH")]))
    done = subprocess.run([sys.executable, "-c", child, *names], env=env, cwd=cache_dir,
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def _expected(name):
    """The FE cell's nodal forces of a constant stress, V (S - p I) grad N_a."""
    x = np.array(CELLS[name])
    d = x.shape[1]
    edges = (x[1:] - x[0]).T
    grads = np.vstack([-np.ones(d), np.eye(d)]) @ np.linalg.inv(edges)
    volume = abs(np.linalg.det(edges)) / (2.0 if d == 2 else 6.0)
    return volume * grads @ (np.array(STRESS)[:d, :d] - PRESSURE * np.eye(d)).T


def test_fe_cells_compiled_apart_load_back_apart(tmp_path):
    """The triangle's and the tetrahedron's kernels compiled each in a process of its own,
    then both loaded from the cache in one process, in both orders: the forces of a
    constant stress are V (S - p I) grad N_a to round-off. Without the builds' own names
    the tetrahedron's came out wrong after the triangle's."""
    builds = ("triangle", "tetrahedron")
    for name in builds:
        assert not _run([name], tmp_path)[name]["from_cache"]
    for order in (builds, builds[::-1]):
        loaded = _run(list(order), tmp_path)
        for name in builds:
            assert loaded[name]["from_cache"], f"{name} was compiled again, not loaded"
            want = _expected(name)
            assert np.allclose(loaded[name]["figures"], want, rtol=1e-12,
                               atol=1e-12 * np.abs(want).max()), name


def test_half_passes_load_from_the_cache_in_a_new_process(tmp_path):
    """numba keys a closure's cache entry on its pickled cells. The half passes hold
    ``stack_rows``' dispatcher, and while it (and the intrinsic it calls) pickled with a
    uuid drawn per process, every process compiled the passes again."""
    assert not _run([], tmp_path, child=CHILD_HALF_PASS)["from_cache"]
    assert _run([], tmp_path, child=CHILD_HALF_PASS)["from_cache"], "compiled again"


def _symbol_name(dispatcher):
    """The part of a build's symbol that does not depend on the process: module.qualname."""
    return f"{dispatcher.py_func.__module__}.{dispatcher.py_func.__qualname__}"


def test_every_specialised_build_has_a_name_of_its_own():
    """The names (so the symbols and the cache files) of the FE cell kernels and of the SPH
    passes differ between the constants they are built for."""
    from dolfinx_sph.fe.kernels import cell_kernels
    from dolfinx_sph.sph import equations, half_pairs
    from dolfinx_sph.sph.kernels import KERNEL_NAMES

    names = []
    for cell in ("triangle", "quadrilateral", "tetrahedron", "hexahedron"):
        names += [_symbol_name(k) for k in vars(cell_kernels(cell)).values()]
    for kind in KERNEL_NAMES.values():
        for dim in (1, 2, 3):
            names += [_symbol_name(k) for k in equations.specialised(kind, dim)]
            # every set of terms of the half passes (the artificial stress: off, n = 2, 4)
            for v, n, c, x in itertools.product((False, True), (0, 2, 4), (False, True),
                                                (False, True)):
                names.append(_symbol_name(half_pairs.force_kernel(kind, dim, v, n, c, x)))
            for w, L, v, n, vr, r in itertools.product((False, True), (False, True),
                                                       (False, True), (0, 2, 4),
                                                       (False, True), (False, True)):
                names.append(_symbol_name(half_pairs.material_kernel(kind, dim, w, L, v, n,
                                                                     vr, r)))
    assert len(set(names)) == len(names)
