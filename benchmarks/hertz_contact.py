"""Where the Hertz contact's energy goes (not a test): the matching coupling's energy
account and its pole particle, for each virtual stress (and the baselines to compare).

For ``hertz_impact("matching", n, ratio=..., coupling_options={"virtual_stress": s})``
(run "cell" or "particles"; run "feet": the particles' stress with ``transfer="foot"``;
runs "plain-hybrid" and "master-slave": ``hertz_impact(run, n, ratio=...)``)
it prints the contact figures, the energy account at the largest compression (the ball's
smallest kinetic energy) and at the end in fractions of the impact energy (block kinetic,
block elastic = FE internal energy less what the coupling gave the cells, block hourglass
= the work of its hourglass forces (dissipated by the viscous control, stored by the
stiffness control), the coupling's share, ball kinetic, ball
internal), and the height of the ball's lowest particle above the block's surface under
it, in particle spacings, with its largest compressive stress against that of the block
cell under it. The last line is one JSON object. Serial.

    /usr/bin/python3 benchmarks/hertz_contact.py [--n 12] [--ratio 1] [--hourglass 0.1]
        [--hourglass-stiffness 0] [--alpha 1]
        [--runs cell particles feet plain-hybrid master-slave]
"""

import argparse
import json

import numpy as np

from report import hourglass_stiffness_arg

from dolfinx_sph.coupling.problems import HERTZ_RADIUS, hertz_impact, solver_particles
from dolfinx_sph.fe.solid import DEFAULT_HOURGLASS
from dolfinx_sph.sph.solver import DEFAULT_ALPHA


class ContactProbe:
    """Per-step energy account and the pole particle of a Hertz run (serial)."""

    def __init__(self, spacing):
        self.spacing = spacing
        self.rows = []
        self._gid = self._node = self._cell = None

    def __call__(self, sim, couplings, e):
        ps = solver_particles(sim.particles)
        solid = sim.solid
        no = ps.n_owned
        if self._gid is None:
            low = int(np.argmin(ps.x[:no, 1]))
            self._gid = int(ps.gid[low])
            below = ps.x[low].copy()
            below[1] = 0.0
            self._node = int(np.argmin(np.linalg.norm(solid.x - below, axis=1)))
            centres = solid.x[solid.cells].mean(axis=1)
            top = np.isclose(centres[:, 1], centres[:, 1].max())
            self._cell = int(np.flatnonzero(top)[np.argmin(np.linalg.norm(
                (centres[top] - below)[:, [0, 2]], axis=1))])
        i = int(np.flatnonzero(ps.gid[:no] == self._gid)[0])
        absorbed = sum(getattr(c, "absorbed_energy", 0.0) for c in couplings)
        sigma = ps.S[i, 1, 1] - ps.p[i]
        cell_sigma = solid.state.S[self._cell, 1, 1] - solid.state.p[self._cell]
        self.rows.append((sim.t, e["fe_kinetic"], e["fe_internal"] - absorbed,
                          e["fe_hourglass"], absorbed, e["sph_kinetic"], e["sph_internal"],
                          (ps.x[i, 1] - solid.x[self._node, 1]) / self.spacing,
                          -sigma, -cell_sigma))


NAMES = ("block_kinetic", "block_elastic", "block_hourglass", "to_cells", "ball_kinetic",
         "ball_internal")
_BALL_KINETIC, _POLE = NAMES.index("ball_kinetic") + 1, len(NAMES) + 1


def account(rows, kinetic0):
    """The energy account at the largest compression and at the end, and the pole trace."""
    h = np.array(rows)
    k = int(np.argmin(h[:, _BALL_KINETIC]))
    low = int(np.argmin(h[:, _POLE]))
    return {"at_largest_compression": {n: h[k, j + 1] / kinetic0 for j, n in enumerate(NAMES)},
            "at_end": {n: h[-1, j + 1] / kinetic0 for j, n in enumerate(NAMES)},
            "t_largest_compression_us": h[k, 0] * 1e6,
            "pole_height": {"start": h[0, _POLE], "at_largest_compression": h[k, _POLE],
                            "lowest": h[low, _POLE], "t_lowest_us": h[low, 0] * 1e6},
            "pole_stress_GPa": h[:, _POLE + 1].max() / 1e9,
            "cell_stress_GPa": h[:, _POLE + 2].max() / 1e9}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=12, help="particles across the ball")
    parser.add_argument("--ratio", type=float, default=1.0, help="block cell / spacing")
    parser.add_argument("--hourglass", type=float, default=DEFAULT_HOURGLASS,
                        help="the block's viscous hourglass coefficient")
    parser.add_argument("--hourglass-stiffness", type=hourglass_stiffness_arg, default=0.0,
                        help="the block's stiffness hourglass coefficient, or 'elastic'")
    parser.add_argument("--alpha", type=float, default=DEFAULT_ALPHA,
                        help="the ball's artificial viscosity alpha (beta = 2 alpha)")
    parser.add_argument("--runs", nargs="+", default=["cell", "particles"],
                        choices=["cell", "particles", "feet", "plain-hybrid",
                                 "master-slave"],
                        help="virtual stresses of the matching coupling, its transfer "
                             "at the particles' feet (transfer='foot'), or a baseline")
    args = parser.parse_args(argv)
    spacing = 2.0 * HERTZ_RADIUS / args.n
    summary = {"n": args.n, "ratio": args.ratio, "hourglass": args.hourglass,
               "hourglass_stiffness": args.hourglass_stiffness, "alpha": args.alpha}
    scene = {"hourglass": args.hourglass, "hourglass_stiffness": args.hourglass_stiffness,
             "particle_options": {"alpha": args.alpha, "beta": 2.0 * args.alpha}}
    for run in args.runs:
        probe = ContactProbe(spacing)
        if run in ("plain-hybrid", "master-slave"):
            r = hertz_impact(run, args.n, ratio=args.ratio, probe=probe, **scene)
        else:
            options = {"transfer": "foot"} if run == "feet" else {"virtual_stress": run}
            r = hertz_impact("matching", args.n, ratio=args.ratio, **scene,
                             coupling_options=options, probe=probe)
        kinetic0 = probe.rows[0][1] + probe.rows[0][_BALL_KINETIC]
        a = account(probe.rows, kinetic0)
        a.update({key: r[key] for key in ("t_c_us", "t_c_error", "F_max_N", "F_max_error",
                                          "restitution", "interface_heat", "penetrations",
                                          "wall_time")})
        summary[run] = a
        print(f"{run}: t_c {r['t_c_us']:.2f} us (error {r['t_c_error']:.2%}),"
              f" F_max {r['F_max_N']:.0f} N (error {r['F_max_error']:.2%}),"
              f" restitution {r['restitution']:.3f}, "
              f"to the cells {r['interface_heat']:+.3f}, wall {r['wall_time']:.1f} s")
        for when in ("at_largest_compression", "at_end"):
            print(f"  {when:23s} " + "  ".join(f"{n} {v:.3f}" for n, v in a[when].items()))
        pole = a["pole_height"]
        print(f"  pole particle height / spacing: {pole['start']:.3f} at start, "
              f"{pole['at_largest_compression']:.3f} at the largest compression "
              f"({a['t_largest_compression_us']:.2f} us), lowest {pole['lowest']:.3f} at "
              f"{pole['t_lowest_us']:.2f} us; its largest compressive stress "
              f"{a['pole_stress_GPa']:.2f} GPa, the cell under it {a['cell_stress_GPa']:.2f} GPa")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
