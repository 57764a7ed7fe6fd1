"""Benchmark: one full explicit FE step against one bare DOLFINx internal-force assembly.

For tetrahedra and hexahedra at about 1e4, 1e5 and 1e6 dofs it prints the time of one
full step of ExplicitSolid (numba path: internal force, hourglass control for hexes, kick,
drift, strain rate, constitutive update, scatters), the time of one DOLFINx assembly of
the same form ``inner(sigma, grad(w)) * dx`` with one quadrature point, their ratio, and
cells/s and dofs/s. The last line is one JSON object with every figure.

Run:
    /usr/bin/python3 benchmarks/fe_step.py                 # serial, then 2 ranks
    /usr/bin/python3 benchmarks/fe_step.py --sizes 1e4 1e5 --ranks 1
"""

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
from mpi4py import MPI

import dolfinx
import dolfinx.fem
import dolfinx.mesh
import ufl

from dolfinx_sph import ExplicitSolid, _compat
from dolfinx_sph.materials import elastic_aluminium


def best_time(fn, repeat):
    """Smallest wall time of ``repeat`` calls (max over ranks for each call)."""
    best = np.inf
    for _ in range(repeat):
        MPI.COMM_WORLD.barrier()
        start = time.perf_counter()
        fn()
        elapsed = MPI.COMM_WORLD.allreduce(time.perf_counter() - start, op=MPI.MAX)
        best = min(best, elapsed)
    return best


def measure(cell_name, dofs, repeat):
    comm = MPI.COMM_WORLD
    n = max(2, int(round((dofs / 3) ** (1 / 3))) - 1)
    cell = getattr(dolfinx.mesh.CellType, cell_name)
    mesh = dolfinx.mesh.create_box(comm, [[0, 0, 0], [0.1, 0.1, 0.1]], [n, n, n], cell)
    solid = ExplicitSolid(mesh, elastic_aluminium())
    solid.set_initial_velocity(lambda x: np.stack([1.0 * x[1], -2.0 * x[0], 0.5 * x[2]]))
    dt = 0.5 * solid.stable_time_step()
    solid.step(dt)  # compile and warm up
    step = best_time(lambda: solid.step(dt), repeat)

    sigma = dolfinx.fem.Function(_compat.dg0_space(mesh, (3, 3)))
    sigma.x.array[:] = np.random.default_rng(0).normal(size=sigma.x.array.size)
    w = ufl.TestFunction(solid.V)
    form = dolfinx.fem.form(ufl.inner(sigma, ufl.grad(w))
                            * ufl.dx(metadata={"quadrature_degree": 1}))
    b = np.zeros(3 * solid.num_nodes)

    def assemble():
        b[:] = 0.0
        _compat.assemble_vector_into(b, form)

    assemble()
    bare = best_time(assemble, repeat)
    cells = comm.allreduce(solid.num_cells, op=MPI.SUM)
    ndofs = 3 * comm.allreduce(solid.num_owned_nodes, op=MPI.SUM)
    return {"cell": cell_name, "ranks": comm.size, "cells": cells, "dofs": ndofs,
            "step_s": step, "assembly_s": bare, "step_over_assembly": step / bare,
            "step_cells_per_s": cells / step, "step_dofs_per_s": ndofs / step,
            "assembly_cells_per_s": cells / bare}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=float, nargs="+", default=[1e4, 1e5, 1e6])
    parser.add_argument("--cells", nargs="+", default=["tetrahedron", "hexahedron"])
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2],
                        help="rank counts to run (more than one relaunches under mpirun)")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    results = []
    if comm.size == 1 and args.ranks != [1]:
        for ranks in args.ranks:
            cmd = [sys.executable, os.path.abspath(__file__), "--ranks", "1",
                   "--repeat", str(args.repeat), "--sizes", *map(str, args.sizes),
                   "--cells", *args.cells]
            if ranks > 1:
                cmd = ["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", str(ranks)] + cmd
            # A child mpirun must not inherit this (singleton) MPI process's launcher state.
            env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_"))}
            run = subprocess.run(cmd, capture_output=True, text=True, env=env)
            if run.returncode:
                sys.exit(f"fe_step: the {ranks}-rank run failed:\n"
                         f"{(run.stdout + run.stderr)[-3000:]}")
            lines = run.stdout.strip().splitlines()
            print("\n".join(lines[:-1]))
            results += json.loads(lines[-1])["results"]
    else:
        for cell in args.cells:
            for size in args.sizes:
                r = measure(cell, size, args.repeat)
                results.append(r)
                if comm.rank == 0:
                    print(f"{r['cell']:12s} ranks={r['ranks']} cells={r['cells']:8d} "
                          f"dofs={r['dofs']:8d}  step {r['step_s'] * 1e3:9.3f} ms  "
                          f"assembly {r['assembly_s'] * 1e3:9.3f} ms  "
                          f"ratio {r['step_over_assembly']:5.2f}  "
                          f"step {r['step_cells_per_s']:.3e} cells/s "
                          f"{r['step_dofs_per_s']:.3e} dofs/s  "
                          f"assembly {r['assembly_cells_per_s']:.3e} cells/s", flush=True)
    if comm.rank == 0:
        print(json.dumps({"benchmark": "fe_step", "dolfinx": dolfinx.__version__,
                          "results": results}))


if __name__ == "__main__":
    main()
