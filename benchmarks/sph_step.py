"""Benchmark of the SPH step (not a test): rubber rings 2-D and 3-D elastic blocks.

Prints particle-steps/s, ns per pair interaction and the split between neighbour search
and the rate passes for 1 and 2 threads, and the rate with the neighbour search amortised
in (one rebuild per the steps the particles' drift allows: the blocks are compressed at
an impact's rate, IMPACT_SPEED); the last line is one JSON object. The timed blocks run
in rounds, each a block of every case at every thread count, and each reports its
fastest block; the two-thread speed-up and the cost per particle-step of the largest
block over the 1e4 block are printed from the fastest blocks and as the median over the
rounds of the ratio within a round (the blocks of one round seconds apart: the speed
of a shared VM drifts over minutes). Beside each block, an ideal parallel loop (independent
arithmetic, no memory traffic) measures the two-thread speed-up the cores give at that
moment; the cases' speed-ups are also printed over it. Under mpirun it
measures the distributed solver instead (one thread per rank, wall time of the slowest
rank, ghost traffic and migration included).

    /usr/bin/python3 benchmarks/sph_step.py [--large] [--steps N] [--repeats R]
    /usr/bin/python3 benchmarks/sph_step.py --cases block1e4 block1e5 --threads 1
    mpirun -n 2 /usr/bin/python3 benchmarks/sph_step.py [--large] [--steps N] [--repeats R]
"""

import argparse
import json
import logging
import math
import time

import numba
import numpy as np

from mpi4py import MPI

from dolfinx_sph._jit import chunk_range, chunks_for, claim
from dolfinx_sph.parallel.sph_step import DistributedSPH
from dolfinx_sph.sph import SPHSolver, box
from dolfinx_sph.sph.problems import elastic_table, rubber_rings

logger = logging.getLogger("sph_step")


def _rings():
    setup = rubber_rings(dx=5.0e-4, eta=1.5)
    return setup.particles, setup.table, setup.options


#: Speed of the blocks' top face towards their bottom one, m/s: an impact's range of
#: particle velocities, which ages the neighbour list as an impact does.
IMPACT_SPEED = 100.0


def _block(n):
    side = round(n ** (1.0 / 3.0))
    dx = 1.0e-3
    ps = box([0.0] * 3, [side * dx] * 3, dx, 2700.0, eta=1.2)
    rng = np.random.default_rng(0)
    ps.v[:] = 1.0 * rng.standard_normal(ps.v.shape)
    ps.v[:, 2] -= IMPACT_SPEED * ps.x[:, 2] / (side * dx)  # a uniform compression
    return ps, elastic_table(2700.0, 68.6e9, 26.3e9), dict(alpha=1.0, beta=2.0)


#: The cases by name, each a function returning (particles, material table, options).
CASES = {"rings": _rings, "block1e4": lambda: _block(10**4),
         "block1e5": lambda: _block(10**5), "block1e6": lambda: _block(10**6)}


#: Steps before the timed blocks: numba compiles in the first, and the half list's skin
#: follows the drift measured over the first filters (neighbours.STEPS_PER_FILTER), as in
#: a run of many steps.
WARM_UP = 30

#: Neighbour-list builds timed on their own per case; the fastest is reported.
BUILDS = 5


#: Items and arithmetic steps of the ideal parallel loop (:func:`_ideal_loop`): about 10 ms
#: on one thread of the 2-core VM, and its data (0.8 MB) in the caches.
IDEAL_ITEMS = 100_000
IDEAL_CHAIN = 64


@numba.njit(parallel=True, cache=True)
def _ideal_loop(threads, n_chunks, x, out):
    """Independent arithmetic on each item, in claimed chunks: no shared data, no memory
    traffic past the caches, so its two-thread speed-up is what the cores give now."""
    n = x.shape[0]
    claimed = np.zeros(1, dtype=np.int64)
    for _thread in numba.prange(min(threads, n_chunks)):
        while True:
            chunk = claim(claimed, 0)
            if chunk >= n_chunks:
                break
            start, stop = chunk_range(chunk, n, n_chunks)
            for i in range(start, stop):
                a = x[i]
                total = 0.0
                for _ in range(IDEAL_CHAIN):
                    a = a * 0.999 + 0.001
                    total += a * a
                out[i] = total


def _time_ideal(threads, x, out):
    """Seconds of one :func:`_ideal_loop` on `threads` threads (numba's count set)."""
    t0 = time.perf_counter()
    _ideal_loop(threads, chunks_for(threads), x, out)
    return time.perf_counter() - t0


def _time_block(solver, dt, steps):
    """Time one block of `steps` steps: (wall s, CPU s, the solver's stage timings, list
    rebuilds in it)."""
    for key in solver.timings:
        solver.timings[key] = 0.0
    builds0 = solver.neighbours.n_builds
    t0 = time.perf_counter()
    c0 = time.process_time()
    for _ in range(steps):
        solver.step(dt)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return wall, cpu, dict(solver.timings), solver.neighbours.n_builds - builds0


def _search_cost(solver):
    """Seconds a step of the list's upkeep costs at the particles' drift, and its parts.

    A rebuild on its own (the best of BUILDS: the cell sort and the lists) and a filter
    of the half list, and how often they come at the particles' drift (linear over a few
    steps): the half list is filtered each time the drift has used up its skin, and the
    full list rebuilt instead when it has less than one more half skin left, so after
    floor(skin / half_skin) half skins with one filter fewer in between.
    """
    rebuild = refilter = np.inf
    nb = solver.neighbours
    for _ in range(BUILDS):
        t1 = time.perf_counter()
        solver.rebuild_neighbours()
        rebuild = min(rebuild, time.perf_counter() - t1)
    for _ in range(BUILDS):
        t1 = time.perf_counter()
        nb.filter_half(solver.ps.x, solver.ps.h)
        refilter = min(refilter, time.perf_counter() - t1)
    drift_steps = 3
    dt = solver.stable_dt()
    for _ in range(drift_steps):
        solver.step(dt)
    per_step = nb.drift(solver.ps.x, solver.ps.h) / drift_steps
    halves = math.floor(nb.skin / nb.half_skin)
    steps_per_rebuild = halves * nb.half_skin / per_step
    filters_per_rebuild = halves - 1
    per_step_cost = (rebuild + filters_per_rebuild * refilter) / steps_per_rebuild
    return per_step_cost, rebuild, refilter, steps_per_rebuild, filters_per_rebuild


def _amortised_step(block, steps, search_per_step):
    """Seconds a step of a timed block costs with its own search replaced by the upkeep
    at the particles' drift (a block may hold a rebuild or not)."""
    wall, _, timings, _ = block
    return (wall - timings["search"]) / steps + search_per_step


def measure(cases, threads, steps, repeats):
    """Time `repeats` rounds of blocks of `steps` steps after a warm-up: each round runs
    a block of every case at every thread count in turn, so that the thread counts and
    the cases are compared within seconds of each other (this VM's speed drifts over
    minutes; the other load only ever slows a block down). Each (case, threads) reports
    its fastest block; returns the list of figure dicts and, per (case, threads), the
    amortised seconds a step of each round."""
    runs = []
    for name, make in cases:
        numba.set_num_threads(max(threads))
        ps, table, options = make()
        solver = SPHSolver(ps, table, **options)
        dt = solver.stable_dt()
        for _ in range(WARM_UP):
            solver.step(dt)
        runs.append((name, solver, dt, {count: [] for count in threads}))
    x = np.random.default_rng(0).random(IDEAL_ITEMS)
    out = np.empty_like(x)
    _ideal_loop(max(threads), chunks_for(max(threads)), x, out)  # compile
    ideal = {count: [] for count in threads}
    for _ in range(repeats):
        for _, solver, dt, blocks in runs:
            for count in threads:
                numba.set_num_threads(count)
                blocks[count].append(_time_block(solver, dt, steps))
                ideal[count].append(min(_time_ideal(count, x, out) for _ in range(5)))
    results, rounds = [], {}
    for name, solver, _, blocks in runs:
        for count in threads:
            numba.set_num_threads(count)
            upkeep = _search_cost(solver)
            rounds[name, count] = [_amortised_step(b, steps, upkeep[0]) for b in blocks[count]]
            best = min(blocks[count], key=lambda b: b[0])
            results.append(_figures(name, solver, count, steps, best, upkeep))
    for count in threads:
        rounds["ideal", count] = ideal[count]
    return results, rounds


def _figures(name, solver, threads, steps, best, upkeep):
    """The printed figures of one (case, threads) from its fastest block."""
    wall, cpu, timings, rebuilds = best
    per_step_cost, rebuild, refilter, steps_per_rebuild, filters_per_rebuild = upkeep
    amortised = _amortised_step(best, steps, per_step_cost)
    n = solver.ps.n_owned
    listed = int(solver.neighbours.offsets[-1])  # neighbours in the list (with skin)
    pairs = int(solver.neighbours.half_offsets[-1])  # pairs, each once, that the passes run
    passes = timings["forces"] + timings["kinematics"]
    out = {
        "case": name, "threads": threads, "particles": n, "steps": steps,
        "neighbours_per_particle": listed / n,
        "pass_pairs_per_particle": pairs / n,
        "half_skin_over_skin": solver.neighbours.half_skin / solver.neighbours.skin,
        "particle_steps_per_s": n * steps / wall,
        "particle_steps_per_cpu_s": n * steps / cpu,
        "ns_per_pair": 1e9 * passes / (2.0 * pairs * steps),
        "search_fraction": timings["search"] / wall,
        "passes_fraction": passes / wall,
        "material_fraction": timings["material"] / wall,
        "rebuilds": rebuilds,
        "rebuild_ms": 1e3 * rebuild,
        "rebuild_in_steps": rebuild / (wall / steps),
        "steps_per_rebuild": steps_per_rebuild,
        "filter_ms": 1e3 * refilter,
        "filters_per_rebuild": filters_per_rebuild,
        "particle_steps_per_s_amortised": n / amortised,
        # ns per particle-step of each stage of SPHSolver.step (one thread: CPU time)
        "stage_ns": {key: 1e9 * value / (n * steps) for key, value in timings.items()},
    }
    print(f"{name:10s} threads={threads} N={n:8d} nbrs={out['neighbours_per_particle']:5.1f} "
          f"(pairs in the passes {out['pass_pairs_per_particle']:.1f}, half skin "
          f"{out['half_skin_over_skin']:.2f} skin) "
          f"{out['particle_steps_per_s']:.3e} particle-steps/s (wall), "
          f"{out['particle_steps_per_cpu_s']:.3e} per CPU s  "
          f"{out['ns_per_pair']:.1f} ns/pair/pass  search {100 * out['search_fraction']:.0f}%"
          f"  passes {100 * out['passes_fraction']:.0f}%  material "
          f"{100 * out['material_fraction']:.0f}%  rebuilds {out['rebuilds']}\n"
          f"{'':10s} a rebuild = {out['rebuild_in_steps']:.2f} steps "
          f"({out['rebuild_ms']:.1f} ms), one every {steps_per_rebuild:.0f} steps with "
          f"{filters_per_rebuild:.0f} filters ({out['filter_ms']:.1f} ms) between: "
          f"amortised {out['particle_steps_per_s_amortised']:.3e} particle-steps/s\n"
          f"{'':10s} ns per particle-step: "
          + "  ".join(f"{key} {value:.0f}" for key, value in out["stage_ns"].items()),
          flush=True)
    return out


def measure_ranks(comm, name, make, steps, repeats):
    """Time `repeats` blocks of `steps` distributed steps (one thread per rank), keep the
    fastest; returns a dict on rank 0."""
    numba.set_num_threads(1)
    ps, table, options = make()
    if comm.rank != 0:  # the layer decomposes the set from rank 0
        ps = ps.select(np.zeros(0, dtype=np.int64))
    sph = DistributedSPH(comm, ps, table, **options)
    dt = sph.stable_dt()
    for _ in range(3):
        sph.step(dt)
    wall = np.inf
    for _ in range(repeats):
        comm.Barrier()
        t0 = time.perf_counter()
        for _ in range(steps):
            sph.step(dt)
        comm.Barrier()
        wall = min(wall, time.perf_counter() - t0)
    n = comm.allreduce(sph.solver.ps.n_owned)
    if comm.rank:
        return None
    out = {"case": name, "ranks": comm.size, "particles": n, "steps": steps,
           "particle_steps_per_s": n * steps / wall,
           "per_rank": n * steps / wall / comm.size}
    print(f"{name:10s} ranks={comm.size} N={n:8d} {out['particle_steps_per_s']:.3e} "
          f"particle-steps/s ({out['per_rank']:.3e} per rank)", flush=True)
    return out


def main():
    """Run the cases and print the figures and the JSON line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--large", action="store_true", help="also the 1e6-particle block")
    parser.add_argument("--steps", type=int, default=10, help="steps per timed block")
    parser.add_argument("--repeats", type=int, default=5,
                        help="rounds of timed blocks (one per case and thread count in "
                             "each); the fastest block is reported")
    parser.add_argument("--cases", nargs="+", choices=CASES, default=None,
                        help="only these cases (default: all but block1e6 unless --large)")
    parser.add_argument("--threads", type=int, nargs="+", choices=(1, 2), default=[1, 2],
                        help="thread counts to measure (serial runs)")
    args = parser.parse_args()
    chosen = args.cases or [name for name in CASES if args.large or name != "block1e6"]
    cases = [(name, CASES[name]) for name in chosen]
    comm = MPI.COMM_WORLD
    if comm.size > 1:
        results = [measure_ranks(comm, name, make, args.steps, args.repeats)
                   for name, make in cases]
        if comm.rank == 0:
            print(json.dumps({"results": results}))
        return
    results, rounds = measure(cases, args.threads, args.steps, args.repeats)
    summary = {"results": results}
    # ratios of blocks of the same round (seconds apart), median over the rounds, beside
    # the ratios of the fastest blocks
    if len(args.threads) == 2:
        for name, _ in cases:
            one = [r for r in results if r["case"] == name and r["threads"] == 1][0]
            two = [r for r in results if r["case"] == name and r["threads"] == 2][0]
            summary[f"{name}_speedup_2_threads"] = (two["particle_steps_per_s_amortised"]
                                                    / one["particle_steps_per_s_amortised"])
            speedups = np.divide(rounds[name, 1], rounds[name, 2])
            summary[f"{name}_speedup_2_threads_round_median"] = float(np.median(speedups))
            # against what the two cores gave at that moment (the ideal loop beside the
            # case's blocks, one per case and round)
            ideal = np.divide(rounds["ideal", 1], rounds["ideal", 2])[
                [k for k, (case, _) in enumerate(cases) if case == name][0]::len(cases)]
            summary[f"{name}_speedup_over_ideal_round_median"] = float(
                np.median(speedups / ideal))
        summary["ideal_speedup_2_threads_round_median"] = float(np.median(
            np.divide(rounds["ideal", 1], rounds["ideal", 2])))
    small, large = "block1e4", "block1e6" if "block1e6" in chosen else "block1e5"
    if small in chosen and large in chosen:
        for count in args.threads:
            # seconds per particle-step, amortised, of each round
            per = {name: np.divide(rounds[name, count], [r["particles"] for r in results
                                                         if r["case"] == name][0])
                   for name in (small, large)}
            summary[f"cost_{large}_over_{small}_{count}_threads"] = float(
                per[large].min() / per[small].min())
            summary[f"cost_{large}_over_{small}_{count}_threads_round_median"] = float(
                np.median(per[large] / per[small]))
    print("\n".join(f"{key}: {value:.3f}" for key, value in summary.items()
                    if key != "results"))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
