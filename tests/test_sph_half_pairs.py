"""The scatter-form passes (each pair once) against the gather-form passes (each pair from
both sides): the same sums to round-off, on a disordered cloud with variable h, ghosts and
every optional term, for one and several chunks."""

import numba
import numpy as np
import pytest

from dolfinx_sph.sph import equations, half_pairs
from dolfinx_sph.sph.kernels import SUPPORT
from dolfinx_sph.sph.neighbours import neighbour_pairs, pairs_within, upper_pairs

#: Relative agreement of two summation orders of the same pair terms.
ROUND_OFF = 1e-12
GHOSTS = 40


def _cloud(dim, seed=3):
    rng = np.random.default_rng(seed)
    side = {1: 200, 2: 18, 3: 9}[dim]
    dx = 1.0e-3
    grid = np.stack(np.meshgrid(*[np.arange(side) * dx] * dim, indexing="ij"), -1)
    x = grid.reshape(-1, dim) + 0.15 * dx * rng.standard_normal((side ** dim, dim))
    n = x.shape[0]
    sym = rng.standard_normal((n, dim, dim))
    return dict(
        x=x, h=1.3 * dx * (1.0 + 0.2 * rng.random(n)),
        v=rng.standard_normal((n, dim)), vo=rng.standard_normal((n, dim)),
        m=2.7e-6 * (1.0 + 0.2 * rng.random(n)), rho=2700.0 * (1.0 + 0.1 * rng.random(n)),
        c=5000.0 * (1.0 + 0.1 * rng.random(n)), e=1e5 * rng.random(n),
        p=1e8 * rng.standard_normal(n), P=equations.pack_symmetric(sym + sym.transpose(0, 2, 1)),
        R=equations.pack_symmetric(0.1 * (sym + sym.transpose(0, 2, 1)) ** 2))


def _listed_cloud(dim, seed=3):
    """The cloud's fields (x, v, vo, m, rho, h, c, e, p, P, R), its number of query
    particles (the rest are ghosts) and their gather list with a skin."""
    s = _cloud(dim, seed)
    fields = tuple(s[k] for k in ("x", "v", "vo", "m", "rho", "h", "c", "e", "p", "P", "R"))
    nq = s["x"].shape[0] - GHOSTS
    off, ind = neighbour_pairs(s["x"], s["h"], n_query=nq, skin=0.3 * s["h"].max())
    return fields, nq, off, ind


def _agree(a, b):
    """b equals a to round-off of a's largest entry (exactly where a is all zero: a term
    that is off)."""
    return np.abs(a - b).max() <= ROUND_OFF * np.abs(a).max()


def test_upper_pairs_hold_each_pair_once_and_keep_ghosts():
    s = _cloud(2)
    x, h = s["x"], s["h"]
    nq = x.shape[0] - GHOSTS
    skin = 0.3 * h.max()
    off, ind = neighbour_pairs(x, h, n_query=nq, skin=skin)
    rows = np.repeat(np.arange(nq), np.diff(off))
    full = {(min(i, j), max(i, j)) for i, j in zip(rows, ind)}
    hoff, hind = upper_pairs(off, ind, nq)
    half_rows = np.repeat(np.arange(nq), np.diff(hoff))
    half = list(zip(half_rows, hind))
    assert len(half) == len(set(half)) == len(full)
    assert set(half) == full
    assert all(j > i for i, j in half)
    bounds = half_pairs.chunk_bounds(hoff, 3)
    assert bounds[0] == 0 and bounds[-1] == nq and np.all(np.diff(bounds) >= 0)
    # filtered to a smaller skin: exactly the pairs within the support plus that skin,
    # in the list's order
    near = [(i, j) for i, j in half if np.linalg.norm(x[i] - x[j])
            < 0.5 * SUPPORT * (h[i] + h[j]) + 0.1 * skin]
    assert 0 < len(near) < len(half)
    noff, nind = pairs_within(hoff, hind, nq, x, h, skin=0.1 * skin)
    assert list(zip(np.repeat(np.arange(nq), np.diff(noff)), nind)) == near


#: Sets of terms (each compiles its own passes): (alpha, beta, artificial stress, its
#: exponent, 1/w(dp), XSPH eps, conductivity alpha_u) and whether L is summed (strength).
TERMS = {
    "every term": ((1.0, 2.0, True, 4, 1.3, 0.3, 0.5), True),
    "solid": ((1.0, 2.0, False, 4, 1.3, 0.0, 0.0), True),  # the 3-D block's benchmark
    "gas": ((1.0, 2.0, False, 4, 1.3, 0.0, 1.0), False),  # Sod and Noh
    "inviscid": ((0.0, 0.0, False, 4, 1.3, 0.0, 0.0), True),
}


@pytest.mark.parametrize("dim, terms, threads", [
    (1, "every term", 1), (2, "every term", 1), (3, "every term", 1),
    (1, "every term", 2), (2, "every term", 2), (3, "every term", 2),
    (3, "solid", 1), (3, "solid", 2), (2, "gas", 1), (3, "inviscid", 1)])
def test_half_passes_equal_the_gather_passes(dim, terms, threads):
    before = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        _compare(dim, *TERMS[terms])
    finally:
        numba.set_num_threads(before)


#: Chunks of a many-core machine's threads: on the small cloud a chunk's pairs reach
#: several chunks past its own.
MANY_CHUNKS = 37


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_half_passes_over_many_chunks_equal_the_gather_passes(dim):
    _compare(dim, *TERMS["every term"], n_chunks=MANY_CHUNKS)


def test_chunk_layout_rows_hold_every_row_a_chunk_reaches():
    (x, *_), nq, off, ind = _listed_cloud(2)
    hoff, hind = upper_pairs(off, ind, nq)
    layout = half_pairs.ChunkLayout(hoff, hind, nq, MANY_CHUNKS)
    b, tops, base, lowest = layout.bounds, layout.tops, layout.base, layout.lowest
    rows = np.repeat(np.arange(nq), np.diff(hoff))
    chunk = np.searchsorted(b, rows, side="right") - 1
    owned = hind < nq
    # every pair's owned neighbour lies in its chunk's rows, below its top
    assert np.all(hind[owned] < tops[chunk[owned]])
    assert np.all(tops >= b[1:]) and np.all(tops <= nq)
    assert np.array_equal(np.diff(base), tops - b[:-1] + 1)
    # lowest: every chunk reaching a chunk's first particle is counted
    for k in range(MANY_CHUNKS):
        reaching = [t for t in range(k + 1) if tops[t] > b[k]]
        assert not reaching or lowest[k] <= min(reaching)
    # the rows: each chunk's particles and at most one reach of the list past them (not
    # every particle per chunk, as a buffer per thread would hold)
    reach = int((hind[owned] - rows[owned]).max())
    assert base[-1] <= nq + MANY_CHUNKS * (reach + 1) < MANY_CHUNKS * x.shape[0] / 4


def test_results_do_not_depend_on_which_thread_takes_a_chunk():
    """The threads claim the chunks in turn (as they come free): a chunk's rows and the
    order of each particle's sum over them are the layout's, so the same chunks on one
    thread and on two give the same bits."""
    (x, v, vo, m, rho, h, c, e, p, P, R), nq, off, ind = _listed_cloud(3)
    hoff, hind = upper_pairs(off, ind, nq)
    options, full_L = TERMS["every term"]
    alpha, beta, use_R, n_exp, inv_wdp = options[:5]
    results = []
    before = numba.get_num_threads()
    try:
        for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
            numba.set_num_threads(threads)
            buffers = half_pairs.ScatterBuffers.for_pass(None, hoff, hind, nq, 3, True, True,
                                                         True, n_chunks=MANY_CHUNKS)
            record = half_pairs.PairRecord(hind.shape[0], nq, True, x.shape[0])
            forces = [np.zeros((nq, 3)), np.zeros(nq), np.zeros((nq, 3))]
            half_pairs.force_pass(0, 3, nq, hoff, hind, x, vo, m, rho, h, c, P, R, e, p,
                                  *options, *forces, buffers=buffers, record=record)
            rates = [np.zeros(nq), np.zeros(nq), np.zeros((nq, 3, 3)), np.zeros(nq)]
            half_pairs.material_pass(0, 3, nq, hoff, hind, x, v, vo, m, rho, h, c, P, R, p,
                                     True, full_L, alpha, beta, use_R, n_exp, inv_wdp,
                                     *rates, False, buffers=buffers, record=record)
            results.append(forces + rates)
    finally:
        numba.set_num_threads(before)
    assert np.abs(results[0][0]).max() > 0.0
    for a, b in zip(*results):
        assert np.array_equal(a, b)


def test_buffers_laid_out_for_another_list_are_refused():
    (x, v, vo, m, rho, h, c, e, p, P, R), nq, off, ind = _listed_cloud(2)
    hoff, hind = upper_pairs(off, ind, nq)
    noff, nind = pairs_within(hoff, hind, nq, x, h, skin=0.0)
    buffers = half_pairs.ScatterBuffers.for_pass(None, hoff, hind, nq, 2, True, True, True)
    record = half_pairs.PairRecord(hind.shape[0], nq, True, x.shape[0])
    out = [np.zeros((nq, 2)), np.zeros(nq), np.zeros((nq, 2))]
    with pytest.raises(ValueError, match="laid out for another list"):
        half_pairs.force_pass(0, 2, nq, noff, nind, x, vo, m, rho, h, c, P, R, e, p,
                              *TERMS["every term"][0], *out, buffers=buffers, record=record)


def test_a_record_refuses_more_particles_than_its_indices_hold():
    """The record's int32 neighbours hold 2^31 - 1 particles; more is refused at once."""
    assert half_pairs.PairRecord(4, 2, True, 2**31 - 1).j.dtype == np.int32
    with pytest.raises(ValueError, match="2147483648 particles on one rank .* more MPI"):
        half_pairs.PairRecord(4, 2, True, 2**31)


def _compare(dim, options, full_L, *, n_chunks=None):
    (x, v, vo, m, rho, h, c, e, p, P, R), nq, off, ind = _listed_cloud(dim)
    hoff, hind = upper_pairs(off, ind, nq)
    alpha, beta, use_R, n_exp, inv_wdp = options[:5]
    gather = [np.zeros((nq, dim)), np.zeros(nq), np.zeros((nq, dim))]
    equations.force_pass(0, dim, nq, off, ind, x, vo, m, rho, h, c, P, R, e, p,
                         x, vo, m, rho, h, c, P, R, e, p, *options, *gather, False, False)
    buffers = half_pairs.ScatterBuffers.for_pass(None, hoff, hind, nq, dim, True, True, True,
                                                 n_chunks=n_chunks)
    record = half_pairs.PairRecord(hind.shape[0], nq, alpha > 0.0 or beta > 0.0,
                                   x.shape[0])
    scatter = [np.zeros((nq, dim)), np.zeros(nq), np.zeros((nq, dim))]
    half_pairs.force_pass(0, dim, nq, hoff, hind, x, vo, m, rho, h, c, P, R, e, p, *options,
                          *scatter, buffers=buffers, record=record)
    assert np.abs(gather[0]).max() > 0.0
    for a, b in zip(gather, scatter):  # acceleration, conduction, XSPH
        assert _agree(a, b)
    # the record holds the pairs inside the support, and only those
    rows = np.repeat(np.arange(nq), np.diff(hoff))
    d = x[rows] - x[hind]
    inside = np.sum(d * d, axis=1) < (h[rows] + h[hind]) ** 2
    assert np.array_equal(record.count, np.bincount(rows[inside], minlength=nq))
    for volume_rate in (False, True):
        ref = [np.zeros(nq), np.zeros(nq), np.zeros((nq, 3, 3)), np.zeros(nq)]
        equations.material_pass(0, dim, nq, off, ind, x, v, h, vo, rho, c, P, R, p,
                                x, v, m, rho, h, vo, c, True, full_L, alpha, beta, use_R,
                                n_exp, inv_wdp, *ref, False, volume_rate)
        for rec in (record, None):  # the force pass's pairs, or the list evaluated
            out = [np.zeros(nq), np.zeros(nq), np.zeros((nq, 3, 3)), np.zeros(nq)]
            half_pairs.material_pass(0, dim, nq, hoff, hind, x, v, vo, m, rho, h, c, P, R,
                                     p, True, full_L, alpha, beta, use_R, n_exp, inv_wdp,
                                     *out, volume_rate, buffers=buffers, record=rec)
            for a, b in zip(ref, out):  # work, deviatoric work, L, drho
                assert _agree(a, b)


@pytest.mark.parametrize("dim", [2, 3])
def test_scaled_gather_passes_scale_the_stress_terms_only(dim):
    """query_scale / neighbour_scale (the source pairs' consistency factors) equal a pass of
    the stress terms scaled (query sums, or the neighbours' masses) plus a pass of the
    viscosity and XSPH unscaled: the two-pass form the factors replaced."""
    (x, v, vo, m, rho, h, c, e, p, P, R), nq, off, ind = _listed_cloud(dim, seed=5)
    n = x.shape[0]
    rng = np.random.default_rng(1)
    factor = 0.75 + 0.5 * rng.random(n)
    zero_P, zero_R = np.zeros_like(P), np.zeros_like(R)

    def forces(P_, R_, mn, alpha, beta, use_R, xsph, **scales):
        out = [np.zeros((nq, dim)), np.zeros(nq), np.zeros((nq, dim))]
        equations.force_pass(0, dim, nq, off, ind, x, vo, m, rho, h, c, P_, R_, e, p,
                             x, vo, mn, rho, h, c, P_, R_, e, p, alpha, beta, use_R, 4, 1.3,
                             xsph, 0.0, *out, False, False, **scales)
        return out

    def rates(P_, R_, p_, mn, alpha, beta, use_R, **scales):
        out = [np.zeros(nq), np.zeros(nq), np.zeros((nq, 3, 3)), np.zeros(nq)]
        equations.material_pass(0, dim, nq, off, ind, x, v, h, vo, rho, c, P_, R_, p_,
                                x, v, mn, rho, h, vo, c, True, True, alpha, beta, use_R, 4,
                                1.3, *out, False, False, **scales)
        return out

    # query factors: the stress part's sums times the factor, the viscous part unscaled
    stress = forces(P, R, m, 0.0, 0.0, True, 0.0)
    viscous = forces(zero_P, zero_R, m, 1.0, 2.0, False, 0.3)
    fused = forces(P, R, m, 1.0, 2.0, True, 0.3, query_scale=factor[:nq])
    assert _agree(factor[:nq, None] * stress[0] + viscous[0], fused[0])
    assert _agree(viscous[2], fused[2])  # XSPH
    stress = rates(P, R, p, m, 0.0, 0.0, True)
    viscous = rates(zero_P, zero_R, np.zeros_like(p), m, 1.0, 2.0, False)
    fused = rates(P, R, p, m, 1.0, 2.0, True, query_scale=factor[:nq])
    scaled = factor[:nq]
    assert _agree(scaled * stress[0] + viscous[0], fused[0])  # work
    assert _agree(scaled * stress[1], fused[1])  # deviatoric work
    assert _agree(scaled[:, None, None] * stress[2], fused[2])  # L
    assert _agree(scaled * stress[3], fused[3])  # drho
    # neighbour factors: the stress part with the neighbours' masses scaled
    stress = forces(P, R, factor * m, 0.0, 0.0, True, 0.0)
    viscous = forces(zero_P, zero_R, m, 1.0, 2.0, False, 0.3)
    fused = forces(P, R, m, 1.0, 2.0, True, 0.3, neighbour_scale=factor)
    assert _agree(stress[0] + viscous[0], fused[0])
    stress = rates(P, R, p, factor * m, 0.0, 0.0, True)
    viscous = rates(zero_P, zero_R, np.zeros_like(p), m, 1.0, 2.0, False)
    fused = rates(P, R, p, m, 1.0, 2.0, True, neighbour_scale=factor)
    assert _agree(stress[0] + viscous[0], fused[0])
    for a, b in zip(stress[1:], fused[1:]):
        assert _agree(a, b)
    # and without factors the pass is the unscaled one
    plain = forces(P, R, m, 1.0, 2.0, True, 0.3)
    assert _agree(plain[0], forces(P, R, m, 1.0, 2.0, True, 0.3,
                                  query_scale=np.ones(nq))[0])
