"""Benchmark: P = sigma / rho^2 and the artificial stress R (``equations.stress_terms``).

For the rubber rings' own states (after some steps of the solver) and for random 2-D and
3-D states (mixed, all compressive, all tensile) it prints the time of one call on one
and on two threads, per call and per particle (median and fastest of the calls). The
last line is one JSON object with every figure.

Run:
    /usr/bin/python3 benchmarks/stress_terms.py [--calls N] [--ring-steps N]
"""

import argparse
import json
import time

import numba
import numpy as np

from dolfinx_sph.sph import SPHSolver
from dolfinx_sph.sph.equations import stress_terms, symmetric_size
from dolfinx_sph.sph.problems import rubber_rings

#: Particles of the random states (about the rings' count).
N_RANDOM = 20_000
#: Cauchy stress scale of the random states, Pa.
STRESS = 1.0e8
#: Epsilon of the artificial stress (Monaghan 2000 uses 0.2-0.3).
EPSILON = 0.3


def _random_states(dim, shift, rng):
    """(p, S, rho) of random states: a random symmetric Cauchy stress of scale STRESS,
    its pressure raised by ``shift`` 10 STRESS (1: every state compressive, -1: every one
    tensile, 0: mixed)."""
    sym = rng.standard_normal((N_RANDOM, dim, dim))
    sigma = STRESS * (sym + sym.transpose(0, 2, 1))
    p = -np.trace(sigma, axis1=1, axis2=2) / dim
    S = sigma + p[:, None, None] * np.eye(dim)
    return p + 10.0 * shift * STRESS, S, np.full(N_RANDOM, 2700.0)


def _ring_states(steps):
    """(p, S, rho) of the rubber rings (Gray, Monaghan & Swift 2001) after ``steps``."""
    setup = rubber_rings(dx=5.0e-4, eta=1.5)
    solver = SPHSolver(setup.particles, setup.table, **setup.options)
    dt = solver.stable_dt()
    for _ in range(steps):
        solver.step(dt)
    ps = solver.ps
    return ps.p.copy(), ps.S.copy(), ps.rho.copy()


def _time(dim, p, S, rho, calls):
    """(median, fastest) seconds of one call, on one and on two threads."""
    n = p.shape[0]
    P = np.zeros((n, symmetric_size(dim)))
    R = np.zeros((n, symmetric_size(dim)))
    stress_terms(dim, n, p, S, rho, True, EPSILON, P, R)  # compile
    out = {}
    before = numba.get_num_threads()
    for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
        numba.set_num_threads(threads)
        times = []
        for _ in range(calls):
            start = time.perf_counter()
            stress_terms(dim, n, p, S, rho, True, EPSILON, P, R)
            times.append(time.perf_counter() - start)
        out[threads] = (float(np.median(times)), float(np.min(times)))
    numba.set_num_threads(before)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200, help="timed calls per case")
    parser.add_argument("--ring-steps", type=int, default=200,
                        help="solver steps of the rings before their states are timed")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    cases = {"rings": (2, *_ring_states(args.ring_steps))}
    cases["random_2d"] = (2, *_random_states(2, 0.0, rng))
    for name, shift in (("mixed", 0.0), ("compressive", 1.0), ("tensile", -1.0)):
        cases[f"random_3d_{name}"] = (3, *_random_states(3, shift, rng))
    results = {}
    for name, (dim, p, S, rho) in cases.items():
        n = p.shape[0]
        for threads, (median, fastest) in _time(dim, p, S, rho, args.calls).items():
            results[f"{name}_{threads}_threads_us"] = median * 1e6
            results[f"{name}_{threads}_threads_fastest_us"] = fastest * 1e6
            results[f"{name}_{threads}_threads_ns_per_particle"] = median / n * 1e9
            print(f"{name:22s} {n:6d} particles, {threads} thread(s): median "
                  f"{median * 1e6:8.1f} us ({median / n * 1e9:6.1f} ns a particle), "
                  f"fastest {fastest * 1e6:8.1f} us")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
