"""Bar impact on a rigid wall: the stress at mid-length against rho c_p v.

A laterally confined aluminium bar (uniaxial strain, plane strain in 2-D) moves at v0 onto
a rigid wall at x = 0. The compressive wave that starts at the wall carries the stress
rho c_p v0 (verification.md section 1, with the dilatational speed c_p for the lateral
confinement); it reflects from the free end as a release wave and the bar leaves the wall
after 2 L / c_p.

Run:
    /usr/bin/python3 demos/bar_impact.py --quick
    mpirun -n 2 /usr/bin/python3 demos/bar_impact.py --dim 3 --output out/bar3d
"""

import argparse
import logging
import os
import time

import numpy as np
from mpi4py import MPI

import dolfinx.mesh

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph.io import CellProbe, CSVHistory, XDMFOutput
from dolfinx_sph.materials import longitudinal_wave_speed
from dolfinx_sph.materials import elastic_aluminium


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dim", type=int, choices=(2, 3), default=2)
    parser.add_argument("--cell", choices=("simplex", "tensor"), default="tensor",
                        help="triangles/tets or quads/hexes")
    parser.add_argument("--resolution", type=int, default=200, help="cells along the bar")
    parser.add_argument("--length", type=float, default=0.1, help="bar length, m")
    parser.add_argument("--velocity", type=float, default=10.0, help="impact speed, m/s")
    parser.add_argument("--t-end", type=float, default=None,
                        help="end time, s (default 2.5 L / c_p: after the bar leaves the wall)")
    parser.add_argument("--cfl", type=float, default=0.9)
    parser.add_argument("--output", default="output/bar_impact", help="output folder")
    parser.add_argument("--quick", action="store_true", help="coarse run of a few seconds")
    return parser.parse_args(argv)


def main(argv=None):
    """Run the demo; return its figures (plateau / rho c_p v, rebound / impact speed)."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    comm = MPI.COMM_WORLD
    n = 80 if args.quick else args.resolution
    if args.dim == 3 and not args.quick:
        n = min(n, 100)
    length = args.length
    dx = length / n
    nw = 2
    width = nw * dx
    if args.dim == 2:
        cell = dolfinx.mesh.CellType.quadrilateral if args.cell == "tensor" \
            else dolfinx.mesh.CellType.triangle
        mesh = dolfinx.mesh.create_rectangle(comm, [[0, 0], [length, width]], [n, nw], cell)
    else:
        cell = dolfinx.mesh.CellType.hexahedron if args.cell == "tensor" \
            else dolfinx.mesh.CellType.tetrahedron
        mesh = dolfinx.mesh.create_box(comm, [[0, 0, 0], [length, width, width]],
                                       [n, nw, nw], cell)
    markers = {1: lambda x: np.isclose(x[1], 0.0), 2: lambda x: np.isclose(x[1], width)}
    if args.dim == 3:
        markers.update({3: lambda x: np.isclose(x[2], 0.0), 4: lambda x: np.isclose(x[2], width)})
    markers[10] = lambda x: np.isclose(x[0], 0.0)
    facets = tag_boundary_facets(mesh, markers)

    material = elastic_aluminium()
    solid = ExplicitSolid(mesh, material)
    solid.fix(facets, (1, 2), components=(1,))
    if args.dim == 3:
        solid.fix(facets, (3, 4), components=(2,))
    solid.add_rigid_wall(facets, 10, point=(0.0, 0.0, 0.0), normal=(1.0, 0.0, 0.0))
    solid.set_initial_velocity(np.r_[-args.velocity, np.zeros(args.dim - 1)])

    c_p = float(longitudinal_wave_speed(solid.table.params, solid.table.kinds, solid.state.mat[:1],
                                        solid.state.rho[:1], solid.state.c[:1])[0])
    rho = material.rho0
    expected = -rho * c_p * args.velocity
    t_end = args.t_end if args.t_end is not None else 2.5 * length / c_p
    probe = CellProbe(solid, [length / 2, width / 2, width / 2])

    history = CSVHistory(os.path.join(args.output, "history.csv"),
                         ("time", "sigma_xx_mid", "kinetic", "internal", "hourglass"), comm=comm)
    xdmf = XDMFOutput(solid, os.path.join(args.output, "bar.xdmf"),
                      fields=("displacement", "velocity", "stress"))
    snapshot_interval = t_end / 10
    next_snapshot = [0.0]
    rows = []
    owned = slice(0, solid.num_owned_nodes)

    def record(sim):
        sxx = probe.stress(0, 0)
        e = sim.solid.energy
        momentum = comm.allreduce(float(np.sum(solid.mass[owned] * solid.v[owned, 0])))
        rows.append((sim.t, sxx, momentum))
        history.write((sim.t, sxx, e["kinetic"], e["internal"], e["hourglass"]))
        if sim.t >= next_snapshot[0]:
            xdmf.write(sim.t)
            next_snapshot[0] += snapshot_interval

    sim = Simulation(solid=solid, cfl=args.cfl)
    start = time.perf_counter()
    sim.run(t_end, callback=record)
    wall = time.perf_counter() - start
    xdmf.write(sim.t)
    xdmf.close()
    history.close()

    data = np.array(rows)
    window = (data[:, 0] > 0.7 * length / c_p) & (data[:, 0] < 1.35 * length / c_p)
    plateau = data[window, 1].mean()
    total_mass = comm.allreduce(float(np.sum(solid.mass[owned])))
    rebound = data[-1, 2] / total_mass
    if comm.rank == 0:
        print(f"bar impact ({args.dim}-D, {mesh.topology.cell_type.name}, {n} cells along, "
              f"{comm.size} ranks): {sim.step_count} steps in {wall:.2f} s")
        print(f"  plateau stress at mid-length {plateau / 1e6:.2f} MPa, "
              f"rho c_p v = {expected / 1e6:.2f} MPa, ratio {plateau / expected:.4f}")
        print(f"  rebound speed {rebound:.3f} m/s (impact {args.velocity} m/s); "
              f"contact time 2L/c_p = {2 * length / c_p * 1e6:.2f} us")
        try:
            import matplotlib
            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            print("  (matplotlib not installed: no plot)")
        else:
            fig, ax = plt.subplots(figsize=(6, 3.5))
            ax.plot(data[:, 0] * 1e6, data[:, 1] / 1e6, label="FE, mid-length")
            ax.axhline(expected / 1e6, color="k", ls="--", label=r"$-\rho c_p v_0$")
            ax.set_xlabel("time (us)")
            ax.set_ylabel(r"$\sigma_{xx}$ (MPa)")
            ax.legend()
            fig.tight_layout()
            fig.savefig(os.path.join(args.output, "stress_history.png"), dpi=120)
            print(f"  wrote {args.output}/stress_history.png, history.csv, bar.xdmf")
    return {"plateau_ratio": plateau / expected, "rebound_ratio": rebound / args.velocity,
            "steps": sim.step_count, "wall_time": wall}


if __name__ == "__main__":
    main()
