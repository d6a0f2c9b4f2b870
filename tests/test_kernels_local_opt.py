"""Batched local B-spline optimiser (rapid_kernels.local_opt): cost and gradient against
the numpy reference and finite differences; optimised plans clear a pillar across the
straight line at fine sampling; the preallocated gate equals FeasibilityGate. Both
layouts of the optimiser (a thread a drone, a block a drone: rapid_kernels.
local_opt_block) on every device; the block one against the thread one."""

import numpy as np
import pytest

from local_cases import esdf_of, pillar_maps
from rapid_kernels import bspline as bs
from rapid_kernels import local_opt as lo
from rapid_kernels.feasibility import EsdfGrids, FeasibilityGate, Limits, trilinear_reference

SHAPE = (24, 20, 12)
RES = 0.2


def _random_problem(rng, B, n=12):
    esdf = rng.uniform(-0.6, 1.5, (B,) + SHAPE).astype(np.float32)
    origins = rng.uniform(-3, 3, (B, 3)).astype(np.float32)
    centre = origins + np.array(SHAPE) * RES / 2
    # smooth-ish splines through the map, some limits violated, some points near obstacles
    steps = rng.normal(0, 0.12, (B, n, 3)) + rng.normal(0, 0.15, (B, 1, 3))
    Q = centre[:, None] - steps.cumsum(1).mean(1, keepdims=True) + steps.cumsum(1)
    par = np.stack([lo.LocalOptParams().row(rng.uniform(0.5, 2.0)) for _ in range(B)])
    par[:, lo.PAR_VLIM] = rng.uniform(0.5, 3.0, B)
    par[:, lo.PAR_ALIM] = rng.uniform(1.0, 10.0, B)
    par[:, lo.PAR_JLIM] = rng.uniform(5.0, 50.0, B)
    target = Q[:, -1] + rng.normal(0, 0.5, (B, 3))
    target_v = rng.normal(0, 1.0, (B, 3))
    return esdf, origins, Q, par, target, target_v


METHODS = ["thread", "block"]


@pytest.mark.parametrize("method", METHODS)
def test_cost_and_grad_match_reference(device, method):
    rng = np.random.default_rng(3)
    B, n = 40, 12
    esdf, org, Q, par, tg, tv = _random_problem(rng, B, n)
    opt = lo.LocalOptimizer(B, n, map_shape=SHAPE, resolution=RES, device=device, method=method)
    costs, grad = opt.cost_and_grad(esdf, org, Q, par, tg, tv)
    Q32 = Q.astype(np.float32).astype(np.float64)
    for b in range(B):
        c_ref, g_ref = lo.cost_and_grad_reference(Q32[b], par[b].astype(np.float32), tg[b].astype(np.float32),
                                                  tv[b].astype(np.float32), esdf[b], org[b], RES)
        np.testing.assert_allclose(costs[b], c_ref, rtol=2e-4, atol=1e-4)
        scale = np.abs(g_ref).max() + 1.0
        np.testing.assert_allclose(grad[b], g_ref, atol=2e-4 * scale)
        assert not grad[b, :lo.N_FIXED].any()


def test_reference_gradient_is_the_derivative():
    """Central differences of the float64 reference cost, every term active."""
    rng = np.random.default_rng(4)
    esdf, org, Q, par, tg, tv = _random_problem(rng, 6)
    eps = 1e-6
    checked = 0
    for b in range(6):
        c, g = lo.cost_and_grad_reference(Q[b], par[b], tg[b], tv[b], esdf[b], org[b], RES)
        assert c[1] > 0 and c[2] > 0  # collision and dynamics terms are active
        fd = np.zeros_like(Q[b])
        for i in range(lo.N_FIXED, Q.shape[1]):
            for j in range(3):
                e = np.zeros_like(Q[b])
                e[i, j] = eps
                fp = lo.cost_and_grad_reference(Q[b] + e, par[b], tg[b], tv[b], esdf[b], org[b], RES)[0][4]
                fm = lo.cost_and_grad_reference(Q[b] - e, par[b], tg[b], tv[b], esdf[b], org[b], RES)[0][4]
                fd[i, j] = (fp - fm) / (2 * eps)
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-4 * (np.abs(fd).max() + 1))
        checked += 1
    assert checked == 6


def _straight_guess(pos, vel, n, dt=0.1):
    k = np.arange(n) - 1.0
    return pos[:, None] + vel[:, None] * (k[None, :, None] * dt)


@pytest.mark.parametrize("method", METHODS)
def test_lbfgs_lowers_the_cost_and_keeps_the_start(device, method):
    rng = np.random.default_rng(5)
    B, n = 16, 18
    occ, org, pos, vel, ref, _ = pillar_maps(B, rng, ahead=(4.0, 5.0))
    esdf = esdf_of(occ, device=device)
    Q0 = _straight_guess(pos, vel, n)
    target = Q0[:, -2]
    par = np.tile(lo.LocalOptParams().row(1.0), (B, 1))
    opt = lo.LocalOptimizer(B, n, map_shape=occ.shape[1:], resolution=RES, device=device, method=method)
    c0, _ = opt.cost_and_grad(esdf, org, Q0, par, target, vel)
    Q, c, iters = opt.optimize(esdf, org, Q0, par, target, vel)
    assert (iters > 0).all()
    assert (c[:, 4] < c0[:, 4]).all()
    np.testing.assert_array_equal(Q[:, :lo.N_FIXED], Q0[:, :lo.N_FIXED].astype(np.float32))


@pytest.mark.parametrize("method", METHODS)
def test_optimised_splines_clear_a_pillar(device, method):
    """A pillar (r 0.3-0.6 m) 4-5 m ahead across the straight line of a drone at 3.5 m/s
    (a sidestep that the limits allow): the optimiser alone, from the straight line,
    returns splines whose ESDF stays >= d_min at 0.0015 s samples, for nearly every drone,
    and the line itself collides for every one."""
    rng = np.random.default_rng(6)
    B, n = 24, 18
    occ, org, pos, vel, ref, _ = pillar_maps(B, rng, ahead=(4.0, 5.0))
    esdf = esdf_of(occ, device=device)
    E = esdf.numpy().copy().reshape(occ.shape)
    Q0 = _straight_guess(pos, vel, n)
    par = np.tile(lo.LocalOptParams().row(1.0), (B, 1))
    opt = lo.LocalOptimizer(B, n, map_shape=occ.shape[1:], resolution=RES, device=device, method=method)
    Q, c, _ = opt.optimize(esdf, org, Q0, par, Q0[:, -2], vel)
    t = np.linspace(0.0, (n - 3) * 0.1, 1001)
    clear_line, clear = [], []
    for b in range(B):
        p_line = bs.evaluate_reference(Q0[b], t, 0.1)[0][0]
        p = bs.evaluate_reference(Q[b], t, 0.1)[0][0]
        clear_line.append(trilinear_reference(E[b], org[b], RES, p_line)[0].min())
        clear.append(trilinear_reference(E[b], org[b], RES, p)[0].min())
    clear_line, clear = np.array(clear_line), np.array(clear)
    assert (clear_line < 0).all()
    assert (clear >= 0.5).mean() >= 0.9, clear.round(2)
    assert clear.min() > 0.0  # none of them hits the pillar


@pytest.mark.parametrize("n", [18, 40])
def test_block_layout_matches_the_thread_layout(device, n):
    """Same problems (random maps and limits, every term active): the block kernel's
    gradient equals the thread kernel's to rounding (same per-point order); its cost
    totals are block sums, so the optimisers' paths split at rounding-level line-search
    ties, and their final costs agree closely, not bit for bit. n = 40: two warps a
    drone."""
    rng = np.random.default_rng(8)
    B = 24
    esdf, org, Q, par, tg, tv = _random_problem(rng, B, n)
    ot = lo.LocalOptimizer(B, n, map_shape=SHAPE, resolution=RES, device=device, method="thread")
    ob = lo.LocalOptimizer(B, n, map_shape=SHAPE, resolution=RES, device=device, method="block")
    ct, gt = ot.cost_and_grad(esdf, org, Q, par, tg, tv)
    cb, gb = ob.cost_and_grad(esdf, org, Q, par, tg, tv)
    np.testing.assert_allclose(cb, ct, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(gb, gt, rtol=0, atol=1e-6 * (np.abs(gt).max() + 1))
    Qt, ft, it = ot.optimize(esdf, org, Q, par, tg, tv)
    Qb, fb, ib = ob.optimize(esdf, org, Q, par, tg, tv)
    assert (ib > 0).all() and (fb[:, 4] < ct[:, 4]).all()
    rel = (fb[:, 4] - ft[:, 4]) / ft[:, 4]
    # non-convex maps: a path split can end in another local minimum, either way
    assert np.median(np.abs(rel)) < 0.01 and np.quantile(np.abs(rel), 0.8) < 0.05, rel.round(4)
    assert fb[:, 4].sum() < 1.05 * ft[:, 4].sum()
    np.testing.assert_array_equal(Qb[:, :lo.N_FIXED], Q[:, :lo.N_FIXED].astype(np.float32))


@pytest.mark.parametrize("precond", [0.0, 0.1])
def test_block_direction_is_the_two_loop_direction(device, precond):
    """The block kernel's compact-form direction is the thread kernel's two-loop one: on
    a smooth quadratic (no obstacle within reach, limits out of reach) their first
    iterations agree to rounding, and run to convergence both reach the float64 minimum.
    precond > 0: the block kernel's rows of M^-1 (a dense product) and the thread
    kernel's banded solves round differently in float32, so the tolerances are wider."""
    B, n = 16, 18
    esdf, org, Q, par, tg, tv = _quadratic_problem(B, n)
    fstar = _quadratic_minimum(esdf, org, Q, par, tg, tv)
    steps = {0.0: ((1, 1e-6, 1e-7), (3, 1e-5, 1e-6), (8, 1e-4, 1e-5), (1000, None, None)),
             0.1: ((1, 1e-5, 1e-5), (3, 2e-3, 1e-4), (40, None, 1e-4))}[precond]
    for iters, q_tol, f_tol in steps:
        p = lo.LocalOptParams(iterations=iters, precond=precond)
        (Qt, ft, it), (Qb, fb, ib) = (
            lo.LocalOptimizer(B, n, map_shape=SHAPE, resolution=RES, device=device, method=m, params=p)
            .optimize(esdf, org, Q, par, tg, tv) for m in METHODS)
        if q_tol is not None:
            assert (it == iters).all() and (ib == iters).all()
            np.testing.assert_allclose(Qb, Qt, rtol=0, atol=q_tol)
        if f_tol is not None:
            np.testing.assert_allclose(fb[:, 4], ft[:, 4], rtol=f_tol, atol=1e-6)
        else:
            # the float64 minimum, to 1e-5 or 1e-6 absolute (the float32 kernels end 0-1.5e-5
            # from it; the smallest minimum here is 0.04)
            np.testing.assert_allclose(ft[:, 4], fstar, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(fb[:, 4], fstar, rtol=1e-5, atol=1e-6)


def test_plain_armijo_stalls_above_the_minimum(device):
    """Why LocalOptParams.f_eps exists: with the approximate Armijo test off, both kernels
    stop on their own (no decrease Armijo can see in float32) above the minimum of the
    ill-conditioned quadratic; with it on (the default) they reach it (the test above)."""
    B, n = 16, 18
    esdf, org, Q, par, tg, tv = _quadratic_problem(B, n)
    fstar = _quadratic_minimum(esdf, org, Q, par, tg, tv)
    p = lo.LocalOptParams(iterations=1000, f_eps=0.0)
    for m in METHODS:
        _, f, it = lo.LocalOptimizer(B, n, map_shape=SHAPE, resolution=RES, device=device, method=m,
                                     params=p).optimize(esdf, org, Q, par, tg, tv)
        assert (it < 1000).mean() >= 0.9  # stopped on their own: the line search found no decrease
        gap = (f[:, 4] - fstar) / fstar
        assert gap.min() > -1e-6 and gap.max() > 1e-5, gap


def _quadratic_minimum(esdf, org, Q, par, tg, tv):
    """float64: the minimum of _quadratic_problem's cost per drone (one Newton step of the
    exact quadratic from Q; the reference gradient after it is ~1e-13)."""
    F, n = lo.N_FIXED, Q.shape[1]
    out = []
    for b in range(len(Q)):
        args = (par[b].astype(np.float32), tg[b].astype(np.float32), tv[b].astype(np.float32), esdf[b], org[b], RES)
        X = Q[b].astype(np.float32).astype(np.float64)
        _, g = lo.cost_and_grad_reference(X, *args)
        H = lo.quadratic_hessian_reference(n, float(par[b, lo.PAR_WS]), float(par[b, lo.PAR_WE]),
                                           float(par[b, lo.PAR_WEV]))
        X[F:] -= np.linalg.solve(H, g[F:])
        out.append(lo.cost_and_grad_reference(X, *args)[0][4])
    return np.array(out)


def _quadratic_problem(B=16, n=18):
    """_random_problem with the obstacle and limit terms out of reach: the cost is the
    quadratic w_s J_s + end-point terms."""
    rng = np.random.default_rng(11)
    esdf, org, Q, par, tg, tv = _random_problem(rng, B, n)
    esdf[:] = 2.0
    par[:, lo.PAR_VLIM], par[:, lo.PAR_ALIM], par[:, lo.PAR_JLIM] = 100.0, 1000.0, 1.0e4
    return esdf, org, Q, par, tg, tv


@pytest.mark.parametrize("n", [5, 18, 40])
@pytest.mark.parametrize("method", METHODS)
def test_preconditioned_first_step_is_the_numpy_one(device, method, n):
    """precond mu: the first step is -first_step M^-1 g / |M^-1 g| with M the quadratic
    terms' Hessian + mu I (numpy, float64) and g the kernel's own gradient; per-drone
    weights as the retries leave them (w_s 0 to 160, end weights halved), two free points
    up to two warps a drone."""
    B, mu = 16, 0.1
    esdf, org, Q, par, tg, tv = _random_problem(np.random.default_rng(12), B, n)
    par[:, lo.PAR_WS] = np.array([0.0, 10.0, 40.0, 160.0])[np.arange(B) % 4]
    par[::3, lo.PAR_WE] *= 0.5
    par[::3, lo.PAR_WEV] *= 0.5
    p = lo.LocalOptParams(iterations=1, line_search=1, precond=mu, first_step=0.05)
    opt = lo.LocalOptimizer(B, n, map_shape=SHAPE, resolution=RES, device=device, method=method, params=p)
    _, g = opt.cost_and_grad(esdf, org, Q, par, tg, tv)
    Q1, _, iters = opt.optimize(esdf, org, Q, par, tg, tv)
    moved = iters == 1  # Armijo holds at t = 1 for a short step of a descent direction
    assert moved.mean() >= 0.9
    for b in np.flatnonzero(moved):
        M = lo.quadratic_hessian_reference(n, par[b, lo.PAR_WS], par[b, lo.PAR_WE], par[b, lo.PAR_WEV]) + mu * np.eye(n - 3)
        h = np.linalg.solve(M, g[b, lo.N_FIXED:].astype(np.float64))
        step = -p.first_step * h / np.linalg.norm(h)
        np.testing.assert_allclose(Q1[b, lo.N_FIXED:] - Q[b, lo.N_FIXED:].astype(np.float32), step, atol=2e-5)


@pytest.mark.parametrize("method", METHODS)
def test_preconditioned_lbfgs_solves_a_quadratic_in_a_few_iterations(device, method):
    """On the quadratic cost the preconditioner is the Hessian (+ mu I): 3 iterations reach
    the numpy least-squares minimum, where plain L-BFGS is still far off (it needs a few
    hundred: the smoothness term's condition number grows as n^6)."""
    B, n = 16, 18
    esdf, org, Q, par, tg, tv = _quadratic_problem(B, n)
    f_min = np.zeros(B)
    for b in range(B):
        ws, we, wev = (float(par[b, k]) for k in (lo.PAR_WS, lo.PAR_WE, lo.PAR_WEV))
        H = lo.quadratic_hessian_reference(n, ws, we, wev)
        q = Q[b].astype(np.float32).astype(np.float64)
        c0, g0 = lo.cost_and_grad_reference(q, par[b], tg[b], tv[b], esdf[b], org[b], RES)
        q_opt = q.copy()
        q_opt[lo.N_FIXED:] -= np.linalg.solve(H, g0[lo.N_FIXED:])  # one Newton step solves a quadratic
        f_min[b] = lo.cost_and_grad_reference(q_opt, par[b], tg[b], tv[b], esdf[b], org[b], RES)[0][4]
    runs = {}
    for mu in (0.0, 1e-4, 0.1):
        p = lo.LocalOptParams(iterations=3, precond=mu)
        opt = lo.LocalOptimizer(B, n, map_shape=SHAPE, resolution=RES, device=device, method=method, params=p)
        runs[mu] = opt.optimize(esdf, org, Q, par, tg, tv)[1][:, 4]
    assert (runs[0.0] > 4.0 * f_min).all()
    np.testing.assert_allclose(runs[1e-4], f_min, rtol=1e-4)
    # mu = 0.1 departs further from Newton: within a few % of the minimum, plain's gap / 20
    assert np.median(runs[0.1] / f_min - 1) < 0.1
    assert ((runs[0.1] - f_min) < 0.05 * (runs[0.0] - f_min)).all()
    p = lo.LocalOptParams(iterations=12, precond=0.1)
    f12 = lo.LocalOptimizer(B, n, map_shape=SHAPE, resolution=RES, device=device, method=method,
                            params=p).optimize(esdf, org, Q, par, tg, tv)[1][:, 4]
    np.testing.assert_allclose(f12, f_min, rtol=1e-4)


def _twin_case(device):
    """24 drones, 18 points, a pillar 4-5 m ahead, straight float32 guesses, per-drone w_s
    10 / 40 / 160: (occ, org, vel, esdf, E (host ESDF), Q0, par, B, n)."""
    rng = np.random.default_rng(6)
    B, n = 24, 18
    occ, org, pos, vel, ref, _ = pillar_maps(B, rng, ahead=(4.0, 5.0))
    esdf = esdf_of(occ, device=device)
    E = esdf.numpy().copy().reshape(occ.shape)
    Q0 = _straight_guess(pos, vel, n).astype(np.float32)
    par = np.tile(lo.LocalOptParams().row(1.0), (B, 1)).astype(np.float32)
    par[:, lo.PAR_WS] = np.array([10.0, 40.0, 160.0])[np.arange(B) % 3]
    return occ, org, vel, esdf, E, Q0, par, B, n


@pytest.mark.parametrize("precond", [0.0, 0.1])
def test_thread_lbfgs_follows_the_numpy_twin(device, precond):
    """The thread kernel's whole L-BFGS (directions, steps, history) against the float64
    twin (local_opt.lbfgs_reference) round a pillar, hinge terms active, per-drone w_s:
    5 iterations agree to float32 rounding (line-search ties aside)."""
    occ, org, vel, esdf, E, Q0, par, B, n = _twin_case(device)
    p = lo.LocalOptParams(iterations=5, precond=precond)
    opt = lo.LocalOptimizer(B, n, map_shape=occ.shape[1:], resolution=RES, device=device, method="thread", params=p)
    Qk, fk, ik = opt.optimize(esdf, org, Q0, par, Q0[:, -2], vel)
    err = []
    for b in range(B):
        Qr, fr, ir, _ = lo.lbfgs_reference(Q0[b], par[b], Q0[b, -2], vel[b].astype(np.float32), E[b], org[b], RES, p)
        assert ir == ik[b]
        err.append(abs(fk[b, 4] - fr) / fr)
    assert np.median(err) < 2e-4 and np.max(err) < 5e-3, np.round(err, 6)


@pytest.mark.parametrize("method", METHODS)
def test_restart_from_a_non_descent_direction_follows_the_numpy_twin(device, method):
    """With the curvature condition off (curvature_min -1e30: negative-curvature pairs are
    kept, so H loses positive definiteness) the two-loop direction is sometimes uphill
    round the pillar's hinge kinks: the optimiser drops its history and steps along
    -M^-1 g, first_step long. Both layouts take those restarts where the float64 twin does
    (it counts them) and end where it ends."""
    occ, org, vel, esdf, E, Q0, par, B, n = _twin_case(device)
    p = lo.LocalOptParams(iterations=5, precond=0.1, curvature_min=-1e30)
    opt = lo.LocalOptimizer(B, n, map_shape=occ.shape[1:], resolution=RES, device=device, method=method, params=p)
    Qk, fk, ik = opt.optimize(esdf, org, Q0, par, Q0[:, -2], vel)
    err, restarts = [], []
    for b in range(B):
        Qr, fr, ir, rs = lo.lbfgs_reference(Q0[b], par[b], Q0[b, -2], vel[b].astype(np.float32), E[b], org[b], RES, p)
        assert ir == ik[b]
        restarts.append(rs)
        err.append(abs(fk[b, 4] - fr) / fr)
    assert sum(r > 0 for r in restarts) >= 6, restarts  # the branch is taken (11 of 24 here)
    assert np.median(err) < 5e-4 and np.max(err) < 1e-2, np.round(err, 6)
    # and with the default condition, on the same drones, no restart at all
    assert all(lo.lbfgs_reference(Q0[b], par[b], Q0[b, -2], vel[b].astype(np.float32), E[b], org[b], RES,
                                  lo.LocalOptParams(iterations=5, precond=0.1))[3] == 0 for b in range(B))


@pytest.mark.parametrize("n", [18, 40])
def test_preconditioned_layouts_agree_round_a_pillar(device, n):
    """Preconditioned, on the pillar cases (hinge kinks, line-search restarts) with
    per-drone smoothing weights: the two layouts end at the same costs (to a tolerance:
    the dense M^-1 rows and the banded solves round differently). On _random_problem's
    noise maps both jump between local minima, so that comparison stays unpreconditioned."""
    rng = np.random.default_rng(6)
    B = 48
    occ, org, pos, vel, ref, _ = pillar_maps(B, rng, ahead=(4.0, 5.0))
    esdf = esdf_of(occ, device=device)
    Q0 = _straight_guess(pos, vel, n)
    par = np.tile(lo.LocalOptParams().row(1.0), (B, 1))
    par[:, lo.PAR_WS] = np.array([10.0, 40.0, 160.0])[np.arange(B) % 3]
    p = lo.LocalOptParams(iterations=40, precond=0.1)
    (Qt, ft, it), (Qb, fb, ib) = (
        lo.LocalOptimizer(B, n, map_shape=occ.shape[1:], resolution=RES, device=device, method=m, params=p)
        .optimize(esdf, org, Q0, par, Q0[:, -2], vel) for m in METHODS)
    rel = np.abs(fb[:, 4] - ft[:, 4]) / ft[:, 4]
    assert np.median(rel) < 0.01 and np.quantile(rel, 0.8) < 0.05, rel.round(4)
    assert abs(fb[:, 4].sum() / ft[:, 4].sum() - 1) < 0.02
    assert abs(ib.mean() - it.mean()) < 0.1 * p.iterations


def test_gate_buffers_equal_feasibility_gate(device):
    rng = np.random.default_rng(7)
    B, n = 32, 18
    occ, org, pos, vel, ref, _ = pillar_maps(B, rng)
    esdf = esdf_of(occ, device=device)
    Q = _straight_guess(pos, vel, n) + rng.normal(0, 0.01, (B, n, 3))
    lim = Limits()
    import warp as wp

    gb = lo.GateBuffers(B, n, lim, map_shape=occ.shape[1:], resolution=RES, device=device)
    gb.launch(wp.array(Q.astype(np.float32), dtype=wp.vec3, device=device), esdf,
              wp.array(org.astype(np.float32), dtype=wp.vec3, device=device), 0.1)
    first = gb.first.numpy().copy()
    code = np.where(first == lo._NONE, 0, first % 8)
    r = FeasibilityGate(lim, device=device).check_bspline(
        Q, 0.1, esdf=EsdfGrids(esdf.numpy().copy().reshape(occ.shape), org, RES), map_index=np.arange(B))
    np.testing.assert_array_equal(code, r.code)
    np.testing.assert_allclose(gb.stats.numpy(), r.stats, rtol=1e-6)


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="n_ctrl"):
        lo.LocalOptimizer(2, 4, map_shape=SHAPE, resolution=RES)
    with pytest.raises(ValueError, match="method"):
        lo.LocalOptimizer(2, 8, map_shape=SHAPE, resolution=RES, method="warp")
    with pytest.raises(ValueError, match="memory 9"):
        lo.LocalOptimizer(2, 8, map_shape=SHAPE, resolution=RES, method="block", params=lo.LocalOptParams(memory=9))
    with pytest.raises(ValueError, match="precond must be >= 0"):
        lo.LocalOptimizer(2, 8, map_shape=SHAPE, resolution=RES, params=lo.LocalOptParams(precond=-1.0))
    with pytest.raises(ValueError, match="n_ctrl 70 > 64 with precond"):
        lo.LocalOptimizer(2, 70, map_shape=SHAPE, resolution=RES, method="thread", params=lo.LocalOptParams(precond=0.1))
    with pytest.raises(ValueError, match="n_ctrl 70 > 64 with precond"):
        lo.LocalOptimizer(2, 70, map_shape=SHAPE, resolution=RES, method="block", params=lo.LocalOptParams(precond=0.1))
    opt = lo.LocalOptimizer(2, 8, map_shape=SHAPE, resolution=RES)
    with pytest.raises(ValueError, match="ESDF has"):
        opt.optimize(np.zeros((1,) + SHAPE, np.float32), np.zeros((2, 3)), np.zeros((2, 8, 3)),
                     np.zeros((2, lo.NPAR)), np.zeros((2, 3)), np.zeros((2, 3)))
