"""SPH solids: elastic wave speed, free two-body collision, colliding rubber rings."""

import numpy as np
import pytest

from dolfinx_sph.materials.layout import P_RHO0
from dolfinx_sph.sph import SPHSolver, Sources
from dolfinx_sph.sph.equations import stress_terms, symmetric_size, unpack_symmetric
from dolfinx_sph.sph.problems import elastic_bar_1d, run_rubber_rings, two_blocks_2d


def _principal_stress_states(dim, rng):
    """Cauchy stresses of every kind of principal state: random ones, all compressive,
    all tensile, uniaxial tension and compression, repeated principal stresses, a tiny
    principal stress beside large ones, and zero; rotated at random."""
    n_random = 400
    sym = rng.standard_normal((n_random, dim, dim))
    states = list(sym + sym.transpose(0, 2, 1))
    diagonals = [np.full(dim, -1.0), np.full(dim, 1.0), np.zeros(dim)]
    diagonals += [np.eye(dim)[0], -np.eye(dim)[0]]
    if dim == 3:
        diagonals += [np.array(d) for d in ((1.0, 1.0, -1.0), (-1.0, -1.0, 1.0),
                                            (2.0, 1e-9, -1.0), (-2.0, -1e-9, 1.0),
                                            (1.0, 1.0, 0.0), (3.0, -1e-12, -1e-12))]
    if dim == 2:
        diagonals += [np.array(d) for d in ((1.0, -1.0), (2.0, 1e-9), (-2.0, 1e-9))]
    for d in diagonals:
        for _ in range(20):
            q, _ = np.linalg.qr(rng.standard_normal((dim, dim)))
            states.append(q @ np.diag(d) @ q.T)
    return 1e8 * np.array(states)


@pytest.mark.parametrize("dim", [1, 2, 3])
def test_artificial_stress_is_epsilon_times_the_tensile_principal_stresses(dim):
    """Monaghan (2000): in the principal frame R^kk = -epsilon sigma^kk / rho^2 where
    sigma^kk > 0, else 0, rotated back (here against numpy's eigendecomposition)."""
    rng = np.random.default_rng(7)
    sigma = _principal_stress_states(dim, rng)
    n = sigma.shape[0]
    rho = 1000.0 * (1.0 + rng.random(n))
    p = -np.trace(sigma, axis1=1, axis2=2) / 3.0
    S = sigma + p[:, None, None] * np.eye(dim)
    epsilon = 0.3
    P = np.zeros((n, symmetric_size(dim)))
    R = np.zeros((n, symmetric_size(dim)))
    stress_terms(dim, n, p, S, rho, True, epsilon, P, R)
    P, R = unpack_symmetric(P, dim), unpack_symmetric(R, dim)
    size = np.abs(P).max(axis=(1, 2))
    assert np.all(np.abs(P - sigma / rho[:, None, None] ** 2).max(axis=(1, 2))
                  <= 1e-14 * size)
    w, V = np.linalg.eigh(P)
    expected = np.einsum("nk,nak,nbk->nab", -epsilon * np.maximum(w, 0.0), V, V)
    assert np.all(np.abs(R - expected).max(axis=(1, 2)) <= 1e-13 * epsilon * size)


def test_elastic_wave_speed_in_bar():
    setup = elastic_bar_1d(n=100)
    solver = setup.solver()
    ps = solver.ps
    probes = (0.3, 0.7)
    bar = ps.flags == 0
    gids = [int(ps.gid[bar][np.argmin(np.abs(ps.x[bar, 0] - q))]) for q in probes]
    x0 = [float(ps.x[ps.gid == g, 0][0]) for g in gids]
    arrival = {}

    def record(sol):
        for g in gids:
            i = np.nonzero(sol.ps.gid == g)[0][0]
            if g not in arrival and sol.ps.v[i, 0] >= 0.5 * setup.info["v_piston"]:
                arrival[g] = sol.time

    solver.run(setup.t_end, callback=record)
    speed = (x0[1] - x0[0]) / (arrival[gids[1]] - arrival[gids[0]])
    assert speed == pytest.approx(setup.info["c_p"], rel=0.02)


def test_two_body_collision_conserves_momentum_and_energy():
    setup = two_blocks_2d(n=10)
    solver = setup.solver()
    p0 = solver.momentum()
    scale = float(np.sum(solver.ps.m * np.linalg.norm(solver.ps.v, axis=1)))
    e0 = solver.kinetic_energy() + solver.internal_energy()
    solver.run(setup.t_end)
    ps = solver.ps
    assert np.abs(solver.momentum() - p0).max() <= 1e-12 * scale
    e1 = solver.kinetic_energy() + solver.internal_energy()
    assert abs(e1 - e0) <= 1e-12 * e0  # exact pair work (docs/sph.md)
    # the blocks met and bounced: each one's mean velocity changed sign
    v = [ps.v[ps.body == b, 0].mean() for b in (0, 1)]
    assert v[0] < 0.0 < v[1]


def test_rebuilding_the_lists_between_steps_changes_only_round_off():
    """Rebuilds (the particles reordered by cell) between the steps of a collision leave
    the motion as it is, to round-off: the lists hold the same pairs within the support
    whenever they are built, and the skin's pairs add nothing."""
    plain = two_blocks_2d(n=10).solver()
    rebuilt = two_blocks_2d(n=10).solver()
    dt = plain.stable_dt()
    builds = rebuilt.neighbours.n_builds
    for k in range(60):
        plain.step(dt)
        rebuilt.step(dt)
        if k % 7 == 3:
            rebuilt.rebuild_neighbours()
    assert rebuilt.neighbours.n_builds >= builds + 8
    order = [np.argsort(s.ps.gid[: s.ps.n_owned]) for s in (plain, rebuilt)]
    for name in ("x", "v", "rho", "e", "S"):
        a, b = (getattr(s.ps, name)[: s.ps.n_owned][o] for s, o in zip((plain, rebuilt), order))
        assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max(), name


def test_time_step_is_the_smaller_bound_and_nan_states_are_refused():
    """stable_dt = min(cfl h / (c_L + |v|), 0.25 sqrt(h / |a|)) with c_L the longitudinal
    speed sqrt(c^2 + 4G/(3 rho)), over the owned particles, against a numpy evaluation
    on a colliding pair of blocks (moved, accelerated); each bound decides in turn, and a
    NaN velocity is refused with a one-line error."""
    from dolfinx_sph.materials.layout import P_G
    from dolfinx_sph.sph.solver import ACCEL_FACTOR
    setup = two_blocks_2d(n=10)
    solver = setup.solver()
    solver.run(0.5 * setup.t_end)
    ps = solver.ps
    no = ps.n_owned
    G = solver.table.params[ps.mat[:no], P_G]
    c_l = np.sqrt(ps.c[:no] ** 2 + 4.0 * G / (3.0 * ps.rho[:no]))
    speed = solver.cfl * np.min(ps.h[:no] / (c_l + np.linalg.norm(ps.v[:no], axis=1)))
    accel = ACCEL_FACTOR * np.min(np.sqrt(ps.h[:no] / np.linalg.norm(solver.acc, axis=1)))
    assert solver.stable_dt() == pytest.approx(min(speed, accel), rel=1e-14)
    solver.acc *= 1e8 * (speed / accel) ** 2  # now the acceleration bound decides
    assert solver.stable_dt() == pytest.approx(accel * 1e-4 * accel / speed, rel=1e-12)
    ps.v[3, 1] = np.nan
    with pytest.raises(FloatingPointError, match="time step nan is not positive"):
        solver.stable_dt()


def test_time_step_bounds_in_claimed_chunks_equal_one_pass():
    """The threaded stable-step bounds (1 to 37 chunks, more than the points) equal the
    one-thread pass bit for bit, and a NaN speed in any chunk makes the speed bound NaN."""
    import numba
    from dolfinx_sph.sph import solver as solver_module
    rng = np.random.default_rng(2)
    n = 211
    h = 1e-3 * (1.0 + rng.random(n))
    c = 5e3 * (1.0 + rng.random(n))
    rho = 2.7e3 * (1.0 + 0.1 * rng.random(n))
    v = 100.0 * rng.standard_normal((n, 3))
    acc = 1e6 * rng.standard_normal((n, 3))
    acc[::3] = 0.0  # no acceleration bound from these
    mat = (np.arange(n) % 2).astype(np.int32)
    shear = np.array([26e9, 80e9])
    args = (n, h, c, rho, v, acc, mat, shear)
    cl = np.sqrt(c ** 2 + 4.0 * shear[mat] / (3.0 * rho))
    moving = np.linalg.norm(acc, axis=1) > 0.0
    expected = solver_module._stable_step_serial(1, 1, *args)
    assert expected[0] == pytest.approx(np.min(h / (cl + np.linalg.norm(v, axis=1))),
                                        rel=1e-15)
    assert expected[1] == pytest.approx(np.min(np.sqrt(h / np.linalg.norm(acc, axis=1))
                                               [moving]), rel=1e-15)
    for threads in range(1, numba.get_num_threads() + 1):
        for n_chunks in (1, 7, 37, n + 3):
            assert solver_module._stable_step_threads(threads, n_chunks, *args) == expected
    v[n - 2, 1] = np.nan  # in the last chunk
    for n_chunks in (1, 7, n + 3):
        speed, _ = solver_module._stable_step_threads(numba.get_num_threads(), n_chunks, *args)
        assert np.isnan(speed)


def test_source_particles_get_exact_reaction():
    """Half of a block given as sources: forces on owned + reactions on sources sum to 0."""
    setup = two_blocks_2d(n=8, gap_dx=0.0)
    full = setup.solver()
    ps = full.ps
    ps.v[:, 1] = 0.3 * np.sin(300.0 * ps.x[:, 0])  # some shear and compression
    ps.rho[:] *= 1.0 + 0.01 * np.cos(400.0 * ps.x[:, 1])
    from dolfinx_sph.materials import eos_update
    eos_update(setup.table.params, setup.table.kinds, ps.mat, ps.rho, ps.e, ps.burn, ps.p,
               ps.c)
    src = ps.body == 1
    real = ps.select(~src)
    sources = Sources(ps.x[src], ps.v[src], ps.m[src], ps.rho[src], ps.h[src], ps.c[src],
                      ps.p[src], ps.S[src])
    solver = type(full)(real, setup.table, alpha=1.0, beta=2.0)
    solver.ps.p[:] = ps.p[~src]
    reaction = solver.compute_forces(sources=sources)
    f_real = solver.ps.m[:, None] * solver.acc
    total = f_real.sum(axis=0) + reaction.sum(axis=0)
    assert np.abs(total).max() <= 1e-12 * np.abs(f_real).sum()
    # the owned particles feel the same force as with the sources as real neighbours
    full.compute_forces()
    f_full = full.ps.m[:, None] * full.acc
    by_gid = {int(g): k for k, g in enumerate(full.ps.gid)}
    idx = [by_gid[int(g)] for g in solver.ps.gid]
    assert np.allclose(f_real, f_full[idx], rtol=1e-10, atol=1e-12 * np.abs(f_full).max())


def test_a_frame_moves_every_source_of_a_particle_with_it():
    """Sources.frame: a particle's source pairs see every source moving with the frame's
    velocity at that particle. A frame of one uniform velocity U gives the forces,
    reactions, rates and pair work of the sources moving with U (the pair terms depend on
    velocity differences only), and source_resultant holds each paired particle's
    resultant from the sources. The particles' velocities are left as they were."""
    setup = two_blocks_2d(n=8, gap_dx=0.0)
    ps = setup.solver().ps
    ps.v[:, 1] = 0.3 * np.sin(300.0 * ps.x[:, 0])
    src = ps.body == 1
    U = np.array([-2.0, 0.7])
    args = (ps.x[src], np.tile(U, (int(src.sum()), 1)), ps.m[src], ps.rho[src], ps.h[src],
            ps.c[src], ps.p[src], ps.S[src])
    results = []

    def by_id(particles, values):  # the list build reorders the particles
        return values[np.argsort(particles.gid)]

    for frame in (None, lambda x: np.tile(U, (len(x), 1))):
        solver = SPHSolver(ps.select(~src), setup.table, alpha=1.0, beta=2.0)
        moving = list(args)
        if frame is not None:
            moving[1] = np.zeros_like(args[1])  # ignored: the frame gives the velocities
        sources = Sources(*moving, want_energy=True, frame=frame)
        v_before = by_id(solver.ps, solver.ps.v)
        reaction = solver.compute_forces(sources=sources)
        # the passes shift the paired rows in place: they are put back bit for bit
        assert np.array_equal(by_id(solver.ps, solver.ps.v), v_before)
        acc = solver.acc.copy()
        resultant = solver.source_resultant
        solver.kick_drift(1e-8)
        v_before = by_id(solver.ps, solver.ps.v)
        moved = Sources(*moving, want_energy=True, frame=frame)
        moved.previous = sources
        solver.update_material(1e-8, sources=moved)
        assert np.array_equal(by_id(solver.ps, solver.ps.v), v_before)
        results.append((reaction, acc, resultant, solver.ps.e.copy(), moved.energy.copy()))
    (r0, a0, none, e0, s0), (r1, a1, (rows, force), e1, s1) = results
    assert none is None
    for plain, framed in ((r0, r1), (a0, a1), (e0, e1), (s0, s1)):
        assert np.allclose(framed, plain, rtol=1e-12, atol=1e-12 * np.abs(plain).max())
    assert np.abs(s0).max() > 0.0  # the sources' half of the pair work is there
    assert len(rows) > 0
    assert np.abs(force.sum(axis=0) + r1.sum(axis=0)).max() <= 1e-12 * np.abs(r1).sum()
    with pytest.raises(ValueError, match="frame must be a callable"):
        Sources(*args, frame=U)
    with pytest.raises(ValueError, match="frame and friction cannot be combined"):
        Sources(*args, face=args[0], normal=np.tile([1.0, 0.0], (len(args[0]), 1)),
                friction=0.1, frame=lambda x: x)


@pytest.mark.parametrize("contact", [False, True], ids=["tied", "gated"])
@pytest.mark.parametrize("subset", [False, True], ids=["searched", "filtered"])
def test_a_redo_with_fewer_sources_equals_a_full_pass_with_them(contact, subset):
    """compute_forces(sources_only=True), the contact mode's second pass: the kept particle
    terms plus the remaining sources' give the forces and reactions of a whole pass, when
    it searches the remaining sources' pairs and when it filters the first pass's
    (Sources.subset_of), tied and with the contact gate and the consistency factors."""
    setup = two_blocks_2d(n=8, gap_dx=0.0)
    ps = setup.particles
    ps.v[:, 1] = 0.3 * np.sin(300.0 * ps.x[:, 0])
    src = ps.body == 1
    arrays = [a[src] for a in (ps.x, ps.v, ps.m, ps.rho, ps.h, ps.c, ps.p, ps.S)]
    options = {}
    if contact:
        # the gate keeps block 0's last column (as in the test below); normals along -x
        n_src = int(src.sum())
        face_x = ps.x[src, 0].min() - 0.6 * setup.info["dx"]
        options = dict(face=np.tile([face_x, 0.0], (n_src, 1)),
                       normal=np.tile([-1.0, 0.0], (n_src, 1)), consistent=True)
    keep = np.flatnonzero(np.arange(int(src.sum())) % 3 != 0)  # drop a third of them

    def kept_sources():
        return Sources(*(a[keep] for a in arrays),
                       **{k: v[keep] if k != "consistent" else v for k, v in options.items()})

    solver = type(setup.solver())(ps.select(~src), setup.table, alpha=1.0, beta=2.0)
    with pytest.raises(RuntimeError, match="sources_only"):
        solver.compute_forces(sources=Sources(*arrays, **options), sources_only=True)
    first = Sources(*arrays, **options)
    solver.compute_forces(sources=first)
    fewer = kept_sources()
    if subset:
        fewer.subset_of = (first, keep)
    redo = solver.compute_forces(sources=fewer, sources_only=True)
    fresh = type(solver)(ps.select(~src), setup.table, alpha=1.0, beta=2.0)
    whole = fresh.compute_forces(sources=kept_sources())
    scale = np.abs(fresh.acc).max()
    assert np.abs(redo).max() > 0.0 and scale > 0.0
    assert np.abs(solver.acc - fresh.acc).max() <= 1e-12 * scale
    assert np.abs(redo - whole).max() <= 1e-12 * np.abs(whole).max()
    # and the reactions still balance the forces on the particles
    total = (solver.ps.m[:, None] * solver.acc).sum(axis=0) + redo.sum(axis=0)
    assert np.abs(total).max() <= 1e-12 * np.abs(redo).sum()


def test_restrict_columns_equals_numpy():
    """neighbours.restrict_columns: each row's entries whose column survives, renamed, in
    their order, as a numpy filter of the pairs gives (rows without survivors empty)."""
    from dolfinx_sph.sph.neighbours import restrict_columns

    rng = np.random.default_rng(6)
    counts = rng.integers(0, 6, 40)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    indices = rng.integers(0, 30, offsets[-1]).astype(np.int64)
    new_index = np.full(30, -1, dtype=np.int64)
    kept = rng.permutation(30)[:17]
    new_index[kept] = np.arange(17)
    off, ind = restrict_columns(offsets, indices, new_index)
    rows = np.repeat(np.arange(40), counts)
    survive = new_index[indices] >= 0
    assert np.array_equal(ind, new_index[indices[survive]])
    assert np.array_equal(np.diff(off), np.bincount(rows[survive], minlength=40))
    assert 0 < len(ind) < len(indices)


def test_contact_sources_act_only_once_the_particle_volume_reaches_the_face():
    """Sources with a face (contact): a particle interacts with them only while its height
    above the face is below half its spacing; the reactions stay exact."""
    setup = two_blocks_2d(n=8, gap_dx=0.0)
    full = setup.solver()
    ps = full.ps
    ps.v[:, 0] = np.where(ps.body == 0, 5.0, 0.0)  # block 0 approaches block 1
    src = ps.body == 1
    real = ps.select(~src)
    dx = setup.info["dx"]
    # a face just left of block 1's (0.1 dx): block 0's last column reaches it (height
    # 0.4 dx), the one before does not (1.4 dx)
    face_x = ps.x[src, 0].min() - 0.6 * dx
    normal = np.tile([-1.0, 0.0], (int(src.sum()), 1))
    face = np.tile([face_x, 0.0], (int(src.sum()), 1))
    args = (ps.x[src], ps.v[src], ps.m[src], ps.rho[src], ps.h[src], ps.c[src], ps.p[src],
            ps.S[src])
    solver = type(full)(real, setup.table, alpha=1.0, beta=2.0)
    tied = solver.compute_forces(sources=Sources(*args))
    touched_tied = np.flatnonzero(np.abs(solver.acc).sum(axis=1) > 0.0)
    gated = solver.compute_forces(sources=Sources(*args, face=face, normal=normal))
    f_real = solver.ps.m[:, None] * solver.acc
    assert np.abs(f_real.sum(axis=0) + gated.sum(axis=0)).max() <= 1e-12 * np.abs(f_real).sum()
    height = face_x - solver.ps.x[:, 0]
    spacing = np.sqrt(solver.ps.m / setup.table.params[0, P_RHO0])  # reference density
    reaching = height < 0.5 * spacing
    # the sources' kernels reach over two spacings into block 0; only its last column
    # keeps them
    assert reaching.sum() == 8 and len(touched_tied) > reaching.sum()
    assert np.all(solver.acc[~reaching] == 0.0)
    assert np.all(np.abs(solver.acc[reaching]).sum(axis=1) > 0.0)
    assert np.abs(gated).sum() < np.abs(tied).sum()
    with pytest.raises(ValueError, match="pass normal too"):
        Sources(*args, face=face)
    with pytest.raises(ValueError, match="pass normal too"):
        Sources(*args, consistent=True)
    # Coulomb's cap: block 0 slides along the face at 3 m/s, so its approaching pairs'
    # viscosity pulls it along y; with friction each particle's y force is at most mu
    # times its push along the normal (-x), and the reactions still balance
    solver.ps.v[:, 1] = 3.0
    solver.compute_forces(sources=Sources(*args, face=face, normal=normal))
    shear = np.abs(solver.ps.m * solver.acc[:, 1]).max()
    for mu in (0.0, 0.05):
        react = solver.compute_forces(sources=Sources(*args, face=face, normal=normal,
                                                      friction=mu))
        f = solver.ps.m[:, None] * solver.acc
        push = np.maximum(-f[:, 0], 0.0)
        assert np.all(np.abs(f[:, 1]) <= mu * push + 1e-12 * np.abs(f).max())
        assert np.abs(f.sum(axis=0) + react.sum(axis=0)).max() <= 1e-12 * np.abs(react).sum()
        if mu > 0.0:  # some particles slide on the cone
            assert np.any((push > 0.0) & np.isclose(np.abs(f[:, 1]), mu * push, rtol=1e-12))
    assert shear > 0.05 * push.max()  # the cap acted
    with pytest.raises(ValueError,
                       match="friction = -0.1: the Coulomb coefficient must be a finite number"):
        Sources(*args, face=face, normal=normal, friction=-0.1)


def _half_plane_with_fine_sources(consistent):
    """Particles (spacing dx, h = 1.3 dx) right of x = 0 and sources on a 4 times finer
    lattice left of it (the virtual particles of cells of dx / 4), all at one pressure.

    Returns:
        (first-row and second-row accelerations along x within the middle of the block,
        the one-sided scale 2 p / rho |sum_j V_j dW/dx| of the first row, the momentum
        balance |sum f + sum reaction| / sum |f|).
    """
    from dolfinx_sph.materials import MaterialTable, elastic
    from dolfinx_sph.sph import SPHSolver, box

    dx, rho, pressure = 1.0e-3, 2700.0, 1.0e8
    material = elastic(rho, 70.0e9, 0.0)
    real = box([0.0, 0.0], [12 * dx, 24 * dx], dx, rho, eta=1.3)
    fine = 0.25 * dx
    src = box([-4 * dx, 0.0], [0.0, 24 * dx], fine, rho, eta=1.3)
    n = src.n_owned
    sources = Sources(src.x, np.zeros((n, 2)), src.m, src.rho, np.full(n, 1.3 * dx),
                      np.full(n, 5000.0), np.full(n, pressure),
                      normal=np.tile([1.0, 0.0], (n, 1)), consistent=consistent)
    solver = SPHSolver(real, MaterialTable([material]), alpha=1.0, beta=2.0)
    solver.ps.p[:] = pressure
    reaction = solver.compute_forces(sources=sources)
    ps = solver.ps
    f = ps.m[:, None] * solver.acc
    middle = np.abs(ps.x[:, 1] - 12 * dx) < 4 * dx
    rows = [middle & np.isclose(ps.x[:, 0], (k + 0.5) * dx) for k in (0, 1)]
    one_sided = 2.0 * pressure / rho * 0.4504 / dx  # cubic spline, eta 1.3, first row
    balance = np.abs(f.sum(axis=0) + reaction.sum(axis=0)).max() / np.abs(f).sum()
    return [solver.acc[r, 0] for r in rows], one_sided, balance


def test_consistent_sources_keep_a_uniform_stress_in_equilibrium():
    """Sources on a finer lattice than the particles (FE cells of a quarter spacing, one virtual
    particle each) leave the interface rows' kernel sums short: in a uniform pressure the first
    row is drawn towards the sources and the second pushed away, by 4.6 % and 3.5 % of the first
    row's one-sided force (lattice sums). With ``consistent`` the pairs' factor removes it to
    round-off, the reactions staying exact."""
    (first, second), scale, balance = _half_plane_with_fine_sources(False)
    assert np.all(np.abs(first / scale + 0.046) < 0.005)
    assert np.all(np.abs(second / scale - 0.035) < 0.005)
    assert balance < 1e-12
    (first, second), scale, balance = _half_plane_with_fine_sources(True)
    assert np.abs(np.concatenate([first, second])).max() < 1e-9 * scale
    assert balance < 1e-12


#: Rings resolution for the test: 5 particle layers through the wall (the paper uses
#: more); the tensile clumping without artificial stress shows up from this resolution.
RINGS_DX = 2.0e-3
#: The rings touch at about 3 ms and have bounced apart (centre-of-mass velocities
#: reversed) by 10 ms at this resolution.
RINGS_T_END = 0.012


@pytest.fixture(scope="module", params=[True, False], ids=["artificial_stress", "none"])
def rings(request):
    return request.param, run_rubber_rings(dx=RINGS_DX, artificial=request.param,
                                           t_end=RINGS_T_END)


def test_rubber_rings(rings):
    """Gray, Monaghan & Swift (2001), verification.md §4: with artificial stress the rings
    bounce apart intact; without it tensile clumping tears particles from their neighbours.
    """
    artificial, run = rings
    ps = run["solver"].ps
    kept, parts, worst, v0 = run["kept"], run["parts"], run["energy_error"], run["v0"]
    # pair work = exact counterpart of the pair forces (artificial stress and viscosity
    # included): kinetic + internal energy is constant to round-off, far inside the 2 %
    # the benchmark asks for
    assert worst < 1e-10
    if artificial:
        v = [float(ps.v[ps.body == b, 0].mean()) for b in (0, 1)]
        assert v0[0] > 0.0 > v0[1]
        assert v[0] < -0.3 * v0[0] and v[1] > -0.3 * v0[1]  # bounced
        assert parts == [1, 1]
        assert kept >= 0.5
    else:
        assert kept < 0.5 or parts != [1, 1]
