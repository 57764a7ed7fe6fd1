"""Aluminium ball into an aluminium target at 500 m/s: the coupling methods compared.

The first validation scene of the method (verification.md section 7, docs/impact_sphere.md):
an Al 6061-T6 ball (Mie-Grueneisen + Johnson-Cook) of diameter 10 mm hits a thick Al
6061-T6 target at 500 m/s. With the coupled methods the ball is SPH particles, finer than
the target's mesh (spacing L / ratio, L the cell size at the impact face), and the target
is FE, coupled through the facet tags of its impact face.

Methods:
    matching      matching-degree virtual particles (contact mode: the sides may separate)
    plain-hybrid  one virtual particle per cell (eps = 1)
    master-slave  particles pushed back from the facets (no pair forces)
    fe-only       both bodies meshed, elastic node-to-facet contact both ways (penalty
                  springs, no damping; frictionless unless --friction)
    sph-only      both bodies particles, at a spacing that costs about the coupled run

Each run writes ``OUTPUT/<dim>d/<method>/``: history.csv, summary.json, snapshot.png and
ParaView files (mesh.xdmf, particles.pvd); then the comparison of every method found in
``OUTPUT/<dim>d``: velocity.png, force.png, penetrations.png, energy.png, summary.md.

Run:
    /usr/bin/python3 demos/impact_sphere.py --quick --method all
    /usr/bin/python3 demos/impact_sphere.py --dim 3 --method matching
"""

import argparse
import json
import logging
import os
import time

import numpy as np
from mpi4py import MPI

from dolfinx_sph import ExplicitSolid, Simulation, tag_boundary_facets
from dolfinx_sph.analysis import energy_error, high_frequency_fraction, rate
from dolfinx_sph.coupling import MasterSlaveCoupling, MatchingDegreeCoupling, PlainHybridCoupling
from dolfinx_sph.coupling.kernels import CELL_SIMPLICES
from dolfinx_sph.coupling.matching import count_inside
from dolfinx_sph.coupling.slave import PenaltyFacetContact
from dolfinx_sph.fe import shapes
from dolfinx_sph.io import ParticleOutput, XDMFOutput
from dolfinx_sph.materials import MaterialTable, al6061_t6
from dolfinx_sph.sph import SPHSolver, merge, sphere, box

METHODS = ("matching", "plain-hybrid", "master-slave", "fe-only", "sph-only")
#: Ball radius and impact speed (verification.md section 7: a ball of the order of 10 mm).
RADIUS, SPEED = 5.0e-3, 500.0
#: Target width (x, and z in 3-D) and thickness (y), m: several ball diameters wide, thick
#: enough for a partial penetration.
TARGET = {2: (40.0e-3, 20.0e-3), 3: (30.0e-3, 15.0e-3)}
#: Facet tags: the target's impact face and the FE ball's surface (fe-only).
IMPACT_FACE, BALL_SURFACE = 1, 2
#: Particles per target cell length in the sph-only run, by dimension: the coarser lattice
#: puts its run time near the matching-degree run's (the table reports both).
SPH_ONLY_PER_CELL = {2: 3, 3: 2}
#: Cut-off of the smoothness figure, Hz: the ball's fundamental ring (2R / c ~ 1.6 us,
#: 0.6 MHz) lies below it, the particle- and step-scale chatter (tens of MHz) above.
SMOOTHNESS_CUTOFF = 2.0e6
#: ParaView instants per run (first and last included).
SNAPSHOTS = 5
#: Defaults: (cells per ball diameter at the impact face, spacing ratio, end time) for
#: quick and full runs, per dimension.
QUICK = {2: (10, 4, 8.0e-6), 3: (5, 3, 6.0e-6)}
FULL = {2: (20, 4, 20.0e-6), 3: (10, 3, 15.0e-6)}


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--method", choices=METHODS + ("all",), default="matching")
    parser.add_argument("--dim", type=int, choices=(2, 3), default=2)
    parser.add_argument("--resolution", type=int, default=None,
                        help="target cells per ball diameter at the impact face")
    parser.add_argument("--ratio", type=float, default=None,
                        help="target cell size / particle spacing (3 to 6)")
    parser.add_argument("--t-end", type=float, default=None, help="end time, s")
    parser.add_argument("--output", default="output/impact_sphere", help="output folder")
    parser.add_argument("--quick", action="store_true", help="coarse run (CI, README)")
    parser.add_argument("--virtual-stress", choices=("cell", "particles"), default=None,
                        help="stress on the matching and plain hybrid virtual particles "
                             "(default: the couplings' own, the particles' for the "
                             "matching degree, the cells' for the plain hybrid; "
                             "docs/coupling.md, \"Choices\")")
    parser.add_argument("--transfer", choices=("surface", "volume", "foot"), default=None,
                        help="matching and plain hybrid: where the interface reactions "
                             "reach the target (default: the couplings' own; 'foot': each "
                             "particle's resultant at its foot on the face, contact mode "
                             "without friction; docs/coupling.md, \"Choices\")")
    parser.add_argument("--push-back", action="store_true",
                        help="matching and plain hybrid: move any particle found inside "
                             "a cell after a step back to the surface (the coupling's "
                             "push_back option, docs/impact_sphere.md)")
    parser.add_argument("--friction", type=float, default=None, metavar="MU",
                        help="Coulomb coefficient of the ball-target contact: matching "
                             "and plain hybrid cap the virtual pairs' shear (default: it "
                             "passes whole), master-slave and fe-only add Coulomb's "
                             "tangential impulse or force (default frictionless; "
                             "docs/coupling.md)")
    args = parser.parse_args(argv)
    cells, ratio, t_end = (QUICK if args.quick else FULL)[args.dim]
    args.resolution = args.resolution or cells
    args.ratio = args.ratio or ratio
    args.t_end = args.t_end or t_end
    if args.resolution < 4:
        parser.error(f"--resolution {args.resolution}: need at least 4 cells per diameter")
    if not 1.0 <= args.ratio <= 8.0:
        parser.error(f"--ratio {args.ratio}: use a spacing ratio in [1, 8] (3 to 6 intended)")
    if args.friction is not None and not (np.isfinite(args.friction) and args.friction >= 0):
        parser.error(f"--friction {args.friction}: give a Coulomb coefficient >= 0")
    if args.transfer == "foot" and args.friction is not None:
        parser.error("--transfer foot takes no --friction: drop one of them")
    return args


class Scene:
    """The parts of one method's run and the probes that read them."""

    def __init__(self, method, dim, resolution, ratio, comm, *, virtual_stress=None,
                 push_back=False, friction=None, transfer=None):
        self.method, self.dim = method, dim
        self.material = al6061_t6()
        self.cell = 2.0 * RADIUS / resolution
        self.dx = self.cell / (ratio if method != "sph-only" else SPH_ONLY_PER_CELL[dim])
        width, thick = TARGET[dim]
        n_w = 2 * int(round(0.5 * width / self.cell))   # even: a node on the axis
        n_t = int(round(thick / self.cell))
        lo = [-0.5 * width, -thick] + ([-0.5 * width] if dim == 3 else [])
        hi = [0.5 * width, 0.0] + ([0.5 * width] if dim == 3 else [])
        n = [n_w, n_t] + ([n_w] if dim == 3 else [])
        down = np.zeros(dim)
        down[1] = -SPEED
        centre = np.zeros(dim)
        self.solid = self.particles = None
        couplings = []
        if method == "sph-only":
            target = box(lo, hi, self.dx, self.material.rho0, body=1)
            ball = self._ball_particles(centre, down)
            self.particles = SPHSolver(merge(ball, target), MaterialTable([self.material]))
            self.particles.ps.body[:self.n_ball] = 0
            self.particles.ps.body[self.n_ball:] = 1
        else:
            pieces = [shapes.box_geometry(lo, hi, n)]
            if method == "fe-only":
                centre[1] = RADIUS + 0.1 * self.cell
                # the FE ball has the target's cell size, and at least 8 cells across
                # (coarser O-grid balls lose more than 7 % of their volume)
                n_ball = max(resolution, 8)
                ball = (shapes.disc_geometry(centre, RADIUS, n_ball) if dim == 2
                        else shapes.ball_geometry(centre, RADIUS, n_ball))
                pieces.append(ball)
            mesh = shapes.from_pieces(comm, pieces)
            markers = {IMPACT_FACE: lambda x: np.isclose(x[1], 0.0)}
            if method == "fe-only":
                markers[BALL_SURFACE] = lambda x: np.isclose(
                    np.linalg.norm(x[:dim].T - centre, axis=1), RADIUS)
            self.tags = tag_boundary_facets(mesh, markers)
            self.solid = ExplicitSolid(mesh, self.material)
            if method == "fe-only":
                # the ball lies 0.1 cells above the face (y = 0): split the bodies half-way
                gap = 0.05 * self.cell
                self.solid.set_initial_velocity(lambda x: np.outer(down, x[1] > gap)[:dim])
                # the publication's comparison: an elastic slip line (penalty, no damping)
                mu = friction or 0.0
                couplings = [
                    PenaltyFacetContact(self.solid, self.tags, BALL_SURFACE, IMPACT_FACE,
                                        friction=mu),
                    PenaltyFacetContact(self.solid, self.tags, IMPACT_FACE, BALL_SURFACE,
                                        friction=mu)]
            else:
                ball = self._ball_particles(centre, down)
                self.particles = SPHSolver(ball, MaterialTable([self.material]))
                kind = {"matching": MatchingDegreeCoupling, "plain-hybrid": PlainHybridCoupling,
                        "master-slave": MasterSlaveCoupling}[method]
                options = {"friction": friction or 0.0} if method == "master-slave" else {
                    "mode": "contact", "virtual_stress": virtual_stress,
                    "push_back": push_back, "friction": friction, "transfer": transfer}
                couplings = [kind(self.solid, self.particles, self.tags, IMPACT_FACE,
                                  **options)]
        self.couplings = couplings
        self.sim = Simulation(solid=self.solid, particles=self.particles, couplings=couplings)
        self._choose_probes()
        energy = self.sim.energy()
        self.kinetic0 = energy["fe_kinetic"] + energy["sph_kinetic"]

    def _ball_particles(self, centre, velocity):
        """Lattice particles in the ball, its lowest particle 0.6 dx above the face."""
        ball = sphere(centre, RADIUS, self.dx, self.material.rho0, velocity=velocity)
        ball.x[:, 1] += 0.6 * self.dx - ball.x[:, 1].min()
        self.n_ball = ball.n_owned
        return ball

    # -- probes ---------------------------------------------------------------------------
    def _choose_probes(self):
        """The ball's lowest point and the target's surface point under it."""
        axis = np.zeros(self.dim)
        if self.solid is not None:
            X = self.solid.X0[:self.solid.num_owned_nodes]
            top = np.flatnonzero(np.isclose(X[:, 1], 0.0))
            self.target_node = top[np.argmin(np.linalg.norm(X[top] - axis, axis=1))]
            self.target_nodes = np.flatnonzero(X[:, 1] <= 0.05 * self.cell)
            if self.method == "fe-only":
                ball = np.flatnonzero(X[:, 1] > 0.05 * self.cell)
                self.ball_node = ball[np.argmin(X[ball, 1] + 1e3 * np.abs(X[ball, 0]))]
        if self.particles is not None:
            ps = self.particles.ps
            ball = np.flatnonzero(ps.body[:ps.n_owned] == 0)
            lowest = ball[np.argmin(ps.x[ball, 1] + 1e3 * np.linalg.norm(
                np.delete(ps.x[ball], 1, axis=1), axis=1))]
            self.ball_gid = ps.gid[lowest]
            if self.method == "sph-only":
                target = np.flatnonzero(ps.body[:ps.n_owned] == 1)
                top = target[np.argmin(np.abs(ps.x[target, 1] + 0.5 * self.dx)
                                       + np.linalg.norm(np.delete(ps.x[target], 1, axis=1),
                                                        axis=1))]
                self.target_gid = ps.gid[top]

    def _particle(self, gid):
        ps = self.particles.ps
        return np.flatnonzero(ps.gid[:ps.n_owned] == gid)[0]

    def contact_velocities(self):
        """Vertical velocity of the ball's lowest point and the target's point under it."""
        if self.method == "sph-only":
            v = self.particles.ps.v
            return v[self._particle(self.ball_gid), 1], v[self._particle(self.target_gid), 1]
        target = self.solid.v[self.target_node, 1]
        if self.method == "fe-only":
            return self.solid.v[self.ball_node, 1], target
        return self.particles.ps.v[self._particle(self.ball_gid), 1], target

    def target_momentum(self):
        """Vertical momentum of the target, kg m/s (per metre in 2-D)."""
        if self.method == "sph-only":
            ps = self.particles.ps
            target = ps.body[:ps.n_owned] == 1
            return float(np.sum(ps.m[:ps.n_owned][target] * ps.v[:ps.n_owned][target, 1]))
        nodes = self.target_nodes
        return float(np.sum(self.solid.mass[nodes] * self.solid.v[nodes, 1]))

    def penetrations(self):
        """Particles inside FE cells (coupled), ball nodes behind the target face (fe-only)."""
        if self.method == "sph-only":
            return 0
        if self.method == "fe-only":
            return self.couplings[0].penetrations()
        return count_inside(self.solid, self.particles.ps, CELL_SIMPLICES[self.solid.cell_name])


def run(method, args, comm):
    """One method's run; returns its summary dict."""
    scene = Scene(method, args.dim, args.resolution, args.ratio, comm,
                  virtual_stress=args.virtual_stress, push_back=args.push_back,
                  friction=args.friction, transfer=args.transfer)
    folder = os.path.join(args.output, f"{args.dim}d", method)
    os.makedirs(folder, exist_ok=True)
    mesh_out = XDMFOutput(scene.solid, os.path.join(folder, "mesh.xdmf"),
                          fields=("displacement", "velocity", "pressure", "plastic_strain")) \
        if scene.solid is not None else None
    particle_out = ParticleOutput(scene.particles, os.path.join(folder, "particles.pvd"),
                                  fields=("velocity", "pressure", "plastic_strain", "body"),
                                  comm=comm) if scene.particles is not None else None
    instants = list(np.linspace(0.0, args.t_end, SNAPSHOTS))
    rows = []
    probe_time = [0.0]

    def record(sim):
        start = time.perf_counter()
        v_ball, v_target = scene.contact_velocities()
        e = sim.energy()
        rows.append((sim.t, v_ball, v_target, scene.target_momentum(), scene.penetrations(),
                     e["total"], e["fe_kinetic"] + e["sph_kinetic"],
                     e["fe_internal"] + e["fe_hourglass"] + e["sph_internal"]))
        while instants and sim.t >= instants[0] * (1.0 - 1e-9):
            instants.pop(0)
            for writer in (mesh_out, particle_out):
                if writer is not None:
                    writer.write(sim.t)
        probe_time[0] += time.perf_counter() - start

    record(scene.sim)
    probe_time[0] = 0.0
    start = time.perf_counter()
    stopped = None
    try:
        scene.sim.run(args.t_end, callback=record)
    except FloatingPointError as err:
        # a method that cannot finish the scene (e.g. crushed FE cells) is a result too
        # (the state of the failed step is not recorded: the history ends before it)
        stopped = str(err)
    # the scene's own cost: the probes, plots and files of this demo are not part of it
    wall = time.perf_counter() - start - probe_time[0]
    for writer in (mesh_out, particle_out):
        if writer is not None and hasattr(writer, "close"):
            writer.close()
    columns = ("time", "v_ball", "v_target", "p_target", "penetrations", "energy_total",
               "kinetic", "internal")
    history = np.array(rows)
    np.savetxt(os.path.join(folder, "history.csv"), history, delimiter=",",
               header=",".join(columns), comments="")
    summary = summarise(scene, history, wall)
    summary["stopped"] = stopped
    summary["friction"] = args.friction
    summary["transfer"] = args.transfer
    with open(os.path.join(folder, "summary.json"), "w") as out:
        json.dump(summary, out, indent=1)
    snapshot(scene, os.path.join(folder, "snapshot.png"))
    return summary


def velocity_times(history):
    """The instants of the recorded velocities and momenta: a step's record holds the
    leapfrog's mid-step velocities, so it belongs to the step's midpoint (the first
    record, the initial state, to t = 0). Their spacing is the kick interval (dt_prev +
    dt) / 2, the interval a momentum change accrued over."""
    t = history[:, 0]
    return np.concatenate([t[:1], 0.5 * (t[1:] + t[:-1])])


def interface_force(history):
    """Interface force from the target's momentum: (t, F_y) between its samples. (Over
    the record's own times a step whose length changes, as the last one cut to t_end,
    would get the impulse of its kick interval over its shorter step.)"""
    return rate(velocity_times(history), history[:, 3])


def summarise(scene, history, wall):
    t = velocity_times(history)
    tf, force = interface_force(history)
    steps = scene.sim.step_count
    return {
        "method": scene.method, "dim": scene.dim,
        "cells_per_diameter": int(round(2 * RADIUS / scene.cell)),
        "cell_size": scene.cell, "particle_spacing": scene.dx if scene.particles else None,
        "particles": int(scene.particles.ps.n_owned) if scene.particles else 0,
        "cells": int(scene.solid.num_cells) if scene.solid else 0,
        "t_end": float(history[-1, 0]), "steps": steps, "wall_time": wall,
        "time_per_step": wall / max(steps, 1),
        "v_ball_end": float(history[-1, 1]), "v_target_end": float(history[-1, 2]),
        "peak_force": float(np.max(np.abs(force))),
        "hf_force": high_frequency_fraction(tf, force, SMOOTHNESS_CUTOFF),
        "hf_velocity": high_frequency_fraction(t, history[:, 1], SMOOTHNESS_CUTOFF),
        "max_penetrations": int(history[:, 4].max()),
        "energy_error": energy_error(history[:, 5], scene.kinetic0),
        "finite": bool(np.all(np.isfinite(history))),
    }


# -- figures --------------------------------------------------------------------------
def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _cell_polygons(x, reference, cells, dim):
    """Outline of each cell in the plot plane (2-D), or of the cell faces on the reference
    plane z = 0 (3-D), and which cells they are."""
    keep = np.ones(len(cells), dtype=bool)
    if dim == 3:
        # the reference z of the nodes (the cut follows the material)
        on = np.abs(reference[:, 2]) < 1e-9 * RADIUS
        keep = on[cells].sum(axis=1) >= 4
        cells = np.array([c[on[c]][:4] for c in cells[keep]], dtype=np.int64).reshape(-1, 4)
    pts = x[cells][:, :, :2]
    centre = pts.mean(axis=1, keepdims=True)
    angle = np.arctan2(pts[..., 1] - centre[..., 1], pts[..., 0] - centre[..., 0])
    return np.take_along_axis(pts, np.argsort(angle, axis=1)[..., None], axis=1), keep


def snapshot(scene, path):
    """Deformed ball and target at the end, coloured by equivalent plastic strain."""
    plt = _pyplot()
    from matplotlib.collections import PolyCollection
    fig, ax = plt.subplots(figsize=(7, 4))
    vmax = 0.5
    if scene.solid is not None:
        polygons, keep = _cell_polygons(scene.solid.x, scene.solid.X0, scene.solid.cells,
                                        scene.dim)
        cells = PolyCollection(polygons, array=scene.solid.state.eps_p[keep], cmap="viridis",
                               edgecolors="k", linewidths=0.2)
        cells.set_clim(0.0, vmax)
        ax.add_collection(cells)
    if scene.particles is not None:
        ps = scene.particles.ps
        x = ps.x[:ps.n_owned]
        keep = np.ones(len(x), dtype=bool) if scene.dim == 2 else np.abs(x[:, 2]) < scene.dx
        art = ax.scatter(x[keep, 0], x[keep, 1], c=ps.eps_p[:ps.n_owned][keep], s=2,
                         cmap="viridis", vmin=0.0, vmax=vmax)
    else:
        art = cells
    fig.colorbar(art, ax=ax, label="equivalent plastic strain")
    ax.set_xlim(-2.5 * RADIUS, 2.5 * RADIUS)
    ax.set_ylim(-2.5 * RADIUS, 2.5 * RADIUS)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{scene.method}, {scene.dim}-D, t = {scene.sim.t * 1e6:.1f} us"
                 + (" (cut z = 0)" if scene.dim == 3 else ""))
    fig.savefig(path, dpi=150, bbox_inches="tight")
    plt.close(fig)


def compare(folder):
    """Plots and the summary table of every method that has run in ``folder``."""
    plt = _pyplot()
    runs = [(m, np.loadtxt(os.path.join(folder, m, "history.csv"), delimiter=",", skiprows=1))
            for m in METHODS if os.path.exists(os.path.join(folder, m, "summary.json"))]
    figures = {
        "velocity.png": ("contact-point velocity (m/s)",
                         lambda h: [(h[:, 0], h[:, 1], "ball"), (h[:, 0], h[:, 2], "target")]),
        "force.png": ("interface force (N, per m in 2-D)",
                      lambda h: [interface_force(h) + ("",)]),
        "penetrations.png": ("particles inside FE cells", lambda h: [(h[:, 0], h[:, 4], "")]),
        "energy.png": ("total energy - initial (J, per m in 2-D)",
                       lambda h: [(h[:, 0], h[:, 5] - h[0, 5], "")]),
    }
    for name, (label, curves) in figures.items():
        fig, ax = plt.subplots(figsize=(7, 4))
        for k, (method, history) in enumerate(runs):
            for j, (t, y, part) in enumerate(curves(history)):
                ax.plot(t * 1e6, y, color=f"C{k}", ls=("-", "--")[j], lw=1.0,
                        label=f"{method} {part}".strip())
        ax.set_xlabel("time (us)")
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.savefig(os.path.join(folder, name), dpi=150, bbox_inches="tight")
        plt.close(fig)
    summaries = [json.load(open(os.path.join(folder, m, "summary.json"))) for m, _ in runs]
    lines = ["| method | cells | particles | t reached (us) | steps | wall (s) | ms/step | "
             "v_ball end (m/s) | "
             "v_target end (m/s) | peak force (N) | HF force | HF velocity | "
             "max penetrations | energy error |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        reached = f"{1e6 * s['t_end']:.2f}" + (" (stopped)" if s.get("stopped") else "")
        lines.append(f"| {s['method']} | {s['cells']} | {s['particles']} | {reached} | "
                     f"{s['steps']} | "
                     f"{s['wall_time']:.1f} | {1e3 * s['time_per_step']:.2f} | "
                     f"{s['v_ball_end']:.1f} | {s['v_target_end']:.1f} | "
                     f"{s['peak_force']:.3e} | {s['hf_force']:.3f} | {s['hf_velocity']:.3f} | "
                     f"{s['max_penetrations']} | {100 * s['energy_error']:.2f} % |")
    lines += [f"\n{s['method']} stopped: {s['stopped']}" for s in summaries if s.get("stopped")]
    with open(os.path.join(folder, "summary.md"), "w") as out:
        out.write("\n".join(lines) + "\n")
    return summaries


def main(argv=None):
    """Run the requested methods; return their summaries (dicts, in METHODS order)."""
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    comm = MPI.COMM_WORLD
    if comm.size > 1:
        raise SystemExit("impact_sphere runs on one rank (the contact and coupling of this "
                         "scene are serial): run it without mpirun")
    methods = METHODS if args.method == "all" else (args.method,)
    results = []
    for method in methods:
        summary = run(method, args, comm)
        results.append(summary)
        print(f"{method:13s} {summary['steps']:5d} steps {summary['wall_time']:7.1f} s  "
              f"v_ball {summary['v_ball_end']:8.1f} m/s  HF force {summary['hf_force']:.3f}  "
              f"penetrations {summary['max_penetrations']}  "
              f"energy error {100 * summary['energy_error']:.2f} %"
              + (f"  STOPPED: {summary['stopped']}" if summary["stopped"] else ""))
    compare(os.path.join(args.output, f"{args.dim}d"))
    print(f"figures and summary.md in {os.path.join(args.output, f'{args.dim}d')}")
    return results


if __name__ == "__main__":
    main()
