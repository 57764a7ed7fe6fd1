"""Benchmark of the coupling's facet searches (not a test): cost per point against the
number of facets.

Every step the matching-degree coupling looks up, for every virtual particle, the nearest
active facet (its smoothing length and its transfer point: ``kernels.nearest_centre``),
and for every cell near the surface the facets that reach it (``kernels.reached_cells``).
Both bin the facets by centre; this prints their time per point for square 3-D surfaces
of F facets (unit spacing, jittered centres) with 8 virtual particles per facet in the
layers below and 2 cells per facet, against a scan of every facet (what they cost before
the bins): ``kernels.scan_nearest_centre``, and ``reached_cells`` with one bin holding
every facet. The last line is one JSON
object with the figures.

Run:
    /usr/bin/python3 benchmarks/coupling_search.py [--facets 100 1000 10000 40000]
"""

import argparse
import json
import time

import numpy as np

from dolfinx_sph.coupling import kernels

#: Virtual particles and candidate cells per facet (two sub-cell layers of eps = 2).
POINTS_PER_FACET, CELLS_PER_FACET = 8, 2


def surface(facets, rng):
    """Centres, radii and depths of a square surface of about ``facets`` facets."""
    n = int(round(np.sqrt(facets)))
    i, k = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    centre = np.column_stack([i.ravel(), np.zeros(n * n), k.ravel()])
    centre += 0.2 * rng.uniform(-0.5, 0.5, centre.shape)
    radius = np.full(n * n, 0.75)
    depth = np.full(n * n, 1.5)
    return centre, radius, depth


def below(centre, count, rng):
    """count random points in the two unit layers under the surface."""
    lo, hi = centre.min(axis=0), centre.max(axis=0)
    p = rng.uniform(lo, hi + 1e-12, (count, 3))
    p[:, 1] = rng.uniform(-2.0, 0.0, count)
    return p


def best_of(repeats, fn):
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def measure(facets, rng, binned):
    centre, radius, depth = surface(facets, rng)
    span = float(np.ptp(centre, axis=0).max()) + 1.0
    points = below(centre, POINTS_PER_FACET * len(centre), rng)
    nearest = np.empty(len(points), dtype=np.int64)
    if binned:
        t_nearest = best_of(3, lambda: kernels.nearest_centre(points, centre, 1.0, nearest))
    else:
        t_nearest = best_of(3, lambda: kernels.scan_nearest_centre(points, centre, nearest))
    # triangles of three nearby nodes below the surface
    nodes = below(centre, 3 * CELLS_PER_FACET * len(centre), rng)
    cells = np.arange(len(nodes), dtype=np.int64).reshape(-1, 3)
    candidates = np.arange(len(cells), dtype=np.int64)
    eps = np.ones(len(centre), dtype=np.int64)
    out = np.empty(len(cells), dtype=np.int64)
    # reached_cells bins by the largest reach; a scan is one bin: inflate the last facet's
    # (the others are met first, as a scan meets them)
    reach_depth = depth.copy()
    if not binned:
        reach_depth[-1] = span
    t_reached = best_of(3, lambda: kernels.reached_cells(nodes, cells, candidates, centre,
                                                         radius, reach_depth, eps, out))
    return {"facets": len(centre), "binned": binned,
            "nearest_ns_per_point": 1e9 * t_nearest / len(points),
            "reached_ns_per_cell": 1e9 * t_reached / len(cells)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--facets", type=int, nargs="+", default=[300, 1000, 10000, 40000])
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    measure(1000, rng, True)  # compile
    measure(1000, rng, False)
    results = []
    for facets in args.facets:
        for binned in (True, False):
            if not binned and facets > 10000:
                continue  # the scan: minutes
            r = measure(facets, rng, binned)
            results.append(r)
            print(f"F = {r['facets']:6d} {'binned' if binned else 'scan  '}  nearest facet "
                  f"{r['nearest_ns_per_point']:10.0f} ns/point   reached cells "
                  f"{r['reached_ns_per_cell']:10.0f} ns/cell", flush=True)
    print(json.dumps({"results": results}))


if __name__ == "__main__":
    main()
