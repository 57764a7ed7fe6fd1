"""The particles' own pair passes in scatter form: each pair evaluated once.

:mod:`.equations` evaluates every pair from both of its particles (gather form), which
keeps threads race-free but doubles the pair work. Here the list holds each pair once
(``j > i``: :func:`.neighbours.upper_pairs`); the pair term is computed once and added to
``i`` and, with the opposite sign, to ``j``. The pair force is one product ``m_i m_j F_ij (...)``
added to one particle and subtracted from the other, so total momentum is conserved to
round-off exactly as in the gather form.

Threads: the query particles are cut into contiguous chunks with about equal pair counts
(:func:`chunk_bounds`, :data:`dolfinx_sph._jit.CHUNKS_PER_THREAD` per thread, which the
threads claim in turn); each chunk scatters into rows of its own, and a last parallel
loop sums the chunks per particle. No two threads write the same entry, and the result
depends on the number of chunks only through the order of a few round-off sums (not on
which thread took a chunk). A chunk's rows are only those its pairs reach
(:class:`ChunkLayout`): its own particles and the owned neighbours after them
(``j > i``), about one cell layer on, and one row that takes every ghost's contribution.
Those are dropped: the ghost's owner evaluates the same pair. The buffers and the work of
zeroing and summing them so grow with the particles, not with particles times threads.

The equations are those of :mod:`.equations` (same arguments, same meaning); the passes
here serve only a list of a particle set over itself.
"""

import functools
import math

import numba
import numpy as np
from numba import prange

from .._jit import (VECTOR_LOOP, chunks_for, claim, specialisation, stack_rows,
                    store_fence, stream_store)
from .equations import (_SUPPORT2, _contract, _matvec, _pair_terms, _stress_factor,
                        _sym_matvec, _upper, symmetric_size)
from .kernels import build_tag, kernel_norm, shape
from .neighbours import PAIR_INDEX, _coordinates, check_pair_index


def chunk_bounds(offsets, n_chunks):
    """Query boundaries of n_chunks contiguous chunks with about equal pair counts."""
    n_query = offsets.shape[0] - 1
    targets = np.linspace(0.0, float(offsets[-1]), n_chunks + 1)
    bounds = np.minimum(np.searchsorted(offsets, targets), n_query).astype(np.int64)
    bounds[-1] = n_query
    return bounds


class PairRecord:
    """The pairs inside the support of one CSR list with their F_ij and Pi_ij, recorded
    by :func:`force_pass` over a half list so that :func:`material_pass` at the same
    positions skips the skin, the kernel and the viscosity.

    The neighbours are int32 (:data:`.neighbours.PAIR_INDEX`): the record is written and
    read once a step. With 20 bytes a pair instead of 24,
    a step was 3-6 % faster in one in-process A/B, 1-2 % in another with the half list
    int32 too (rings, 1e5 block; one and two threads; docs/sph.md, 2026-12-25).
    The force pass writes it past the caches (:func:`dolfinx_sph._jit.stream_store`): it
    then evicts no particle rows and costs no reads. In-process A/B, median ratios of the
    step streamed / cached: 0.93-0.97 for the rings and the 1e4 and 1e5 blocks, 0.95 for
    the 1e6 block on one and on two threads (docs/sph.md, 2026-12-25, 11:20-13:15).

    Args:
        n_slots: length of the list's ``indices`` (or more: a list filtered from a longer
            one uses the first slots).
        n_query: number of query particles of the list.
        viscous: keep Pi_ij (the artificial viscosity is on).
        n_points: the particles the list's indices run over (owned and ghosts).

    Raises:
        ValueError: n_points does not fit the record's index type.
    """

    def __init__(self, n_slots, n_query, viscous, n_points):
        check_pair_index(n_points, "PairRecord")
        self.j = np.empty(n_slots, dtype=PAIR_INDEX)
        self.F = np.empty(n_slots)
        self.Pi = np.empty(n_slots if viscous else 0)
        self.count = np.zeros(n_query, dtype=np.int64)

    def fits(self, n_slots, n_query, viscous):
        """True when the arrays serve a list of n_slots entries over n_query particles."""
        return (self.j.shape[0] == n_slots and self.count.shape[0] == n_query
                and (self.Pi.shape[0] == n_slots) == viscous)

    def arrays(self):
        return self.j, self.F, self.Pi, self.count


#: Record arguments of a material pass that evaluates its list (no record to read).
_NO_RECORD = (np.zeros(0, dtype=PAIR_INDEX), np.zeros(0), np.zeros(0),
              np.zeros(0, dtype=np.int64))


def rate_columns(dim):
    """Where the material pass's sums start in a row of :attr:`ScatterBuffers.rates`:
    (work_at, grad_at). Columns 0 and 1 hold drho and the pair work of the viscosity and
    the artificial stress; work_at the entries of the symmetric M_i = sum_j m_j F_ij
    sym(vbar_j - vbar_i) (x) x_ij in the packed order of P (:func:`.equations.pack_symmetric`;
    the stress work is P_i : M_i); grad_at the dim x dim velocity gradient, row by row (with
    strength only)."""
    work_at = 2
    return work_at, work_at + symmetric_size(dim)


@numba.njit(parallel=True, cache=True)
def _reach(offsets, indices, bounds, n_query, tops):
    """tops[t]: one past the last owned particle that chunk t's pairs or rows reach."""
    for t in prange(bounds.shape[0] - 1):
        top = bounds[t + 1]
        for k in range(offsets[bounds[t]], offsets[bounds[t + 1]]):
            j = indices[k]
            top = max(top, j + 1 if j < n_query else 0)
        tops[t] = top


@numba.njit(inline="always")
def _chunk_sum(buf, col, i, k, bounds, tops, base, lowest):
    """Column col of particle i's rows summed over the chunks that reach chunk k, i's own
    (:class:`ChunkLayout`)."""
    s = 0.0
    for t in range(lowest[k], k + 1):
        if i < tops[t]:
            s += buf[base[t] + i - bounds[t], col]
    return s


class ChunkLayout:
    """Where each chunk of a half list scatters: rows ``bounds[t]`` to ``tops[t]`` of the
    particles (``tops[t]``: one past the last owned particle its pairs reach) and one row
    for all ghosts, stored from row ``base[t]`` of a buffer of ``base[-1]`` rows.

    A particle j of chunk t is row ``base[t] + min(j, tops[t]) - bounds[t]`` (ghosts,
    ``j >= n_query >= tops[t]``, land in the chunk's last row). The rows of chunk c's
    particles are summed over chunks ``lowest[c]`` to c, those that reach them.

    Args:
        offsets, indices: the half list (:func:`.neighbours.upper_pairs`).
        n_query: its query (owned) particles.
        n_chunks: chunks (:func:`dolfinx_sph._jit.chunks_for`).
    """

    def __init__(self, offsets, indices, n_query, n_chunks):
        self.indices = indices  # the list it was made for (held: its identity is the key)
        self.n_query = n_query
        self.bounds = chunk_bounds(offsets, n_chunks)
        self.tops = np.empty(n_chunks, dtype=np.int64)
        _reach(offsets, indices, self.bounds, n_query, self.tops)
        self.base = np.zeros(n_chunks + 1, dtype=np.int64)
        np.cumsum(self.tops - self.bounds[:-1] + 1, out=self.base[1:])
        # tops is no running maximum (a chunk of few pairs can reach less far than one
        # before it): the lowest chunk reaching each chunk's first particle, by search
        reach = np.maximum.accumulate(self.tops)
        self.lowest = np.minimum(np.searchsorted(reach, self.bounds[:-1], side="right"),
                                 np.arange(n_chunks)).astype(np.int64)

    def fits(self, indices, n_chunks):
        return self.indices is indices and self.tops.shape[0] == n_chunks


class ScatterBuffers:
    """Per-chunk scatter rows of the half passes (:class:`ChunkLayout`), kept between
    steps; the arrays grow when a layout needs more rows and never shrink.

    Args:
        dim: dimension.
        conduction, xsph, strength: allocate the rows of the conductivity and XSPH sums
            and of the velocity gradient.
    """

    def __init__(self, dim, conduction, xsph, strength):
        self.key = (dim, conduction, xsph, strength)
        self.layout = None
        self.force = np.empty((0, dim))
        self.heat = np.empty((0, 1))
        self.xsph = np.empty((0, dim))
        # the material pass's sums of a particle in one row (:func:`rate_columns`): a
        # pair's updates of its neighbour's sums then touch two or three cache lines, not
        # four to five in three arrays
        grad_at = rate_columns(dim)[1]
        self.rates = np.empty((0, grad_at + (dim * dim if strength else 0)))

    @staticmethod
    def for_pass(buffers, offsets, indices, n_query, dim, conduction, xsph, strength, *,
                 n_chunks=None):
        """``buffers`` (new ones if None or of other terms) laid out for the half list
        (offsets, indices) over n_query particles in n_chunks chunks (default:
        :func:`dolfinx_sph._jit.chunks_for` numba's threads)."""
        if buffers is None or buffers.key != (dim, conduction, xsph, strength):
            buffers = ScatterBuffers(dim, conduction, xsph, strength)
        n_chunks = chunks_for(numba.get_num_threads()) if n_chunks is None else int(n_chunks)
        if buffers.layout is None or not buffers.layout.fits(indices, n_chunks):
            buffers.layout = ChunkLayout(offsets, indices, n_query, n_chunks)
            rows = int(buffers.layout.base[-1])
            if rows > buffers.force.shape[0]:
                buffers.force = np.empty((rows, dim))
                buffers.heat = np.empty((rows if conduction else 0, 1))
                buffers.xsph = np.empty((rows if xsph else 0, dim))
                buffers.rates = np.empty((rows, buffers.rates.shape[1]))
        return buffers

    def arrays(self):
        """(bounds, tops, base, lowest) of the layout."""
        layout = self.layout
        return layout.bounds, layout.tops, layout.base, layout.lowest


#: Pairs per block of the pair loops: a block's per-pair results wait in a stack array
#: of this many columns (:func:`dolfinx_sph._jit.stack_rows`) for the neighbours' rows.
BLOCK = 64


def _flag_tag(kind, dim, stress_exponent, **flags):
    """The build tag of a pass for one kernel, dimension and set of switched-on terms
    ("cubic_spline_3d_viscous_R4": R4, the artificial stress with exponent 4)."""
    names = [name for name, on in flags.items() if on]
    if stress_exponent > 0:
        names.append(f"R{stress_exponent}")
    return "_".join([build_tag(kind, dim)] + names)


@functools.lru_cache(maxsize=None)
def force_kernel(kind, dim, viscous, stress_exponent, conduction, xsph):
    """The force pass compiled for one kernel, dimension and set of terms (constants).

    Each block of a particle's pairs is two loops. The first evaluates the pairs (the
    kernel, the viscosity, the stress product) and sums the particle's own terms; it has
    no store outside a stack array, which LLVM vectorises (four pairs per instruction
    with AVX2). The second adds each pair's opposite term to its neighbour's row and
    records the pairs inside the support; its stores are scattered, so it stays scalar.
    A pair of the skin has F = 0 and adds zeros. On the 3-D block of benchmarks/sph_step.py
    this took 510-516 against 681-690 ns per particle-step for the one loop that did
    both (docs/sph.md, "Performance", 2026-12-24).

    Returns:
        The njit pass; its arguments are numba's thread count (the threads that claim
        the chunks), then those of :func:`force_pass` from ``offsets``, with the layout's
        arrays (:meth:`ScatterBuffers.arrays`), the buffers' rows and the
        record's arrays (see the wrapper).
    """
    # the artificial stress is on with a (constant: the factor's power unrolled) exponent
    use_R = stress_exponent > 0
    # rows of the per-pair results: the force, F, Pi, the heat flux, the XSPH term
    at_F = dim
    at_heat = dim + 2
    at_xsph = dim + 3
    pair_rows = stack_rows(at_xsph + dim, BLOCK)

    @specialisation(_flag_tag(kind, dim, stress_exponent, viscous=viscous,
                              conduction=conduction, xsph=xsph), parallel=True, **VECTOR_LOOP)
    def force_pass(threads, offsets, indices, bounds, tops, base, lowest, x, v, m, rho, h,
                   c, P, R, e, p, alpha, beta, inv_wdp, xsph_eps, alpha_u,
                   acc, de, xsph_out, f_buf, de_buf, xs_buf,
                   pair_j, pair_F, pair_Pi, pair_count):
        norm = kernel_norm(kind, dim)
        n_chunks = bounds.shape[0] - 1
        claimed = np.zeros(2, dtype=np.int64)  # chunks taken so far, per loop
        for _thread in prange(min(threads, n_chunks)):
            rows = pair_rows()
            while True:
                t = claim(claimed, 0)
                if t >= n_chunks:
                    break
                for r in range(base[t], base[t + 1]):
                    for a in range(dim):
                        f_buf[r, a] = 0.0
                    if conduction:
                        de_buf[r, 0] = 0.0
                    if xsph:
                        for a in range(dim):
                            xs_buf[r, a] = 0.0
                top = tops[t]
                row0 = base[t] - bounds[t]  # particle j's row: row0 + min(j, top)
                for i in range(bounds[t], bounds[t + 1]):
                    mi = m[i]
                    xi0, xi1, xi2 = _coordinates(x, i, dim)
                    vi0, vi1, vi2 = _coordinates(v, i, dim)
                    hi = h[i]
                    ci = c[i]
                    rhoi = rho[i]
                    pi00, pi11, pi22, pi01, pi02, pi12 = _upper(dim, P, i)
                    f0 = f1 = f2 = 0.0
                    heat = 0.0
                    s0 = s1 = s2 = 0.0
                    found = offsets[i]
                    for start in range(offsets[i], offsets[i + 1], BLOCK):
                        n = min(BLOCK, offsets[i + 1] - start)
                        # (a loop over range(n) with unsigned indices: over range(start, stop)
                        # the vectoriser gives up on the loop variable)
                        for kq in range(n):
                            col = np.uint64(kq)
                            j = np.uint64(indices[np.uint64(start + kq)])
                            d0 = xi0 - x[j, 0]
                            d1 = xi1 - x[j, 1] if dim >= 2 else 0.0
                            d2 = xi2 - x[j, 2] if dim == 3 else 0.0
                            r2 = d0 * d0 + d1 * d1 + d2 * d2
                            hij = 0.5 * (hi + h[j])
                            vd0 = vi0 - v[j, 0]
                            vd1 = vi1 - v[j, 1] if dim >= 2 else 0.0
                            vd2 = vi2 - v[j, 2] if dim == 3 else 0.0
                            rhom = 0.5 * (rhoi + rho[j])
                            q, F, visc = _pair_terms(kind, dim, norm, r2, hij, viscous, alpha,
                                                     beta, vd0 * d0 + vd1 * d1 + vd2 * d2,
                                                     0.5 * (ci + c[j]) if viscous else 0.0,
                                                     rhom)
                            inside = r2 < _SUPPORT2 * hij * hij  # else one of the skin's pairs
                            F = F if inside else 0.0
                            # (P_i + P_j) . x_ij from the packed entries
                            q00, q11, q22, q01, q02, q12 = _upper(dim, P, j)
                            t0, t1, t2 = _sym_matvec(pi00 + q00, pi11 + q11, pi22 + q22,
                                                     pi01 + q01, pi02 + q02, pi12 + q12,
                                                     d0, d1, d2)
                            if use_R:
                                fn = _stress_factor(kind, dim, q, inv_wdp, stress_exponent)
                                u0, u1, u2 = _matvec(dim, R, i, d0, d1, d2)
                                w0, w1, w2 = _matvec(dim, R, j, d0, d1, d2)
                                t0 += fn * (u0 + w0)
                                t1 += fn * (u1 + w1)
                                t2 += fn * (u2 + w2)
                            if viscous:
                                t0 -= visc * d0
                                t1 -= visc * d1
                                t2 -= visc * d2
                                rows[at_F + 1, col] = visc
                            mj = m[j]
                            pair = mi * mj * F  # the force on i is pair * t, on j its negative
                            g0 = pair * t0
                            f0 += g0
                            rows[0, col] = g0
                            if dim >= 2:
                                g1 = pair * t1
                                f1 += g1
                                rows[1, col] = g1
                            if dim == 3:
                                g2 = pair * t2
                                f2 += g2
                                rows[2, col] = g2
                            rows[at_F, col] = F
                            if conduction:
                                vsig = math.sqrt(abs(p[i] - p[j]) / rhom)
                                flux = alpha_u * vsig * (e[i] - e[j]) / rhom * F * math.sqrt(r2)
                                heat += mj * flux
                                rows[at_heat, col] = mi * flux
                            if xsph:
                                w = norm / (hij ** dim) * shape(kind, dim, q) / rhom
                                w = w if inside else 0.0
                                s0 -= mj * w * vd0
                                rows[at_xsph, col] = mi * w * vd0
                                if dim >= 2:
                                    s1 -= mj * w * vd1
                                    rows[at_xsph + 1, col] = mi * w * vd1
                                if dim == 3:
                                    s2 -= mj * w * vd2
                                    rows[at_xsph + 2, col] = mi * w * vd2
                        for kq in range(n):
                            col = np.uint64(kq)
                            j = indices[np.uint64(start + kq)]
                            r = np.uint64(row0 + min(j, top))  # (unsigned: no wraparound test)
                            for a in range(dim):
                                f_buf[r, a] -= rows[a, col]
                            if conduction:
                                de_buf[r, 0] -= rows[at_heat, col]
                            if xsph:
                                for a in range(dim):
                                    xs_buf[r, a] += rows[at_xsph + a, col]
                            # written at every pair, kept (found moves on) inside the support
                            F = rows[at_F, col]
                            stream_store(pair_j, found, j)
                            stream_store(pair_F, found, F)
                            if viscous:
                                stream_store(pair_Pi, found, rows[at_F + 1, col])
                            found += 1 if F != 0.0 else 0
                    pair_count[i] = found - offsets[i]
                    own = row0 + i
                    f_buf[own, 0] += f0
                    if dim >= 2:
                        f_buf[own, 1] += f1
                    if dim == 3:
                        f_buf[own, 2] += f2
                    if conduction:
                        de_buf[own, 0] += heat
                    if xsph:
                        xs_buf[own, 0] += s0
                        if dim >= 2:
                            xs_buf[own, 1] += s1
                        if dim == 3:
                            xs_buf[own, 2] += s2
            store_fence()  # the record's stores reach memory before the material pass
        # each particle's rows of the chunks that reach it (ChunkLayout)
        for _thread in prange(min(threads, n_chunks)):
            while True:
                k = claim(claimed, 1)
                if k >= n_chunks:
                    break
                for i in range(bounds[k], bounds[k + 1]):
                    inv_m = 1.0 / m[i]
                    for a in range(dim):
                        acc[i, a] = inv_m * _chunk_sum(f_buf, a, i, k, bounds, tops, base, lowest)
                    if conduction:
                        de[i] = _chunk_sum(de_buf, 0, i, k, bounds, tops, base, lowest)
                    if xsph:
                        for a in range(dim):
                            xsph_out[i, a] = xsph_eps * _chunk_sum(xs_buf, a, i, k, bounds, tops,
                                                                   base, lowest)

    return force_pass


@functools.lru_cache(maxsize=None)
def material_kernel(kind, dim, do_work, full_L, viscous_work, stress_exponent, volume_rate,
                    recorded):
    """The material pass compiled for one kernel, dimension and set of terms (constants).

    Two loops per block of a particle's pairs, as in :func:`force_kernel`: the first
    (vectorised) evaluates the pairs and sums the particle's own rates, the second adds
    each pair's term to the neighbour's row of the rates (all its columns,
    :func:`rate_columns`). ``recorded``: the pairs and their F, Pi come from the force
    pass's record; else the list is evaluated (the skin's pairs have F = 0).

    The stress work of particle i, sum_j m_j F_ij (vbar_j - vbar_i) . P_i x_ij, is
    P_i : M_i with M_i = sum_j m_j F_ij (vbar_j - vbar_i) (x) x_ij, summed per pair over
    its symmetric part (P is symmetric): j's term is the same product, so a pair adds it
    to both rows and neither P_j nor p_j is read per pair.

    Returns:
        The njit pass; its arguments are numba's thread count, then those of
        :func:`material_pass` from ``offsets``, with the layout's arrays, the volumes
        m / rho, the rate rows and the record's arrays.
    """
    use_R = stress_exponent > 0  # the artificial stress's work, as in force_kernel
    work_at, grad_at = rate_columns(dim)
    n_sym = symmetric_size(dim)
    width = grad_at + (dim * dim if full_L else 0)
    pair_rows = stack_rows(width, BLOCK)
    sum_row = stack_rows(width, 1)  # a particle's sums over the chunks

    @specialisation(_flag_tag(kind, dim, stress_exponent, work=do_work, L=full_L,
                              viscous=viscous_work, volume=volume_rate, recorded=recorded),
                    parallel=True, **VECTOR_LOOP)
    def material_pass(threads, offsets, indices, bounds, tops, base, lowest, x, v, vo, m,
                      rho, vol, h, c, P, R, p, alpha, beta, inv_wdp, work, work_dev, L, drho,
                      rates,
                      pair_j, pair_F, pair_Pi, pair_count):
        norm = kernel_norm(kind, dim)
        n_chunks = bounds.shape[0] - 1
        claimed = np.zeros(2, dtype=np.int64)  # chunks taken so far, per loop
        for _thread in prange(min(threads, n_chunks)):
            rows = pair_rows()
            while True:
                t = claim(claimed, 0)
                if t >= n_chunks:
                    break
                for r in range(base[t], base[t + 1]):
                    for a in range(width):
                        rates[r, a] = 0.0
                top = tops[t]
                row0 = base[t] - bounds[t]  # particle j's row: row0 + min(j, top)
                for i in range(bounds[t], bounds[t + 1]):
                    mi = m[i]
                    rhoi = rho[i]
                    vol_i = vol[i]
                    xi0, xi1, xi2 = _coordinates(x, i, dim)
                    vi0, vi1, vi2 = _coordinates(v, i, dim)
                    voi0, voi1, voi2 = _coordinates(vo, i, dim)
                    hi = h[i]
                    ci = c[i]
                    # G = sum_j (m_j/rho_j) F (v_j - v_i) (x) x_ij
                    g00 = g01 = g02 = g10 = g11 = g12 = g20 = g21 = g22 = 0.0
                    dr = 0.0
                    wk = 0.0
                    # the symmetric M_i: 00, 11, 22, then 01, 02, 12 (2-D: 00, 11, 01)
                    m00 = m11 = m22 = m01 = m02 = m12 = 0.0
                    stop = offsets[i] + pair_count[i] if recorded else offsets[i + 1]
                    for start in range(offsets[i], stop, BLOCK):
                        n = min(BLOCK, stop - start)
                        for kq in range(n):
                            col = np.uint64(kq)
                            ku = np.uint64(start + kq)
                            j = np.uint64(pair_j[ku] if recorded else indices[ku])
                            d0 = xi0 - x[j, 0]
                            d1 = xi1 - x[j, 1] if dim >= 2 else 0.0
                            d2 = xi2 - x[j, 2] if dim == 3 else 0.0
                            r2 = d0 * d0 + d1 * d1 + d2 * d2
                            # the force pass's relative velocity (the pair work's other half)
                            o0 = voi0 - vo[j, 0] if do_work else 0.0
                            o1 = voi1 - vo[j, 1] if do_work and dim >= 2 else 0.0
                            o2 = voi2 - vo[j, 2] if do_work and dim == 3 else 0.0
                            if recorded:
                                F = pair_F[ku]
                                q = math.sqrt(r2) / (0.5 * (hi + h[j])) if use_R else 0.0
                                visc = pair_Pi[ku] if viscous_work else 0.0
                            else:
                                hij = 0.5 * (hi + h[j])
                                # the viscosity of the force pass's velocities (for its work)
                                q, F, visc = _pair_terms(
                                    kind, dim, norm, r2, hij, viscous_work, alpha, beta,
                                    o0 * d0 + o1 * d1 + o2 * d2,
                                    0.5 * (ci + c[j]) if viscous_work else 0.0,
                                    0.5 * (rhoi + rho[j]))
                                F = F if r2 < _SUPPORT2 * hij * hij else 0.0
                            mj = m[j]
                            vol_j = vol[j]
                            u0 = v[j, 0] - vi0
                            u1 = v[j, 1] - vi1 if dim >= 2 else 0.0
                            u2 = v[j, 2] - vi2 if dim == 3 else 0.0
                            # the pair's divergence term, the same for both particles
                            div = F * (u0 * d0 + u1 * d1 + u2 * d2)
                            if volume_rate:
                                dr -= vol_j * div
                                rows[0, col] = -vol_i * div
                            else:
                                dr -= mj * div
                                rows[0, col] = -mi * div
                            if full_L:
                                # (v_j - v_i) (x) x_ij F is also j's term: both factors change
                                # sign
                                e00 = F * u0 * d0
                                g00 += vol_j * e00
                                rows[grad_at, col] = vol_i * e00
                                if dim >= 2:
                                    e01 = F * u0 * d1
                                    e10 = F * u1 * d0
                                    e11 = F * u1 * d1
                                    g01 += vol_j * e01
                                    g10 += vol_j * e10
                                    g11 += vol_j * e11
                                    rows[grad_at + 1, col] = vol_i * e01
                                    rows[grad_at + dim, col] = vol_i * e10
                                    rows[grad_at + dim + 1, col] = vol_i * e11
                                if dim == 3:
                                    e02 = F * u0 * d2
                                    e12 = F * u1 * d2
                                    e20 = F * u2 * d0
                                    e21 = F * u2 * d1
                                    e22 = F * u2 * d2
                                    g02 += vol_j * e02
                                    g12 += vol_j * e12
                                    g20 += vol_j * e20
                                    g21 += vol_j * e21
                                    g22 += vol_j * e22
                                    rows[grad_at + 2, col] = vol_i * e02
                                    rows[grad_at + dim + 2, col] = vol_i * e12
                                    rows[grad_at + 2 * dim, col] = vol_i * e20
                                    rows[grad_at + 2 * dim + 1, col] = vol_i * e21
                                    rows[grad_at + 2 * dim + 2, col] = vol_i * e22
                            wpj = 0.0
                            if do_work:
                                # vbar_j - vbar_i: with x_ij, j's term too
                                w0 = 0.5 * (u0 - o0)
                                w1 = 0.5 * (u1 - o1)
                                w2 = 0.5 * (u2 - o2)
                                mFj = mj * F
                                mFi = mi * F
                                c00 = w0 * d0
                                wx = c00
                                m00 += mFj * c00
                                rows[work_at, col] = mFi * c00
                                if dim >= 2:
                                    c11 = w1 * d1
                                    c01 = w0 * d1 + w1 * d0
                                    wx += c11
                                    m11 += mFj * c11
                                    m01 += mFj * c01
                                    rows[work_at + 1, col] = mFi * c11
                                    rows[work_at + (2 if dim == 2 else 3), col] = mFi * c01
                                if dim == 3:
                                    c22 = w2 * d2
                                    c02 = w0 * d2 + w2 * d0
                                    c12 = w1 * d2 + w2 * d1
                                    wx += c22
                                    m22 += mFj * c22
                                    m02 += mFj * c02
                                    m12 += mFj * c12
                                    rows[work_at + 2, col] = mFi * c22
                                    rows[work_at + 4, col] = mFi * c02
                                    rows[work_at + 5, col] = mFi * c12
                                if use_R or viscous_work:
                                    wpi = 0.0
                                    if use_R:
                                        fn = _stress_factor(kind, dim, q, inv_wdp,
                                                            stress_exponent)
                                        a0, a1, a2 = _matvec(dim, R, i, d0, d1, d2)
                                        b0, b1, b2 = _matvec(dim, R, j, d0, d1, d2)
                                        wpi += fn * (w0 * a0 + w1 * a1 + w2 * a2)
                                        wpj += fn * (w0 * b0 + w1 * b1 + w2 * b2)
                                    if viscous_work:
                                        wpi -= 0.5 * visc * wx
                                        wpj -= 0.5 * visc * wx
                                    wk += mFj * wpi
                                    wpj *= mFi
                            else:
                                for a in range(work_at, work_at + n_sym):
                                    rows[a, col] = 0.0
                            rows[1, col] = wpj
                        for kq in range(n):
                            col = np.uint64(kq)
                            ku = np.uint64(start + kq)
                            r = np.uint64(row0 + min(pair_j[ku] if recorded else indices[ku], top))
                            # column by column: a loop over the columns took a third longer
                            # (LLVM vectorised it across the stack rows' stride)
                            rates[r, 0] += rows[0, col]
                            rates[r, 1] += rows[1, col]
                            rates[r, work_at] += rows[work_at, col]
                            if dim >= 2:
                                rates[r, work_at + 1] += rows[work_at + 1, col]
                                rates[r, work_at + 2] += rows[work_at + 2, col]
                            if dim == 3:
                                rates[r, work_at + 3] += rows[work_at + 3, col]
                                rates[r, work_at + 4] += rows[work_at + 4, col]
                                rates[r, work_at + 5] += rows[work_at + 5, col]
                            if full_L:
                                rates[r, grad_at] += rows[grad_at, col]
                                if dim >= 2:
                                    rates[r, grad_at + 1] += rows[grad_at + 1, col]
                                    rates[r, grad_at + 2] += rows[grad_at + 2, col]
                                    rates[r, grad_at + 3] += rows[grad_at + 3, col]
                                if dim == 3:
                                    rates[r, grad_at + 4] += rows[grad_at + 4, col]
                                    rates[r, grad_at + 5] += rows[grad_at + 5, col]
                                    rates[r, grad_at + 6] += rows[grad_at + 6, col]
                                    rates[r, grad_at + 7] += rows[grad_at + 7, col]
                                    rates[r, grad_at + 8] += rows[grad_at + 8, col]
                    own = row0 + i
                    rates[own, 0] += dr
                    rates[own, 1] += wk
                    if do_work:
                        rates[own, work_at] += m00
                        if dim >= 2:
                            rates[own, work_at + 1] += m11
                            rates[own, work_at + (2 if dim == 2 else 3)] += m01
                        if dim == 3:
                            rates[own, work_at + 2] += m22
                            rates[own, work_at + 4] += m02
                            rates[own, work_at + 5] += m12
                    if full_L:
                        rates[own, grad_at] += g00
                        if dim >= 2:
                            rates[own, grad_at + 1] += g01
                            rates[own, grad_at + dim] += g10
                            rates[own, grad_at + dim + 1] += g11
                        if dim == 3:
                            rates[own, grad_at + 2] += g02
                            rates[own, grad_at + dim + 2] += g12
                            rates[own, grad_at + 2 * dim] += g20
                            rates[own, grad_at + 2 * dim + 1] += g21
                            rates[own, grad_at + 2 * dim + 2] += g22
        # each particle's rows of the chunks that reach it (ChunkLayout)
        for _thread in prange(min(threads, n_chunks)):
            total = sum_row()
            while True:
                k = claim(claimed, 1)
                if k >= n_chunks:
                    break
                for i in range(bounds[k], bounds[k + 1]):
                    for a in range(width):
                        total[a, 0] = _chunk_sum(rates, a, i, k, bounds, tops, base, lowest)
                    drho[i] = rho[i] * total[0, 0] if volume_rate else total[0, 0]
                    if do_work:
                        # the symmetric M_i: 00, 11, 22, then 01, 02, 12 (2-D: 00, 11, 01)
                        m00 = total[work_at, 0]
                        m11 = total[work_at + 1, 0] if dim >= 2 else 0.0
                        m01 = total[work_at + (2 if dim == 2 else 3), 0] if dim >= 2 else 0.0
                        m22 = total[work_at + 2, 0] if dim == 3 else 0.0
                        m02 = total[work_at + 4, 0] if dim == 3 else 0.0
                        m12 = total[work_at + 5, 0] if dim == 3 else 0.0
                        # P_i : M_i (M_i's off-diagonal entries hold both terms)
                        pm = _contract(dim, P, i, m00, m11, m22, m01, m02, m12)
                        trace = m00 + m11 + m22
                        work[i] = total[1, 0] + pm
                        # deviatoric: S/rho^2 = P + p/rho^2 I
                        work_dev[i] = pm + p[i] / (rho[i] * rho[i]) * trace
                    if full_L:
                        for a in range(3):
                            for b in range(3):
                                L[i, a, b] = 0.0
                        for a in range(dim):
                            for b in range(dim):
                                L[i, a, b] = total[grad_at + a * dim + b, 0]

    return material_pass


def _exponent(use_R, n_exp):
    """The artificial stress's exponent (an integer >= 1, :class:`.solver.ArtificialStress`)
    as a build constant: 0 when the term is off."""
    return int(n_exp) if use_R else 0


def _layout_of(buffers, indices, n_query):
    """The (bounds, tops, base, lowest) of buffers laid out for the list ``indices`` over
    n_query particles."""
    layout = buffers.layout
    if layout is None or layout.indices is not indices or layout.n_query != n_query:
        raise ValueError("half_pairs: the scatter buffers are laid out for another list; "
                         "get them from ScatterBuffers.for_pass with this list")
    return buffers.arrays()


def force_pass(kind, dim, nq, offsets, indices, x, v, m, rho, h, c, P, R, e, p, alpha, beta,
               use_R, n_exp, inv_wdp, xsph_eps, alpha_u, acc, de, xsph, *, buffers, record):
    """Momentum, conductivity and XSPH of the owned particles over a half list.

    As :func:`.equations.force_pass` over a particle set and itself, overwriting acc, de
    (if alpha_u > 0) and xsph (if xsph_eps > 0); the pair record is filled over the half
    list.

    Args:
        buffers: the :class:`ScatterBuffers` of this pass, laid out for this list
            (:meth:`ScatterBuffers.for_pass`).
        record: a :class:`PairRecord` over the half list to fill (the material pass at
            the same positions reads it).
    """
    layout = _layout_of(buffers, indices, nq)
    compiled = force_kernel(kind, dim, alpha > 0.0 or beta > 0.0, _exponent(use_R, n_exp),
                            alpha_u > 0.0, xsph_eps > 0.0)
    compiled(numba.get_num_threads(), offsets, indices, *layout, x, v, m, rho, h, c, P, R, e,
             p, alpha, beta, inv_wdp, xsph_eps, alpha_u, acc, de, xsph, buffers.force,
             buffers.heat, buffers.xsph, *record.arrays())


def material_pass(kind, dim, nq, offsets, indices, x, v, vo, m, rho, h, c, P, R, p, do_work,
                  full_L, alpha, beta, use_R, n_exp, inv_wdp, work, work_dev, L, drho,
                  volume_rate, *, buffers, record=None):
    """Pair work and kinematic rates of the owned particles over a half list.

    As :func:`.equations.material_pass` over a particle set and itself (x, vo: the force
    pass's positions and velocities, v: after the kick), overwriting work, work_dev, L
    (the dim x dim block, if full_L) and drho.

    Args:
        buffers: the :class:`ScatterBuffers` of this pass, laid out for this list.
        record: the :class:`PairRecord` of :func:`force_pass` over the same
            half list and positions, or None to evaluate the list.
    """
    layout = _layout_of(buffers, indices, nq)
    viscous = alpha > 0.0 or beta > 0.0
    compiled = material_kernel(kind, dim, bool(do_work), bool(full_L), viscous and do_work,
                               _exponent(use_R and do_work, n_exp), bool(volume_rate),
                               record is not None)
    # the volumes once per particle, not a division per pair
    compiled(numba.get_num_threads(), offsets, indices, *layout, x, v, vo, m, rho, m / rho,
             h, c, P, R, p, alpha, beta, inv_wdp, work, work_dev, L, drho, buffers.rates,
             *(_NO_RECORD if record is None else record.arrays()))
