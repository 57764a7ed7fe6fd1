"""SPHSolver: neighbour list, rate passes and the central-difference (leapfrog) step.

One step of length dt, in the same central-difference form as the FE solid (so one dt
drives both)::

    compute_forces()     a_n from (x_n, sigma_n), viscosity with v_{n-1/2}
    kick_drift(dt)       v_{n+1/2} = v_{n-1/2} + dt a_n ;  x_{n+1} = x_n + dt v_{n+1/2}
    update_material(dt)  L, drho/dt from v_{n+1/2} at x_{n+1}; rho, e (volumetric and
                         viscous work), h; then update_points() -> S, p, c at n+1

``step(dt)`` runs the three in this order; an outer loop interleaves the FE solid and the
coupling between them (and the MPI layer refreshes ghosts: positions and velocities after
``kick_drift``, material state after ``update_material``). Stages a scene does not need
are not run: without strength no velocity gradient is assembled (only the density rate),
without artificial stress its tensor and pair term are skipped, XSPH and h evolution are
off unless asked for.
"""

import contextlib
import logging
import math
import time
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .._jit import chunk_range, claim, parallel_and_serial, run_claimed, runs_serial
from ..materials import eos_update, update_points
from ..materials.layout import KIND_STRENGTH, P_G, P_RHO0, STRENGTH_NONE
from . import half_pairs
from .equations import (consistency_scale, density_sum, force_pass, material_pass,
                        stress_terms, summation_density, symmetric_size)
from .kernels import SUPPORT, kernel_code, shape
from .neighbours import (FILTER, VerletList, cell_sort_order, cross_pairs, neighbour_pairs,
                         restrict_columns, transpose_csr)
from .particles import FLAG_FIXED
from .symmetry import Images, check_planes

logger = logging.getLogger(__name__)

#: Courant number of the default time step (Monaghan 1992 uses 0.3 with viscosity).
DEFAULT_CFL = 0.3
#: The density forms of SPHSolver(density=...).
DENSITY_FORMS = ("continuity", "continuity_volume", "summation")
#: Factor of the acceleration criterion dt <= ACCEL_FACTOR sqrt(h/|a|) (Monaghan 1992).
ACCEL_FACTOR = 0.25
#: Default artificial viscosity coefficients (Monaghan 1992 for shocks: 1 and 2).
DEFAULT_ALPHA = 1.0
DEFAULT_BETA = 2.0
#: Two particles of different bodies closer than this fraction of dx at start overlap.
OVERLAP_FRACTION = 0.5
#: Bounds of the factor on a particle's source pairs that makes its kernel sum consistent
#: (Sources(consistent=True)). On a lattice the factors are 0.78-1.05 (L/dx = 0.25, 0.5);
#: in a disordered, strongly compressed front they stray, and with (0.5, 2) the stability
#: matrix's 6 km/s steel impact let 2 particles into the cells (benchmarks/stability.py).
CONSISTENCY_BOUNDS = (0.75, 1.25)


def _kick_drift_form(n, flags, acc, xsph, use_xsph, dt_kick, dt, v, x):
    """v += dt_kick a for the free particles, then x += dt v (+ their XSPH correction),
    for i < n (in place; fixed particles keep their velocity and drift with it)."""
    dim = x.shape[1]
    for i in prange(n):
        free = (flags[i] & FLAG_FIXED) == 0
        for a in range(dim):
            if free:
                v[i, a] += dt_kick * acc[i, a]
            if use_xsph and free:
                x[i, a] += dt * (v[i, a] + xsph[i, a])
            else:
                x[i, a] += dt * v[i, a]


_kick_drift_threads, _kick_drift_serial = parallel_and_serial(_kick_drift_form)


def kick_drift_points(n, flags, acc, xsph, use_xsph, dt_kick, dt, v, x):
    """:func:`_kick_drift_form` on numba's threads, or on one below
    :func:`dolfinx_sph._jit.runs_serial`'s size (a thread wake-up costs more)."""
    kick = _kick_drift_serial if runs_serial(n, x.shape[1]) else _kick_drift_threads
    kick(n, flags, acc, xsph, use_xsph, dt_kick, dt, v, x)


def _stable_step_form(threads, n_chunks, n, h, c, rho, v, acc, mat, shear):
    """(min h/(c_L + |v|), min sqrt(h/|a|) over |a| > 0) of the first n points, with
    c_L = sqrt(c^2 + 4 G/(3 rho)) and G = shear[mat]; the first is NaN when a point's
    speeds are. One pass without temporaries (the numpy form cost 4 % of a 3-D step), in
    n_chunks claimed chunks (minima: the same whichever thread takes which)."""
    partial = np.empty((n_chunks, 2))
    claimed = np.zeros(1, dtype=np.int64)
    for _thread in prange(min(threads, n_chunks)):
        while True:
            chunk = claim(claimed, 0)
            if chunk >= n_chunks:
                break
            dt_speed = np.inf
            dt_accel = np.inf
            start, stop = chunk_range(chunk, n, n_chunks)
            for i in range(start, stop):
                vv = 0.0
                aa = 0.0
                for a in range(v.shape[1]):
                    vv += v[i, a] * v[i, a]
                    aa += acc[i, a] * acc[i, a]
                cl = math.sqrt(c[i] * c[i] + 4.0 * shear[mat[i]] / (3.0 * rho[i]))
                step = h[i] / max(cl + math.sqrt(vv), 1e-300)
                if step != step:
                    dt_speed = np.nan
                    break
                dt_speed = min(dt_speed, step)
                if aa > 0.0:
                    dt_accel = min(dt_accel, math.sqrt(h[i] / math.sqrt(aa)))
            partial[chunk, 0] = dt_speed
            partial[chunk, 1] = dt_accel
    dt_speed = np.inf
    dt_accel = np.inf
    for chunk in range(n_chunks):
        if partial[chunk, 0] != partial[chunk, 0]:
            return np.nan, dt_accel
        dt_speed = min(dt_speed, partial[chunk, 0])
        dt_accel = min(dt_accel, partial[chunk, 1])
    return dt_speed, dt_accel


_stable_step_threads, _stable_step_serial = parallel_and_serial(_stable_step_form)


def stable_step_bounds(n, h, c, rho, v, acc, mat, shear):
    """:func:`_stable_step_form` through :func:`dolfinx_sph._jit.run_claimed`."""
    return run_claimed((_stable_step_threads, _stable_step_serial), n, v.shape[1],
                       n, h, c, rho, v, acc, mat, shear)


class ArtificialStress:
    """Monaghan's artificial stress against the tensile instability.

    Args:
        epsilon: strength (0.3 in Gray, Monaghan & Swift 2001).
        n: exponent of f_ij = W(r_ij)/W(dp) (4 in the same paper).
    """

    def __init__(self, *, epsilon=0.3, n=4):
        if epsilon <= 0.0 or int(n) != n or n < 1:
            raise ValueError("ArtificialStress: need epsilon > 0 and an integer n >= 1 "
                             "(e.g. epsilon=0.3, n=4)")
        self.epsilon = float(epsilon)
        self.n = int(n)


def coulomb_coefficient(friction, *, allow_none=False):
    """``friction`` as a float (None kept where ``allow_none``: the pairs' shear passes
    whole).

    Raises:
        ValueError: it is negative or not finite.
    """
    if friction is None and allow_none:
        return None
    value = float(friction)
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"friction = {friction!r}: the Coulomb coefficient must be a "
                         "finite number >= 0 (0: frictionless"
                         + ("; None: the pairs' shear passes whole)" if allow_none else ")"))
    return value


@njit(inline="always")
def reference_spacing(m, mat, params, i, dim):
    """(m_i / rho0_i)^(1/dim): particle i's spacing at its material's reference density,
    m (fixed, so that a compressed particle in contact stays in contact)."""
    return (m[i] / params[mat[i], P_RHO0]) ** (1.0 / dim)


@njit(cache=True)
def gate_pairs(off, ind, x, m, mat, params, face, normal, reach):
    """The pairs (i, j) of a CSR list of particles (rows) with sources (columns) whose
    particle's height (x_i - face_j) . normal_j is below ``reach`` times its
    :func:`reference_spacing`, in their order. One pass: numpy's gathers,
    einsum and bincount took 0.18 ms a call on the Hertz contact (cProfile)."""
    dim = normal.shape[1]
    n_rows = off.shape[0] - 1
    out_off = np.zeros(n_rows + 1, dtype=np.int64)
    out_ind = np.empty(ind.shape[0], dtype=np.int64)
    count = 0
    for i in range(n_rows):
        out_off[i + 1] = count
        if off[i] == off[i + 1]:
            continue  # the spacing (a power) only for particles with sources: most have none
        limit = reach * reference_spacing(m, mat, params, i, dim)
        for k in range(off[i], off[i + 1]):
            j = ind[k]
            height = 0.0
            for d in range(dim):
                height += (x[i, d] - face[j, d]) * normal[j, d]
            if height < limit:
                out_ind[count] = j
                count += 1
        out_off[i + 1] = count
    return out_off, out_ind[:count].copy()


def _row_sums(off, ind, values):
    """(rows, dim) the sum of values[ind] over each row of the CSR pairs (off, ind)."""
    rows = np.repeat(np.arange(len(off) - 1), np.diff(off))
    out = np.zeros((len(off) - 1, values.shape[1]))  # (a bincount of nothing is integer)
    for d in range(values.shape[1]):
        out[:, d] = np.bincount(rows, weights=values[ind, d], minlength=len(off) - 1)
    return out


def _paired_rows(sources, off):
    """The owned particles with pairs (off: CSR offsets) when ``sources`` has a frame,
    else None (nothing to shift)."""
    return np.flatnonzero(np.diff(off)) if sources.frame is not None else None


@contextlib.contextmanager
def _framed(sources, rows, x, v, vs):
    """(particle velocities, source velocities) for the pairs with ``sources``: v and vs
    as they are, or with a frame (Sources.frame) the velocities of the paired particles
    ``rows`` made relative to the frame at their positions x and the sources at rest in
    it. Those rows are shifted in place (O(paired particles), not a copy of v) and put
    back bit for bit when the block ends."""
    if rows is None or sources is None or sources.frame is None:
        yield v, vs
        return
    kept = v[rows]
    v[rows] -= sources.frame(x[rows])
    try:
        yield v, np.zeros_like(vs)
    finally:
        v[rows] = kept


class Sources:
    """Extra source particles (e.g. FE virtual particles) for one rate evaluation.

    Sources are neighbours of the owned particles but get no rates; the force the owned
    particles exert on each source is returned as its exact reaction. Sources do not
    interact with each other.

    Args:
        x, v: (Ns, dim) position and velocity.
        m, rho, h, c: (Ns,) mass, density, smoothing length, sound speed.
        p: (Ns,) pressure; S: (Ns, 3, 3) deviatoric stress (default 0).
        want_energy: the material update also fills :attr:`energy` (J/kg): the sources'
            own half of the step's pair work, which a real particle in their place would
            have taken as internal energy (a coupling gives it to the body the sources
            stand for).
        normal: (Ns, dim) outward unit normal of the body surface each source lies
            behind (for ``face`` and ``consistent``).
        face: (Ns, dim) a point of that surface, for contact: a particle then pairs with a
            source only while its own volume reaches the surface, its height
            (x_i - face) . normal below ``reach`` times its reference spacing
            (m_i / rho0_i)^(1/dim). Without it every pair within the kernel support acts
            (tied). A zero normal never gates.
        reach: see face (a coupling's contact reach, e.g. one half).
        consistent: scale each particle's source pairs by the factor lambda_i that makes
            the normal part of its kernel sum vanish: with g_real, g_src the sums
            sum_j V_j grad_i W_ij over its particle and its source neighbours and n_i the
            mean normal of its sources, lambda_i = -(g_real . n_i) / (g_src . n_i), within
            CONSISTENCY_BOUNDS. A uniform stress is then an equilibrium of the interface
            particles also when the sources sample the body on a finer lattice than the
            particles (FE cells finer than the spacing: 1 source per cell); on matching
            lattices lambda_i = 1. The factor scales the stress part of the pair on both
            sides (not the artificial viscosity, which damps approach), so momentum and the
            pair work stay exact. Needs ``normal``.
        friction: Coulomb coefficient mu >= 0 of a contact, or None (the pairs' shear
            passes whole). With mu, the tangential part (across the mean normal n_i of
            its sources) of each particle's resultant from its sources is capped at mu
            times its normal part, which may not pull (compression only): the part cut
            off is taken from the particle and given back to its sources in equal shares
            (momentum exact), and its work on their relative motion goes to the internal
            energies, half on each side (the pair work's split), so the energy balance
            still closes. Needs ``normal``.
        frame: None (the sources move with their own ``v``), or a callable that takes
            (n, dim) particle positions and returns (n, dim) velocities: in the pair terms
            of a particle at such a position every source moves with that velocity (e.g.
            the velocity of the body's face under the particle). The pair terms depend on
            velocity differences only, so the particle's own velocity is taken relative
            to it and the sources' as zero. A coupling that returns each particle's
            resultant from its sources (:attr:`SPHSolver.source_resultant`) to that same
            point keeps the interface power exact. Not with ``friction``.
    """

    def __init__(self, x, v, m, rho, h, c, p, S=None, *, want_energy=False, face=None,
                 normal=None, reach=0.5, consistent=False, friction=None, frame=None):
        self.x = np.ascontiguousarray(x, dtype=np.float64)
        n, dim = self.x.shape
        self.v = np.ascontiguousarray(v, dtype=np.float64).reshape(n, dim)
        self.m = np.ascontiguousarray(m, dtype=np.float64).reshape(n)
        self.rho = np.ascontiguousarray(rho, dtype=np.float64).reshape(n)
        self.h = np.ascontiguousarray(h, dtype=np.float64).reshape(n)
        self.c = np.ascontiguousarray(c, dtype=np.float64).reshape(n)
        self.p = np.ascontiguousarray(p, dtype=np.float64).reshape(n)
        self.S = (np.zeros((n, 3, 3)) if S is None
                  else np.ascontiguousarray(S, dtype=np.float64).reshape(n, 3, 3))
        self.e = np.zeros(n)  # conductivity is not applied to source pairs
        self.energy = np.zeros(n) if want_energy else None
        #: The Sources of the last force pass that these are the moved copy of (same
        #: sources, same order), or None: with it the pair work is exact.
        self.previous = None
        #: (Sources, rows): these are those sources' rows (distinct), unchanged, or None.
        #: A pass with them right after one with those (contact mode dropping the sources
        #: that pull) filters that pass's pairs instead of searching again.
        self.subset_of = None
        if normal is None and (face is not None or consistent or friction is not None):
            raise ValueError("Sources: face (contact), consistent and friction need the "
                             "normal of the surface behind each source: pass normal too")
        self.face = None if face is None else np.ascontiguousarray(face, dtype=np.float64)
        self.normal = (None if normal is None
                       else np.ascontiguousarray(normal, dtype=np.float64))
        self.reach = float(reach)
        self.consistent = bool(consistent)
        self.friction = coulomb_coefficient(friction, allow_none=True)
        if frame is not None and not callable(frame):
            raise ValueError("Sources: frame must be a callable (positions -> velocities) "
                             "or None")
        if frame is not None and self.friction is not None:
            raise ValueError("Sources: frame and friction cannot be combined: the Coulomb "
                             "cap acts on the sources' own velocities; drop one")
        self.frame = frame
        if n and ((self.m <= 0).any() or (self.rho <= 0).any() or (self.h <= 0).any()):
            raise ValueError("Sources: every source needs m > 0, rho > 0 and h > 0")

    def __len__(self):
        return self.x.shape[0]


class _SourcePairs(NamedTuple):
    """The source pairs of a force pass, kept for the material pass at its positions: the
    sources, their pairs from the particles (off, ind) and from the sources (off_t, ind_t:
    the transpose) after the contact gate, and the consistency factors (None: all 1)."""

    sources: object
    off: np.ndarray
    ind: np.ndarray
    off_t: np.ndarray
    ind_t: np.ndarray
    scale: object


def checkpoint_particles(data):
    """The owned particles' fields, with their accelerations under "acc", of a
    :meth:`SPHSolver.checkpoint_state`."""
    fields = {name[len("particle_"):]: arr for name, arr in data.items()
              if name.startswith("particle_")}
    fields["acc"] = data["acc"]
    return fields


class SPHSolver:
    """Explicit SPH solver on a ParticleSet (serial; ghosts supplied by the MPI layer).

    Args:
        particles: ParticleSet (owned first, ghosts after).
        table: dolfinx_sph.materials.MaterialTable the particles' ``mat`` ids refer to.
        kernel: 'cubic_spline' or 'wendland_c2'.
        alpha, beta: artificial viscosity coefficients (0, 0 switches it off).
        artificial_stress: None or ArtificialStress.
        xsph: XSPH coefficient (0: off; 0.5 is usual).
        conductivity: artificial conductivity coefficient alpha_u (0: off; 1 for gas
            shocks, Price 2008). Not applied to pairs with sources.
        evolve_h: evolve h with density, h = h_0 (rho_0/rho)^(1/d).
        h_max: with evolve_h, the largest h, m (None: no bound). Gas expanding into
            vacuum (detonation products venting) would otherwise grow h without limit;
            a particle whose support spans a denser region takes that region's density
            rate (sum_j m_j v_ij . grad W) and can reach a negative density. The usual
            bound of explicit codes (LS-DYNA's CONTROL_SPH HMAX, a factor on the initial h).
        density: 'continuity' (integrate drho/dt = sum_j m_j v_ij . grad W; solids, free
            surfaces), 'continuity_volume' (drho/dt = rho_i sum_j (m_j/rho_j) v_ij . grad W,
            Colagrossi & Landrini, J. Comput. Phys. 191 (2003) 448: a particle far lighter
            than its neighbours, expanded products next to the charge, takes a rate its
            own density bounds instead of theirs) or 'summation' (rho_i = sum_j m_j W_ij
            at the new positions; gas dynamics with large density ratios, where a
            continuity density can run away with evolving h).
        cfl: Courant number of :meth:`stable_dt`.
        skin_factor: Verlet skin as a fraction of the largest h.
        reorder: sort particles by cell at each neighbour-list build (memory locality;
            owned stay before ghosts, global ids follow their particles).
        allow_overlap: only warn (instead of raising) when bodies overlap at start.
        symmetry: sequence of :class:`SymmetryPlane` (mirror particles; serial set-ups:
            the images are made from the particles this solver holds).
        burn: None or a :class:`dolfinx_sph.detonation.ProgrammedBurn` built on these
            particles: the explosive particles' burn fraction is reset to 0, set at t = 0
            and then before every constitutive update (None: no burn work at all).

    Raises:
        ValueError: on bad particles (see ParticleSet.validate) or overlapping bodies.
    """

    #: Keep the kinetic and internal energy at the force pass's instant
    #: (:meth:`energies_at_force_pass`): two O(N) sums a step that only a coupled account
    #: reads; a Simulation with a solid switches it on.
    account_at_force = False

    def __init__(self, particles, table, *, kernel="cubic_spline", alpha=DEFAULT_ALPHA,
                 beta=DEFAULT_BETA, artificial_stress=None, xsph=0.0, evolve_h=False,
                 cfl=DEFAULT_CFL, skin_factor=0.3, reorder=True, allow_overlap=False,
                 density="continuity", conductivity=0.0, symmetry=(), burn=None, h_max=None):
        particles.validate()
        if h_max is not None and not (evolve_h and h_max >= particles.h[:particles.n_owned]
                                      .max(initial=0.0)):
            raise ValueError(f"SPHSolver: h_max = {h_max} needs evolve_h=True and must be at "
                             "least the largest initial h; pass e.g. h_max = 4 x the initial h")
        self.h_max = None if h_max is None else float(h_max)
        self.symmetry = check_planes(symmetry, particles.dim)
        if density not in DENSITY_FORMS:
            raise ValueError(f"SPHSolver: density must be one of {DENSITY_FORMS}, got "
                             f"{density!r}")
        self.summation = density == "summation"
        self._volume_rate = density == "continuity_volume"
        self.ps = particles
        self.table = table
        self.kernel = kernel_code(kernel)
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.art_stress = artificial_stress
        self.xsph = float(xsph)
        self.alpha_u = float(conductivity)
        self.evolve_h = bool(evolve_h)
        self.cfl = float(cfl)
        self.reorder = bool(reorder)
        self.neighbours = VerletList(skin_factor=skin_factor)
        self.has_strength = bool(
            (table.kinds[np.unique(particles.mat[: particles.n_owned]), KIND_STRENGTH]
             != STRENGTH_NONE).any())
        self.time = 0.0
        self.n_steps = 0
        self.last_permutation = None
        self._x_old = None
        self._force_sources = None
        self._v_old = None
        self._images_old = None
        self._old_valid = False
        # acc, de, xsph of the particles alone at the last force pass ((): no source added
        # to them; None: no force pass at the current positions)
        self._particle_rates = None
        self._source_pairs = None  # _SourcePairs of the last force pass
        #: (particles whose shear a Sources.friction capped, sum of the cut forces, N) in
        #: the last force pass
        self.source_friction = (0, 0.0)
        #: (n_owned, dim) force the Sources.friction cap took off each owned particle in
        #: the last force pass (None: no friction); the material pass gives its work back
        self.friction_cut = None
        #: (rows, force): the owned particles with source pairs in the last force pass and
        #: each one's resultant from the sources, N; only for Sources with a ``frame``
        #: (None otherwise)
        self.source_resultant = None
        self._pairs = None  # the force pass's pairs inside the support (PairRecord)
        self._pairs_list = None  # the neighbour list they were recorded over
        self._scatter = None  # ScatterBuffers of the half passes
        self._dt_kick = 0.0
        self.timings = {"search": 0.0, "forces": 0.0, "kinematics": 0.0, "material": 0.0}
        #: Seconds of the pair passes with Sources (a coupling's virtual particles: their
        #: search, gate, consistency factors and force and material passes), a part of
        #: ``timings["forces"]`` and ``timings["kinematics"]``.
        self.source_time = 0.0
        self._check_overlap(allow_overlap)
        self.burn = burn
        if burn is not None:  # ghosts too: the first force pass reads their p
            burn.reset(particles, stop=particles.n)
            burn.apply(particles, self.time, stop=particles.n)
        n = particles.n
        self.acc = np.zeros((particles.n_owned, particles.dim))
        self._resize(n)
        # p and c from the EOS at the initial (rho, e)
        eos_update(table.params, table.kinds, particles.mat, particles.rho, particles.e,
                   particles.burn, particles.p, particles.c)

    # --- set-up helpers -------------------------------------------------------------

    def _check_overlap(self, allow):
        ps = self.ps
        n = ps.n_owned
        if np.unique(ps.body[:n]).shape[0] < 2:
            return
        probe = OVERLAP_FRACTION / SUPPORT * ps.h[:n] / ps.eta
        off, ind = neighbour_pairs(ps.x[:n], probe)
        rows = np.repeat(np.arange(n), np.diff(off))
        count = int((ps.body[rows] != ps.body[ind]).sum()) // 2
        if count:
            msg = (f"SPHSolver: {count} particle pairs of different bodies overlap at start "
                   f"(closer than {OVERLAP_FRACTION} dx); move the bodies apart by at least "
                   f"one dx or pass allow_overlap=True")
            if not allow:
                raise ValueError(msg)
            logger.warning(msg)

    def _resize(self, n):
        dim = self.ps.dim
        no = self.ps.n_owned
        # P and R packed (equations.pack_symmetric)
        n_sym = symmetric_size(dim)
        self._P = np.zeros((n, n_sym))
        self._R = np.zeros((n if self.art_stress is not None else 1, n_sym))
        if self.acc.shape[0] != no:
            self.acc = np.zeros((no, dim))
        self._de = np.zeros(no) if self.alpha_u > 0 else np.zeros(1)
        self._work = np.zeros(no)
        self._work_dev = np.zeros(no)
        self._xsph = np.zeros((no, dim)) if self.xsph > 0 else np.zeros((1, dim))
        self._L = np.zeros((no, 3, 3))
        self._drho = np.zeros(no)
        self._old_valid = False  # P and R were reallocated

    def _inv_wdp(self):
        q0 = 1.0 / self.ps.eta
        return 1.0 / shape(self.kernel, self.ps.dim, q0)

    def checkpoint_state(self):
        """Every array and scalar of the owned particles that the next step reads, as a
        flat dict (the neighbour list is rebuilt on restore; the burn's lighting times are
        the scene's, made again when it is built)."""
        ps = self.ps
        no = ps.n_owned
        data = {f"particle_{name}": np.array(arr[:no]) for name, arr in ps.fields().items()}
        data["acc"] = np.array(self.acc)
        unset = [getattr(self, name, None) for name in ("_kinetic_at_force",
                                                        "_internal_at_force")]
        data["scalars"] = np.array([self.time, self.n_steps, self._dt_kick,
                                    *(np.nan if u is None else u for u in unset)])
        return data

    def restore_state(self, data, *, fields=None):
        """Restore what :meth:`checkpoint_state` returned.

        Args:
            data: The dict of :meth:`checkpoint_state`.
            fields: The particles' fields to take instead of the checkpoint's (owned then
                ghosts; the distributed layer's, after it has placed the owned ones), with
                the owned accelerations under "acc".
        """
        ps = self.ps
        if fields is None:
            fields = checkpoint_particles(data)
        n_owned = len(fields["acc"])
        if np.asarray(fields["x"]).shape[1:] != (ps.dim,):
            raise ValueError(f"the checkpoint holds {np.asarray(fields['x']).shape[1]}-D "
                             f"particles and this solver {ps.dim}-D ones: load it into the "
                             "scene that wrote it")
        ps.set_fields(fields, n_owned=n_owned)
        self.acc = np.ascontiguousarray(fields["acc"], dtype=np.float64)
        self._resize(ps.n)
        t, steps, dt_kick, kinetic, internal = data["scalars"]
        self.time, self.n_steps, self._dt_kick = float(t), int(steps), float(dt_kick)
        self._kinetic_at_force = None if np.isnan(kinetic) else float(kinetic)
        self._internal_at_force = None if np.isnan(internal) else float(internal)
        self._x_old = self._v_old = self._images_old = self._force_sources = None
        self._particle_rates = self._source_pairs = self._pairs = self._pairs_list = None
        self.invalidate_neighbours()

    def invalidate_neighbours(self):
        """Force a neighbour-list rebuild (call after ghosts or particles changed)."""
        self.neighbours.invalidate()
        self._old_valid = False

    def rebuild_neighbours(self):
        """Rebuild the neighbour lists now, the particles reordered by cell as at any
        rebuild (between steps; a benchmark times it)."""
        self.invalidate_neighbours()
        self._update_neighbours(True)

    def _update_neighbours(self, check_drift):
        """Rebuild the lists, or filter the half list, if needed (the drift check only
        after particles moved)."""
        ps = self.ps
        if ps.n != self._P.shape[0] or ps.n_owned != self.acc.shape[0]:
            self._resize(ps.n)
        nb = self.neighbours
        if nb.offsets is not None and nb.indices is not None and not check_drift \
                and nb._n_total == ps.n and nb._n_query == ps.n_owned:
            return
        action = nb.action(ps.x, ps.h, ps.n_owned)
        if action is None:
            return
        t0 = time.perf_counter()
        if action == FILTER:
            nb.filter_half(ps.x, ps.h)
        else:
            if self.reorder:
                order = cell_sort_order(ps.x, ps.h, ps.n_owned,
                                        skin=nb.skin_factor * float(ps.h.max()))
                ps.permute(order)
                own = order[: ps.n_owned]
                self.acc = np.ascontiguousarray(self.acc[own])
                self._work = np.ascontiguousarray(self._work[own])
                self._work_dev = np.ascontiguousarray(self._work_dev[own])
                self._L = np.ascontiguousarray(self._L[own])
                self._drho = np.ascontiguousarray(self._drho[own])
                self.last_permutation = order
            nb.build(ps.x, ps.h, ps.n_owned)
        self.timings["search"] += time.perf_counter() - t0

    # --- the three stages -----------------------------------------------------------

    def compute_forces(self, *, sources=None, sources_only=False):
        """Accelerations of the owned particles at the current state (and source reactions).

        The state of the pass (positions, velocities, P = sigma/rho^2, R) is kept for the
        pair work of :meth:`update_material`.

        Args:
            sources: Sources (e.g. FE virtual particles) acting on the particles, or None.
            sources_only: redo only the sources' terms on top of the last pass's particle
                terms (the particles have not moved since: a contact mode that drops some
                sources and computes again).

        Returns:
            (Ns, dim) force on each source (the exact reaction), or None without sources.

        Raises:
            RuntimeError: sources_only without a pass with sources before it.
        """
        self.source_friction, self.friction_cut = (0, 0.0), None
        self.source_resultant = None
        if sources_only:
            return self._redo_source_forces(sources)
        # update_material checked the lists before it evolved h (and an MPI layer refreshes
        # the ghosts' h after it): a grown h needs the check again
        self._update_neighbours(self.evolve_h)
        ps = self.ps
        dim = ps.dim
        t0 = time.perf_counter()
        self._stress_terms()
        use_R, eps, nexp = self._art_stress_options()
        inv_wdp = self._inv_wdp()
        nb = self.neighbours
        viscous = self.alpha > 0.0 or self.beta > 0.0
        # sized to the unfiltered half list: it serves each filter of it until a rebuild
        slots = nb.upper_indices.shape[0]
        if self._pairs is None or not self._pairs.fits(slots, ps.n_owned, viscous):
            self._pairs = half_pairs.PairRecord(slots, ps.n_owned, viscous, ps.n)
        half_pairs.force_pass(
            self.kernel, dim, ps.n_owned, nb.half_offsets, nb.half_indices,
            ps.x, ps.v, ps.m, ps.rho, ps.h, ps.c, self._P, self._R, ps.e, ps.p,
            self.alpha, self.beta, use_R, nexp, inv_wdp, self.xsph, self.alpha_u,
            self.acc, self._de, self._xsph, buffers=self._scatter_buffers(),
            record=self._pairs)
        self._pairs_list = nb.half_indices
        if self.symmetry:
            self._images_old = self._images(ps.x, ps.v)
            self._image_forces(self._images_old, use_R, nexp, inv_wdp)
        reaction = None
        self._force_sources = sources
        # the particles' own terms, for a redo with other sources (sources_only); empty
        # when no source added to them (a rank without sources)
        self._particle_rates = ()
        if sources is not None and len(sources):
            t1 = time.perf_counter()
            self._particle_rates = (self.acc.copy(), self._de.copy(), self._xsph.copy())
            reaction = self._source_forces(sources, use_R, eps, nexp, inv_wdp)
            self.source_time += time.perf_counter() - t1
        self._x_old = ps.x.copy()
        self._v_old = ps.v.copy()
        self._old_valid = True
        self.timings["forces"] += time.perf_counter() - t0
        return reaction

    def _redo_source_forces(self, sources):
        """compute_forces(sources=..., sources_only=True): the kept particle terms plus the
        new sources' terms."""
        if self._particle_rates is None:
            raise RuntimeError("SPHSolver.compute_forces(sources_only=True) needs a "
                               "compute_forces(sources=...) at the same state before it")
        t0 = time.perf_counter()
        if self._particle_rates:
            acc, de, xsph = self._particle_rates
            self.acc[:] = acc
            self._de[:] = de
            self._xsph[:] = xsph
        pairs = self._kept_source_pairs(sources)
        self._force_sources = sources
        reaction = None
        if sources is not None and len(sources):
            use_R, eps, nexp = self._art_stress_options()
            reaction = self._source_forces(sources, use_R, eps, nexp, self._inv_wdp(),
                                           pairs=pairs)
        self.timings["forces"] += time.perf_counter() - t0
        self.source_time += time.perf_counter() - t0
        return reaction

    def _kept_source_pairs(self, sources):
        """The gated pairs of the last force pass restricted to ``sources`` when they are
        a subset of its sources (``Sources.subset_of``), renumbered; else None (search)."""
        kept = self._source_pairs
        parent = getattr(sources, "subset_of", None)
        if parent is None or kept is None or parent[0] is not kept.sources:
            return None
        source, rows = parent
        new_index = np.full(len(source), -1, dtype=np.int64)
        new_index[rows] = np.arange(len(rows))
        return restrict_columns(kept.off, kept.ind, new_index)

    def _art_stress_options(self):
        if self.art_stress is None:
            return False, 0.0, 0
        return True, self.art_stress.epsilon, self.art_stress.n

    def _stress_terms(self):
        """P = sigma/rho^2 and the artificial stress R of all particles at their state."""
        ps = self.ps
        use_R, eps, _ = self._art_stress_options()
        stress_terms(ps.dim, ps.n, ps.p, ps.S, ps.rho, use_R, eps, self._P, self._R)

    def _images(self, x, v):
        """Mirror images of all particles at positions x, velocities v (current P, R)."""
        ps = self.ps
        images = Images(self.symmetry, x, ps.h, SUPPORT * float(ps.h.max()))
        images.set_state(x, v, ps, self._P, self._R)
        return images

    def _image_forces(self, img, use_R, nexp, inv_wdp):
        """Add the forces (and conductivity, XSPH) of the mirror images on owned particles."""
        ps = self.ps
        no = ps.n_owned
        off, ind = cross_pairs(ps.x[:no], ps.h[:no], img.x, img.h)
        force_pass(self.kernel, ps.dim, no, off, ind,
                   ps.x, ps.v, ps.m, ps.rho, ps.h, ps.c, self._P, self._R, ps.e, ps.p,
                   img.x, img.v, img.m, img.rho, img.h, img.c, img.P, img.R, img.e, img.p,
                   self.alpha, self.beta, use_R, nexp, inv_wdp, self.xsph, self.alpha_u,
                   self.acc, self._de, self._xsph, True, False)

    def _source_arrays(self, sources, use_R, eps):
        dim = self.ps.dim
        ns = len(sources)
        Ps = np.zeros((ns, symmetric_size(dim)))
        Rs = np.zeros((ns if use_R else 1, symmetric_size(dim)))
        stress_terms(dim, ns, sources.p, sources.S, sources.rho, use_R, eps, Ps, Rs)
        return Ps, Rs

    def _source_forces(self, s, use_R, eps, nexp, inv_wdp, *, pairs=None):
        """The owned particles' terms with the sources s and the sources' reactions;
        pairs: their gated pairs (off, ind) when known (:meth:`_kept_source_pairs`)."""
        ps = self.ps
        dim = ps.dim
        no = ps.n_owned
        Ps, Rs = self._source_arrays(s, use_R, eps)
        # owned <- sources
        if pairs is None:
            off, ind = cross_pairs(ps.x[:no], ps.h[:no], s.x[:, :dim], s.h)
            off, ind = self._contact_gate(off, ind, ps.x, s)
        else:
            off, ind = pairs
        scale = self._source_scale(ps.x, off, ind, s, s.x[:, :dim])
        acc_before = self.acc.copy() if s.friction is not None else None
        rows = _paired_rows(s, off)
        acc_rows = None if rows is None else self.acc[rows]
        with _framed(s, rows, ps.x, ps.v, s.v) as (v, vs):
            force_pass(self.kernel, dim, no, off, ind,
                       ps.x, v, ps.m, ps.rho, ps.h, ps.c, self._P, self._R, ps.e, ps.p,
                       s.x, vs, s.m, s.rho, s.h, s.c, Ps, Rs, s.e, s.p,
                       self.alpha, self.beta, use_R, nexp, inv_wdp, self.xsph, 0.0,
                       self.acc, self._de, self._xsph, True, False, query_scale=scale)
            # sources <- owned (reaction): the factor of particle j scales its mass in the pair;
            # the same pairs seen from the sources (the pair criterion and the gate are
            # symmetric), kept with the factors for the material pass at these positions
            if acc_before is not None:
                self._coulomb_cap(s, off, ind, self.acc - acc_before)
            if rows is not None:
                self.source_resultant = (rows, ps.m[rows, None] * (self.acc[rows] - acc_rows))
            pairs = _SourcePairs(s, off, ind, *transpose_csr(off, ind, len(s)), scale)
            self._source_pairs = pairs
            force = np.zeros((len(s), dim))
            force_pass(self.kernel, dim, len(s), pairs.off_t, pairs.ind_t,
                       s.x, vs, s.m, s.rho, s.h, s.c, Ps, Rs, s.e, s.p,
                       ps.x, v, ps.m, ps.rho, ps.h, ps.c, self._P, self._R, ps.e, ps.p,
                       self.alpha, self.beta, use_R, nexp, inv_wdp, 0.0, 0.0,
                       force, np.zeros(1), np.zeros((1, dim)), True, True,
                       neighbour_scale=scale)  # its neighbours: owned particles only
        if acc_before is not None:
            _, shares = self._friction_shares(off, ind)
            for d in range(dim):
                force[:, d] += np.bincount(ind, weights=shares[:, d], minlength=len(s))
        return force

    def _coulomb_cap(self, s, off, ind, acc_sources):
        """Coulomb's cap on each owned particle's resultant from its sources
        (Sources.friction), applied to the accelerations in place.

        Args:
            s: the Sources; off, ind: the (gated) pairs of the owned particles with them.
            acc_sources: (n_owned, dim) the acceleration the sources gave each particle.

        Sets :attr:`friction_cut` and :attr:`source_friction`.
        """
        ps = self.ps
        dim = ps.dim
        no = ps.n_owned
        counts = np.diff(off)
        normal = _row_sums(off, ind, s.normal)
        size = np.linalg.norm(normal, axis=1)
        # a particle whose sources' normals cancel (a sharp corner) has no plane to slide on
        ok = size > 1e-6 * np.maximum(counts, 1)
        normal[ok] /= size[ok, None]
        normal[~ok] = 0.0
        force = ps.m[:no, None] * acc_sources[:no]
        push = np.einsum("id,id->i", force, normal)
        shear = force - push[:, None] * normal
        magnitude = np.linalg.norm(shear, axis=1)
        allowed = s.friction * np.maximum(push, 0.0)
        over = ok & (magnitude > allowed)
        cut = np.zeros((no, dim))
        cut[over] = (1.0 - allowed[over] / magnitude[over])[:, None] * shear[over]
        self.acc[:no] -= cut / ps.m[:no, None]
        self.friction_cut = cut
        self.source_friction = (int(np.count_nonzero(over)),
                                float(np.linalg.norm(cut, axis=1).sum()))

    def _friction_shares(self, off, ind):
        """The particle of each source pair (off, ind) and (len(ind), dim) its share of
        that particle's :attr:`friction_cut`: equal shares, the pair's source taking the
        opposite."""
        counts = np.diff(off)
        pair_rows = np.repeat(np.arange(len(counts)), counts)
        return pair_rows, self.friction_cut[pair_rows] / counts[pair_rows, None]

    def _source_scale(self, x, off, ind, s, xs):
        """Factor lambda_i of each owned particle's source pairs (Sources.consistent), or
        None (all 1).

        It scales the pairs' stress terms only (``query_scale`` and ``neighbour_scale`` of
        the passes); the artificial viscosity and XSPH stay unscaled: they damp approach
        and are no kernel-sum matter (scaled down, they let particles through at km/s
        impacts).

        Args:
            x: positions of the particles (owned and ghosts) the pairs are evaluated at.
            off, ind: the (gated) pairs of the owned particles with the sources.
            s, xs: the Sources and the source positions of the pairs.
        """
        if not s.consistent or len(ind) == 0:
            return None
        ps = self.ps
        nb = self.neighbours
        return consistency_scale(self.kernel, ps.dim, off, ind, nb.offsets, nb.indices, x,
                                 ps.h, ps.m, ps.rho, xs, s.m, s.rho, s.h, s.normal,
                                 CONSISTENCY_BOUNDS)

    def _contact_gate(self, off, ind, x, s):
        """The pairs (off, ind) of cross_pairs (rows: the owned particles, columns: the
        sources) that act: all of them, or with ``s.face`` those whose particle's volume
        reaches the surface its source lies behind (:func:`gate_pairs`).

        Args:
            off, ind: CSR pairs.
            x: particle positions the pairs were found at.
            s: the Sources whose face, normal and reach gate them.
        """
        if s.face is None or len(ind) == 0:
            return off, ind
        ps = self.ps
        return gate_pairs(off, ind, x, ps.m, ps.mat, self.table.params, s.face, s.normal,
                          s.reach)

    def kick_drift(self, dt, *, dt_kick=None):
        """v += dt_kick a (free particles); x += dt v (+ XSPH correction); owned only.

        Args:
            dt: time step of the drift, s.
            dt_kick: interval of the kick, s (default dt; a coupled central-difference
                scheme with a varying step kicks over (dt_prev + dt)/2, dt/2 at start).
                The pair work of :meth:`update_material` is integrated over it.
        """
        ps = self.ps
        no = ps.n_owned
        dt_kick = dt if dt_kick is None else float(dt_kick)
        self._particle_rates = None  # the particles move: no redo of the force pass
        kick_drift_points(no, ps.flags, self.acc, self._xsph, self.xsph > 0.0, dt_kick, dt,
                          ps.v, ps.x)
        if (self.account_at_force and self._v_old is not None
                and self._v_old.shape[0] >= no):
            # kinetic energy at the force pass's time, with the mid-velocity (the FE's
            # estimate): what a coupled energy account adds to the FE's at t_n
            vm = 0.5 * (ps.v[:no] + self._v_old[:no])
            self._kinetic_at_force = 0.5 * float(np.sum(ps.m[:no] * np.sum(vm * vm, axis=1)))
        else:
            self._kinetic_at_force = None
        if self.alpha_u > 0.0:
            ps.e[:no] += dt * self._de
        self._dt_kick = dt_kick
        self.time += dt

    def force_state(self):
        """Positions and velocities of the last force pass, (n, dim) each (owned then
        ghosts), or None before it or after the material update that consumed it."""
        return None if self._x_old is None else (self._x_old, self._v_old)

    def set_force_state(self, x, v, *, friction_cut=None):
        """Give the force pass's positions and velocities of the current particles, after
        they were replaced between the force pass and the material update (an MPI re-plan
        carries them with the particles, ghosts included; a state matched from this rank's
        old particles would miss those that arrived from other ranks).

        Args:
            x, v: (n, dim) arrays in the current order of ``ps`` (owned then ghosts).
            friction_cut: (n_owned, dim) the :attr:`friction_cut` of the force pass in the
                current order, or None (no friction).
        """
        ps = self.ps
        x = np.array(x, dtype=np.float64)
        v = np.array(v, dtype=np.float64)
        if x.shape != ps.x.shape or v.shape != ps.v.shape:
            raise ValueError(f"SPHSolver.set_force_state: x and v must have the shape "
                             f"{ps.x.shape} of the particles' positions; got {x.shape}, "
                             f"{v.shape}")
        self._x_old, self._v_old = x, v
        self.friction_cut = (None if friction_cut is None else
                             np.array(friction_cut[:ps.n_owned], dtype=np.float64))
        # recorded over the particles before the re-plan
        self._pairs_list = None
        self._source_pairs = None
        self._update_neighbours(True)  # the list over the new particles
        self._stress_terms()  # rho, p, S are still those of the force pass
        if self.symmetry:
            self._images_old = self._images(self._x_old, self._v_old)
        self._old_valid = True

    def _scatter_buffers(self):
        """The half passes' buffers laid out for the current half list."""
        nb = self.neighbours
        self._scatter = half_pairs.ScatterBuffers.for_pass(
            self._scatter, nb.half_offsets, nb.half_indices, self.ps.n_owned, self.ps.dim,
            self.alpha_u > 0.0, self.xsph > 0.0, self.has_strength)
        return self._scatter

    def _material_pass(self, inv_wdp):
        ps = self.ps
        nb = self.neighbours
        use_R, _, nexp = self._art_stress_options()
        # the force pass's pairs serve when it ran over this very list (not after a re-plan)
        record = self._pairs if self._pairs_list is nb.half_indices else None
        half_pairs.material_pass(
            self.kernel, ps.dim, ps.n_owned, nb.half_offsets, nb.half_indices,
            self._x_old, ps.v, self._v_old, ps.m, ps.rho, ps.h, ps.c, self._P, self._R, ps.p,
            True, self.has_strength, self.alpha, self.beta, use_R, nexp, inv_wdp,
            self._work, self._work_dev, self._L, self._drho, self._volume_rate,
            buffers=self._scatter_buffers(), record=record)
        self._pairs_list = None

    def _source_material_pass(self, s, inv_wdp):
        """Pair work and kinematic rates of the owned particles with the sources.

        When ``s.previous`` is the set of the last force pass (the same sources, moved),
        the pairs are evaluated at the force pass's positions with its velocities as the
        old ones: the work is then the exact counterpart of the force pass, as for the
        particle pairs. Otherwise (sources not paired, e.g. re-sent under MPI) it is
        evaluated at the current positions with the current source velocities for both
        halves: second order, not exact.
        """
        ps = self.ps
        dim = ps.dim
        no = ps.n_owned
        use_R, eps, nexp = self._art_stress_options()
        old = getattr(s, "previous", None)
        if old is not None and old is self._force_sources and len(old) == len(s):
            x_p, xs, vs_old = self._x_old, old.x, old.v
        else:
            x_p, xs, vs_old = ps.x, s.x, s.v
        # the force pass's sources when paired with it: their gate (positions and surface)
        # and their frame
        force_pass_sources = old if xs is not s.x else s
        kept = self._source_pairs
        if (xs is not s.x and kept is not None and kept.sources is old
                and len(kept.off) == no + 1):
            # paired: the force pass's pairs, gate and factors (same positions, masses and
            # densities)
            _, off, ind, off_t, ind_t, scale = kept
        else:
            off, ind = cross_pairs(x_p[:no], ps.h[:no], xs[:, :dim], s.h)
            off, ind = self._contact_gate(off, ind, x_p, force_pass_sources)
            scale = self._source_scale(x_p, off, ind, s, xs[:, :dim])
            off_t = ind_t = None
        self._source_pairs = None
        rows = _paired_rows(s, off)
        # the force pass's frame at its own positions: the old half of the exact pair work
        with _framed(s, rows, x_p, ps.v, s.v) as (v, vs), \
                _framed(force_pass_sources, rows, x_p, self._v_old, vs_old) as (v_old, vs_old):
            material_pass(self.kernel, dim, no, off, ind,
                          x_p, v, ps.h, v_old, ps.rho, ps.c, self._P, self._R, ps.p,
                          xs, vs, s.m, s.rho, s.h, vs_old, s.c,
                          True, self.has_strength, self.alpha, self.beta, use_R, nexp, inv_wdp,
                          self._work, self._work_dev, self._L, self._drho, True,
                          self._volume_rate, query_scale=scale)
            friction_work = None
            if self.friction_cut is not None:
                pair_rows, friction = self._friction_shares(off, ind)
                # the friction cuts (-f on the particle, +f on the source) take the power
                # -f . (v_i - v_s) over the kick (mid-step velocities, as the pair work): it
                # goes back to the two sides' e, half each
                relative = (0.5 * (v_old[pair_rows] + v[pair_rows])
                            - 0.5 * (vs_old[ind] + vs[ind]))
                friction_work = np.einsum("kd,kd->k", friction, relative)
                self._work += 0.5 * np.bincount(pair_rows, weights=friction_work,
                                                minlength=no) / ps.m[:no]
            if s.energy is not None:
                # the same pairs seen from the sources (their stress, the particles' motion)
                ns = len(s)
                if off_t is None:
                    off_t, ind_t = transpose_csr(off, ind, ns)
                # the sources' stress enters only this pass (their energy)
                Ps, Rs = self._source_arrays(s, use_R, eps)
                s.energy[:] = 0.0
                material_pass(self.kernel, dim, ns, off_t, ind_t,
                              xs, vs, s.h, vs_old, s.rho, s.c, Ps, Rs, s.p,
                              x_p, v, ps.m, ps.rho, ps.h, v_old, ps.c,
                              True, False, self.alpha, self.beta, use_R, nexp, inv_wdp,
                              s.energy, np.zeros(ns), np.zeros((ns, 3, 3)), np.zeros(ns),
                              True, False, neighbour_scale=scale)
                if friction_work is not None:
                    s.energy += 0.5 * np.bincount(ind, weights=friction_work,
                                                  minlength=ns) / s.m
                s.energy *= self._dt_kick  # over the same interval as the particles' e

    def _image_material_pass(self, inv_wdp):
        """Add the pair work and kinematic rates with the images of the force pass."""
        ps = self.ps
        no = ps.n_owned
        img = self._images_old
        off, ind = cross_pairs(self._x_old[:no], ps.h[:no], img.x, img.h)
        use_R, _, nexp = self._art_stress_options()
        material_pass(self.kernel, ps.dim, no, off, ind,
                      self._x_old, ps.v, ps.h, self._v_old, ps.rho, ps.c, self._P, self._R,
                      ps.p,
                      img.x, img.velocities(ps.v), img.m, img.rho, img.h, img.v, img.c,
                      True, self.has_strength, self.alpha, self.beta, use_R, nexp, inv_wdp,
                      self._work, self._work_dev, self._L, self._drho, True, self._volume_rate)

    def update_material(self, dt, *, sources=None):
        """Pair work, density, energy, h and the constitutive update of the owned particles.

        The specific energy gets ``dt_kick * work`` (see :func:`material_pass`): the exact
        counterpart of the last force pass with the mid-step velocities, so that
        ``kinetic_energy() + internal_energy()`` is conserved to round-off by the pair
        forces. The material kernel's own deviatoric work is replaced by the SPH one.
        L and drho/dt use the current velocities (v_{n+1/2}) at the positions of the force
        pass (one kernel evaluation per pair serves the work and the rates).

        Raises:
            RuntimeError: when called without a preceding :meth:`compute_forces`.
        """
        if self._x_old is None:
            raise RuntimeError("SPHSolver.update_material: call compute_forces() and "
                               "kick_drift() first (one step: forces, kick-drift, update)")
        ps = self.ps
        t0 = time.perf_counter()
        inv_wdp = self._inv_wdp()
        if not (self._old_valid and self._x_old.shape[0] == ps.n):
            raise RuntimeError("SPHSolver.update_material: the particles were replaced "
                               "after the force pass; give their force-pass positions and "
                               "velocities with set_force_state() first")
        self._material_pass(inv_wdp)
        if self.symmetry:
            self._image_material_pass(inv_wdp)
        if sources is not None and len(sources):
            t1 = time.perf_counter()
            self._source_material_pass(sources, inv_wdp)
            self.source_time += time.perf_counter() - t1
        self._old_valid = False
        self._x_old = None
        self.timings["kinematics"] += time.perf_counter() - t0
        self._update_neighbours(True)
        t0 = time.perf_counter()
        dim = ps.dim
        no = ps.n_owned
        rho = ps.rho[:no]
        e = ps.e[:no]
        e_new = e + self._dt_kick * self._work
        if self.summation:
            rho_new = np.empty(no)
            nb = self.neighbours
            summation_density(self.kernel, dim, no, nb.offsets, nb.indices, ps.x, ps.m, ps.h,
                              rho_new)
            if self.symmetry:
                img = self._images(ps.x, ps.v)
                off, ind = cross_pairs(ps.x[:no], ps.h[:no], img.x, img.h)
                density_sum(self.kernel, dim, no, off, ind, ps.x, ps.h, img.x, img.m, img.h,
                            rho_new)
        else:
            rho_new = rho + dt * self._drho
        if self.evolve_h:
            ps.h[:no] *= (rho / rho_new) ** (1.0 / dim)
            if self.h_max is not None:
                np.minimum(ps.h[:no], self.h_max, out=ps.h[:no])
        rho[:] = rho_new
        if (rho <= 0.0).any():
            bad = int((rho <= 0.0).sum())
            raise FloatingPointError(f"SPHSolver: {bad} particles reached density <= 0 at "
                                     f"t = {self.time:g} s; reduce the time step (cfl) or "
                                     f"raise the artificial viscosity")
        if self.has_strength:
            # the kernel adds its deviatoric work S_mid : D' dt / rho before the EOS; give
            # it e without the SPH deviatoric work so that p is evaluated at about e_new
            e[:] = e_new - self._dt_kick * self._work_dev
        else:
            e[:] = e_new
        if self.burn is not None:
            self.burn.apply(ps, self.time)  # F at the end of the step, before p(rho, e)
        update_points(self.table.params, self.table.kinds, ps.mat[:no], self._L, dt,
                      *ps.material_arrays(no))
        e[:] = e_new
        if self.account_at_force:
            # internal energy at the force pass's time: half of this kick's work is after it
            self._internal_at_force = float(np.sum(ps.m[:no] * (e_new - 0.5 * self._dt_kick
                                                                 * self._work)))
        self.n_steps += 1
        self.timings["material"] += time.perf_counter() - t0

    def step(self, dt=None):
        """One full step (forces, kick-drift, material update); returns the dt used."""
        if dt is None:
            dt = self.stable_dt()
        self.compute_forces()
        self.kick_drift(dt)
        self.update_material(dt)
        return dt

    def run(self, t_end, *, callback=None, max_steps=10**8):
        """Step until time t_end; callback(solver) after each step. Returns step count."""
        steps = 0
        while self.time < t_end * (1.0 - 1e-12) and steps < max_steps:
            dt = min(self.stable_dt(), t_end - self.time)
            self.step(dt)
            steps += 1
            if callback is not None:
                callback(self)
        return steps

    # --- diagnostics ----------------------------------------------------------------

    def stable_dt(self):
        """cfl * min(h/(c_L + |v|)) and ACCEL_FACTOR sqrt(h/|a|) over owned particles.

        c_L = sqrt(c^2 + 4G/(3 rho)) is the longitudinal wave speed. (Serial: the MPI
        layer takes the minimum over ranks.)
        """
        ps = self.ps
        dt_speed, dt_accel = stable_step_bounds(
            ps.n_owned, ps.h, ps.c, ps.rho, ps.v, self.acc, ps.mat,
            np.ascontiguousarray(self.table.params[:, P_G]))
        dt = min(self.cfl * dt_speed, ACCEL_FACTOR * dt_accel)
        if not math.isfinite(dt) or dt <= 0.0:
            raise FloatingPointError(f"SPHSolver: time step {dt!r} is not positive and "
                                     f"finite; check for NaN particle states")
        return dt

    def kinetic_energy(self):
        """Sum of m |v|^2 / 2 over owned particles, J (per metre depth in 2-D)."""
        ps = self.ps
        no = ps.n_owned
        return 0.5 * float(np.sum(ps.m[:no] * np.sum(ps.v[:no] ** 2, axis=1)))

    def internal_energy(self):
        """Sum of m e over owned particles, J."""
        ps = self.ps
        return float(np.sum(ps.m[: ps.n_owned] * ps.e[: ps.n_owned]))

    def energies_at_force_pass(self):
        """(kinetic, internal) energy at the time of the last force pass, J (owned).

        The state after a step pairs v_{n+1/2} with the energy after the kick (the pair
        work conserves their sum exactly); an FE solid's account is at t_n. A coupled
        account adds these, the leapfrog estimates at t_n (mid-velocity, and half of the
        kick's work taken back), so both parts are counted at the same instant. Before the
        first step (or when the particles were replaced) the current values.
        """
        kinetic = getattr(self, "_kinetic_at_force", None)
        internal = getattr(self, "_internal_at_force", None)
        if kinetic is None or internal is None or self.n_steps == 0:
            return self.kinetic_energy(), self.internal_energy()
        return kinetic, internal

    def momentum(self):
        """Total linear momentum of the owned particles, (dim,) kg m/s."""
        ps = self.ps
        no = ps.n_owned
        return (ps.m[:no, None] * ps.v[:no]).sum(axis=0)
