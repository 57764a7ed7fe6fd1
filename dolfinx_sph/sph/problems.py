"""Set-ups of the SPH verification problems (importable by tests, MPI tests, benchmarks).

Each function returns a :class:`Setup`: the particles, the material table and the solver
options, so that a caller may decompose the particles (MPI) before building the solver.
References: docs/sph.md and /shared/reference/verification.md (sections 1, 3, 4).
"""

import time
from dataclasses import dataclass, field

import numpy as np

from ..materials import Elastic, IdealGasEOS, LinearEOS, Material, MaterialTable
from .neighbours import neighbour_pairs
from .particles import FLAG_FIXED, box, from_points, merge, ring
from .solver import ArtificialStress, SPHSolver
from .symmetry import SymmetryPlane

#: Sod shock tube (Toro 2009, test 1), reference values at t = 0.2 (verification.md §3).
SOD = {"gamma": 1.4, "rho_l": 1.0, "p_l": 1.0, "rho_r": 0.125, "p_r": 0.1, "x0": 0.5,
       "t": 0.2, "p_star": 0.30313, "u_star": 0.92745, "rho_star_l": 0.42632,
       "rho_star_r": 0.26557, "x_contact": 0.6855, "x_shock": 0.8504,
       "x_head": 0.2634, "x_tail": 0.4859}
#: Noh problem (Noh 1987; LLNL Spheral test suite): shock at r = t/3, post-shock density
#: 4, 16, 64 in 1, 2, 3-D for gamma 5/3, rho0 1, inflow speed 1.
NOH = {"gamma": 5.0 / 3.0, "rho0": 1.0, "u0": 1.0, "shock_speed": 1.0 / 3.0,
       "rho_post": {1: 4.0, 2: 16.0, 3: 64.0}}
#: Colliding rubber rings (Gray, Monaghan & Swift 2001): radii 3 and 4 (scaled here to
#: 0.03 m and 0.04 m), speed 0.059 c0 each, G = 0.22 rho0 c0^2, artificial stress 0.3, 4.
RINGS = {"r_inner": 0.03, "r_outer": 0.04, "speed_factor": 0.059, "G_factor": 0.22,
         "epsilon": 0.3, "n": 4}
#: Density and bulk sound speed chosen for the rings (the paper is non-dimensional):
#: a rubber-like density and a low bulk sound speed; only ratios matter.
RINGS_RHO0 = 1200.0
RINGS_C0 = 100.0


@dataclass
class Setup:
    """A verification set-up.

    Attributes:
        particles: ParticleSet.
        table: MaterialTable.
        options: keyword options of SPHSolver.
        t_end: end time, s.
        info: problem constants (spacings, bodies, ...).
    """

    particles: object
    table: object
    options: dict
    t_end: float
    info: dict = field(default_factory=dict)

    def solver(self, **overrides):
        """An SPHSolver on the set-up's particles with its options (overridden)."""
        opts = dict(self.options)
        opts.update(overrides)
        return SPHSolver(self.particles, self.table, **opts)


def _gas_table(gamma):
    return MaterialTable([Material("ideal gas", 1.0, IdealGasEOS(gamma),
                                   source="verification problem gas")])


def sod_shock_tube(*, n_left=400, eta=1.3, n_wall=4, kernel="cubic_spline"):
    """1-D Sod tube on [0, 1], equal-mass particles, fixed wall particles at both ends.

    Args:
        n_left: particles in the left half (the right half gets n_left/8).
        eta: h / dx.
        n_wall: layers of fixed wall particles beyond each end.
        kernel: kernel name.
    """
    s = SOD
    g = s["gamma"]
    dxl = s["x0"] / n_left
    dxr = dxl * s["rho_l"] / s["rho_r"]
    el = s["p_l"] / ((g - 1.0) * s["rho_l"])
    er = s["p_r"] / ((g - 1.0) * s["rho_r"])
    left = box([0.0], [s["x0"]], dxl, s["rho_l"], eta=eta, e0=el)
    right = box([s["x0"]], [1.0], dxr, s["rho_r"], eta=eta, e0=er)
    kw = dict(eta=eta, flags=FLAG_FIXED, body=1)
    wall_l = from_points(-(np.arange(n_wall)[:, None] + 0.5) * dxl, dxl, s["rho_l"], e0=el,
                         **kw)
    wall_r = from_points(1.0 + (np.arange(n_wall)[:, None] + 0.5) * dxr, dxr, s["rho_r"],
                         e0=er, **kw)
    ps = merge(left, right, wall_l, wall_r)
    return Setup(ps, _gas_table(g),
                 dict(kernel=kernel, alpha=1.0, beta=2.0, evolve_h=True, density="summation"),
                 s["t"],
                 dict(dx_left=dxl, dx_right=dxr))


def noh_1d(*, n=200, eta=1.3, t_end=0.6, kernel="cubic_spline"):
    """1-D Noh problem on [-1, 1]: u = -sign(x), rho 1, e = 0, gamma 5/3.

    Options: summation density with constant h (h/dx grows to 4 eta in the shocked gas),
    viscosity alpha 1, beta 2 and Price's conductivity 1. With the exact pair-work energy
    (docs/sph.md) the wall heating stays within a few dx of the origin.

    Args:
        n: number of particles.
        eta: h / dx.
        t_end: end time (shock at t_end/3).
        kernel: kernel name.
    """
    dx = 2.0 / n
    ps = box([-1.0], [1.0], dx, NOH["rho0"], eta=eta)
    ps.v[:, 0] = -NOH["u0"] * np.sign(ps.x[:, 0])
    return Setup(ps, _gas_table(NOH["gamma"]),
                 dict(kernel=kernel, alpha=1.0, beta=2.0, density="summation",
                      conductivity=1.0), t_end, dict(dx=dx))


def noh_2d(*, dx=0.005, eta=1.2, t_end=0.6, kernel="cubic_spline"):
    """2-D (cylindrical) Noh problem on the disk r < 1: u = -u0 r/|r|, rho 1, e = 0,
    gamma 5/3; shock at r = t/3, rho 16 behind it, rho0 (1 + u0 t / r) ahead of it.

    The quarter x, y > 0 between two symmetry planes, of concentric particle circles
    (:func:`.particles.ring`, sector pi/2: none on the planes); the options of
    :func:`noh_1d`. The shocked gas's density converges at first order in dx: 15.1 at
    dx = 0.01 and 15.6 at 0.005 over 0.1 < r < t/3 - 2h at t = 0.6 (docs/sph.md).

    Args:
        dx: spacing of the particle circles.
        eta: h / dx.
        t_end: end time (shock at t_end/3).
        kernel: kernel name.
    """
    ps = ring([0.0, 0.0], 0.0, 1.0, dx, NOH["rho0"], sector=0.5 * np.pi, eta=eta)
    ps.v[:] = -NOH["u0"] * ps.x / np.linalg.norm(ps.x, axis=1)[:, None]
    return Setup(ps, _gas_table(NOH["gamma"]),
                 dict(kernel=kernel, alpha=1.0, beta=2.0, density="summation",
                      conductivity=1.0,
                      symmetry=(SymmetryPlane(axis=0), SymmetryPlane(axis=1))),
                 t_end, dict(dx=dx))


def elastic_table(rho0, K, G, name="elastic solid"):
    """Table of one hypoelastic material with linear EOS p = K (rho/rho0 - 1)."""
    return MaterialTable([Material(name, rho0, LinearEOS(K), Elastic(G),
                                   source="verification set-up")])


def elastic_bar_1d(*, n=100, length=1.0, rho0=2700.0, K=68.6e9, G=26.3e9, v_piston=1.0,
                   eta=2.0, n_piston=4):
    """1-D elastic bar (uniaxial strain) pushed by a piston of fixed particles at x < 0.

    The compression front travels at ``c_p = sqrt((K + 4G/3)/rho)``. h/dx = 2 by default: on a
    1-D lattice the cubic spline's gradient is then exact (sum_j V_j x_ji W'_ij = 1 to
    round-off), while at h/dx = 1.3 it is 2.2 % too large and so is the wave speed. Default
    constants: aluminium, E 70 GPa, nu 0.33, rho 2700 (verification.md §2).
    """
    dx = length / n
    bar = box([0.0], [length], dx, rho0, eta=eta)
    piston = from_points(-(np.arange(n_piston)[:, None] + 0.5) * dx, dx, rho0, eta=eta,
                         velocity=[v_piston], flags=FLAG_FIXED, body=1)
    ps = merge(bar, piston)
    cp = float(np.sqrt((K + 4.0 * G / 3.0) / rho0))
    return Setup(ps, elastic_table(rho0, K, G), dict(alpha=1.0, beta=2.0),
                 0.8 * length / cp, dict(dx=dx, c_p=cp, v_piston=v_piston))


def two_blocks_2d(*, n=10, rho0=1000.0, K=1.0e7, G=4.0e6, speed_factor=0.02, eta=1.3,
                  gap_dx=2.0):
    """Two identical elastic square blocks (2-D) approaching each other, free in space.

    Args:
        n: particles per block edge (block edge 1 cm).
        rho0, K, G: density and elastic moduli.
        speed_factor: each block's speed over the bulk sound speed.
        eta: h / dx.
        gap_dx: initial gap between the blocks in particle spacings.
    """
    size = 0.01
    dx = size / n
    c0 = float(np.sqrt(K / rho0))
    v = speed_factor * c0
    a = box([-size - 0.5 * gap_dx * dx, 0.0], [-0.5 * gap_dx * dx, size], dx, rho0, eta=eta,
            velocity=[v, 0.0], body=0)
    b = box([0.5 * gap_dx * dx, 0.0], [size + 0.5 * gap_dx * dx, size], dx, rho0, eta=eta,
            velocity=[-v, 0.0], body=1)
    ps = merge(a, b)
    cl = float(np.sqrt((K + 4.0 * G / 3.0) / rho0))
    # contact lasts about two transit times of the longitudinal wave through a block
    t_end = gap_dx * dx / (2 * v) + 3.0 * size / cl
    return Setup(ps, elastic_table(rho0, K, G), dict(alpha=1.0, beta=2.0), t_end,
                 dict(dx=dx, speed=v))


def rubber_rings(*, dx=1.0e-3, eta=1.5, artificial=True, kernel="cubic_spline",
                 gap_dx=4.0, t_end=None):
    """Two colliding rubber rings (Gray, Monaghan & Swift 2001), 2-D plane strain.

    Args:
        dx: particle spacing, m (ring thickness 0.01 m).
        eta: h / dx (1.5 as in the benchmark).
        artificial: use Monaghan's artificial stress (epsilon 0.3, n 4).
        kernel: kernel name.
        gap_dx: gap between the rings' outer radii in particle spacings.
        t_end: end time (default: long enough for the rings to bounce apart).
    """
    r = RINGS
    rho0, c0 = RINGS_RHO0, RINGS_C0
    K = rho0 * c0 * c0
    G = r["G_factor"] * rho0 * c0 * c0
    v = r["speed_factor"] * c0
    xc = r["r_outer"] + 0.5 * gap_dx * dx
    a = ring([-xc, 0.0], r["r_inner"], r["r_outer"], dx, rho0, eta=eta, velocity=[v, 0.0],
             body=0)
    b = ring([xc, 0.0], r["r_inner"], r["r_outer"], dx, rho0, eta=eta, velocity=[-v, 0.0],
             body=1)
    ps = merge(a, b)
    options = dict(kernel=kernel, alpha=1.0, beta=1.0)
    if artificial:
        options["artificial_stress"] = ArtificialStress(epsilon=r["epsilon"], n=r["n"])
    if t_end is None:
        t_end = 2.0 * r["r_outer"] / c0 * 4.0
    return Setup(ps, elastic_table(rho0, K, G, name="rubber (rings proxy)"), options,
                 t_end, dict(dx=dx, speed=v, c0=c0))


def connected_parts_per_body(ps, offsets, indices):
    """Number of connected sets of neighbours (same body only) in each body.

    A body that fractured or clumped into pieces has more than one; a body held together
    by its neighbour links has one.

    Args:
        ps: ParticleSet.
        offsets, indices: gather-form neighbour lists of all its particles
            (:func:`~dolfinx_sph.sph.neighbour_pairs`).

    Returns:
        list of int, one per body id in increasing order.
    """
    label = np.full(ps.n, -1)
    count = 0
    for start in range(ps.n):
        if label[start] >= 0:
            continue
        label[start] = count
        stack = [start]
        while stack:
            i = stack.pop()
            for j in indices[offsets[i]:offsets[i + 1]]:
                if label[j] < 0 and ps.body[j] == ps.body[i]:
                    label[j] = count
                    stack.append(j)
        count += 1
    return [int(np.unique(label[ps.body == b]).shape[0]) for b in np.unique(ps.body)]


def neighbour_sets(ps):
    """Global ids of each particle's neighbours (gid -> set) and the CSR lists."""
    off, ind = neighbour_pairs(ps.x, ps.h)
    return {int(ps.gid[i]): set(ps.gid[ind[off[i]:off[i + 1]]].tolist())
            for i in range(ps.n)}, (off, ind)


def run_rubber_rings(**options):
    """Run :func:`rubber_rings` (its keyword options) to its end time and measure it.

    Returns:
        dict: solver, v0 (initial mean x velocity of each ring), energy_error (largest
        |E(t) - E(0)| / E(0), kinetic + internal), kept (the smallest fraction of its
        initial neighbours any particle keeps), parts (connected parts of each ring),
        rebound (mean of -v/v0 of the two rings), wall (s), steps.
    """
    setup = rubber_rings(**options)
    solver = setup.solver()
    ps = solver.ps
    initial, _ = neighbour_sets(ps)
    v0 = [float(ps.v[ps.body == b, 0].mean()) for b in (0, 1)]
    e0 = solver.kinetic_energy() + solver.internal_energy()
    worst = [0.0]

    def energy(sol):
        e = sol.kinetic_energy() + sol.internal_energy()
        worst[0] = max(worst[0], abs(e - e0) / e0)

    start = time.perf_counter()
    steps = solver.run(setup.t_end, callback=energy)
    wall = time.perf_counter() - start
    ps = solver.ps
    final, (off, ind) = neighbour_sets(ps)
    kept = min(len(final[g] & nb) / len(nb) for g, nb in initial.items())
    v = [float(ps.v[ps.body == b, 0].mean()) for b in (0, 1)]
    return {"solver": solver, "v0": v0, "energy_error": worst[0], "kept": kept,
            "parts": connected_parts_per_body(ps, off, ind),
            "rebound": -0.5 * (v[0] / v0[0] + v[1] / v0[1]), "wall": wall, "steps": steps}
