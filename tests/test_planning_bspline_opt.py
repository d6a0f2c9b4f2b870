"""B-spline optimisation: analytic gradient against finite differences; refined plans on
scenes pass the feasibility gate at fine sampling (kernel and, finer, the reference)."""

import dataclasses

import numpy as np
import pytest

from planning_cases import case
from rapid_app.config import PlannerConfig
from rapid_app.planning.bspline_opt import (OptParams, cost_and_grad, end_control_points, refine, retime,
                                           sample_lambda_obs)
from rapid_app.planning.kinodynamic import KinodynamicAstar, KinoParams
from rapid_kernels import bspline as bs
from rapid_kernels import feasibility as fe

CFG = PlannerConfig()


def test_gradient_matches_finite_differences():
    _, m, start, goal = case("forest", 1, 0)
    rng = np.random.default_rng(0)
    n = 30
    t = np.linspace(0, 1, n)[:, None]
    Q = start + (goal - start) * t + rng.normal(0, 0.8, (n, 3))
    # every term active, the thrust floor (a_z >= -2 m/s^2) and the tilt rate (0.5 rad/s) included
    P = OptParams(v_lim=3.0, a_lim=4.0, j_lim=10.0, lambda_obs=1.3, margin=2.0, a_z_min=-2.0, tilt_lim=0.5)
    free = slice(3, n - 3)
    J, g, parts = cost_and_grad(Q, free, m, P)
    assert parts["collision"] > 0 and parts["feasibility"] > 0
    no_floor = cost_and_grad(Q, free, m, OptParams(v_lim=3.0, a_lim=4.0, j_lim=10.0, lambda_obs=1.3, margin=2.0))
    assert parts["feasibility"] > no_floor[2]["feasibility"]
    h = 1e-6
    for _ in range(40):
        i, k = rng.integers(3, n - 3), rng.integers(3)
        Qp, Qm = Q.copy(), Q.copy()
        Qp[i, k] += h
        Qm[i, k] -= h
        fd = (cost_and_grad(Qp, free, m, P)[0] - cost_and_grad(Qm, free, m, P)[0]) / (2 * h)
        assert fd == pytest.approx(g[i, k], rel=1e-4, abs=1e-4 * (1 + abs(J)) * 1e-2)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_spline_cost_kernel_equals_the_numpy_reference(device, seed):
    """rapid_kernels.spline_cost (what optimize runs) equals cost_and_grad on random
    control points with every term active, some of them outside the map, with and
    without the thrust floor and tilt terms, and on a spline too short for the tilt term."""
    from rapid_kernels.spline_cost import SplineCost

    _, m, start, goal = case("forest", 1, 0)
    rng = np.random.default_rng(seed)
    kern = SplineCost(m.values, m.origin, m.res, m.outside, device=device)
    lo, hi = m.origin, m.origin + np.array(m.grid.shape) * m.res
    for n, noise in ((40, 0.8), (5, 2.0), (4, 1.0), (3, 1.0), (12, 30.0)):  # 30 m: points outside the map
        t = np.linspace(0, 1, n)[:, None]
        Q = start + (goal - start) * t + rng.normal(0, noise, (n, 3))
        for P in (OptParams(v_lim=3.0, a_lim=4.0, j_lim=10.0, lambda_obs=1.3, margin=2.0, a_z_min=-2.0, tilt_lim=0.5),
                  OptParams(v_lim=3.0, a_lim=4.0, j_lim=10.0, lambda_obs=0.7, margin=1.0)):
            free = slice(3, n - 3) if n > 6 else slice(1, max(n - 1, 1))
            J, g, parts = cost_and_grad(Q, free, m, P)
            kern.set_params(P)
            Jk, gk, pk = kern(Q, free)
            assert Jk == pytest.approx(J, rel=1e-11)
            for key in parts:
                assert pk[key] == pytest.approx(parts[key], rel=1e-11, abs=1e-12)
            np.testing.assert_allclose(gk, g, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(g).max()))
        outside = ((Q < lo) | (Q > hi)).any(axis=1)
        if noise > 10:
            assert outside.any()


def test_end_control_points_give_the_state():
    p, v, a = np.array([1.0, 2, 3]), np.array([2.0, -1, 0.5]), np.array([0.3, 4, -2])
    q = end_control_points(p, v, a, 0.1)
    pp, vv, aa, _ = (x[0, 0] for x in bs.evaluate_reference(np.vstack([q, q[-1:] * 0 + 99]), [0.0], 0.1))
    np.testing.assert_allclose([pp, vv, aa], [p, v, a], atol=1e-10)


@pytest.mark.parametrize("family,seed,pair", [("forest", 1, 0), ("urban", 2, 1), ("cave", 3, 0), ("office", 3, 2)])
def test_refined_plans_pass_the_gate_at_fine_sampling(device, family, seed, pair):
    sc, m, start, goal = case(family, seed, pair)
    kino = KinodynamicAstar(m, KinoParams.from_config(CFG)).search(start, goal)
    assert kino.ok, kino.reason
    lam = sample_lambda_obs(np.random.default_rng(seed), CFG)
    assert 0.5 <= lam <= 2.0
    r = refine(kino, m, CFG, lambda_obs=lam, device=device)
    assert r.ok, (r.reason, r.attempts)
    p, v, a, _ = r.evaluate([0.0, r.duration])
    np.testing.assert_allclose(p[0], start, atol=1e-6)
    np.testing.assert_allclose(p[1], goal, atol=1e-6)
    np.testing.assert_allclose(v, 0.0, atol=1e-6)
    # independent check: the numpy reference gate at 5x the kernel's sampling
    lim = fe.Limits(f_min=CFG.f_min, heading_speed_min=CFG.heading_speed_min)
    code, t = fe.check_bspline_reference(r.ctrl, r.dt, limits=lim, esdf=m.gate_grids(), samples_per_span=50)
    assert code[0] == fe.OK, (fe.VIOLATION_NAMES[code[0]], t)
    tt = np.linspace(0, r.duration, 2000)
    assert m.distance(r.evaluate(tt)[0]).min() >= CFG.d_min


def test_retime_runs_the_same_curve_slower():
    """retime(Q, dt, s): the same knot span, K' = ceil((n - 3) s) spans, the curve at
    t' = t K' / (n - 3) within 1 mm and its velocity scaled by (n - 3) / K' within 1 cm/s,
    ends exact (positions, velocity 0, the start's acceleration scaled by ((n - 3) / K')^2);
    a whole-number stretch reproduces the curve to rounding."""
    _, m, start, goal = case("maze", 1, 2)
    kino = KinodynamicAstar(m, KinoParams.from_config(CFG)).search(start, goal)
    Q = refine(kino, m, dataclasses.replace(CFG, opt_retries=0, opt_retime_steps=0), lambda_obs=1.0).ctrl
    dt = CFG.knot_dt
    for stretch, tol in ((1 / 0.85, 1e-3), (1 / 0.85 ** 3, 1e-3), (2.0, 1e-7)):
        R = retime(Q, dt, stretch)
        K = len(R) - 3
        assert K == int(np.ceil((len(Q) - 3) * stretch - 1e-9))
        s = K / (len(Q) - 3)
        t = np.linspace(0.0, K * dt, 3001)
        pR, vR, _, _ = (x[0] for x in bs.evaluate_reference(R, t, dt))
        pQ, vQ, _, _ = (x[0] for x in bs.evaluate_reference(Q, t / s, dt))
        assert np.abs(pR - pQ).max() <= tol
        assert np.abs(vR - vQ / s).max() <= 10 * tol
        ends = [x[0] for x in bs.evaluate_reference(R, [0.0, K * dt], dt)[:3]]
        ends_q = [x[0] for x in bs.evaluate_reference(Q, [0.0, (len(Q) - 3) * dt], dt)[:3]]
        np.testing.assert_allclose(ends[0], np.stack([start, goal]), atol=1e-9)
        np.testing.assert_allclose(ends[1], 0.0, atol=1e-9)
        np.testing.assert_allclose(ends[2], ends_q[2] / s ** 2, atol=1e-9)  # the path's start acceleration


def test_refine_retimes_before_it_optimises_again(device):
    """A first attempt that fails the body rate is slowed (time reallocation) before any new
    optimisation: here three retimings pass with one optimisation where the re-optimising
    retries need two; the retimed plan passes the reference gate at 5x the sampling."""
    _, m, start, goal = case("maze", 1, 2)
    kino = KinodynamicAstar(m, KinoParams.from_config(CFG)).search(start, goal)
    r = refine(kino, m, CFG, lambda_obs=1.0, device=device)
    assert r.ok and r.reason == "feasible (retimed)", (r.reason, r.attempts)
    assert r.attempts[0][2] == "body_rate" and r.attempts[-1][2] == "retimed: ok"
    assert sum(not a[2].startswith("retimed") for a in r.attempts) == 1
    # kept only with the body rate (what failed) within opt_retime_margin of its limit
    assert r.gate.stats[0][5] <= CFG.opt_retime_margin * CFG.omega_max
    r0 = refine(kino, m, dataclasses.replace(CFG, opt_retime_steps=0), lambda_obs=1.0, device=device)
    assert r0.ok and len(r0.attempts) >= 2  # every attempt of r0 is an optimisation
    # A margin nothing meets and no re-optimisation: the first re-timing that passed the
    # gate is the result, said to be at the limit.
    rm = refine(kino, m, dataclasses.replace(CFG, opt_retime_margin=0.1, opt_retries=0), lambda_obs=1.0,
                device=device)
    assert rm.ok and rm.reason == "feasible (retimed, within the limits but not the margin)", rm.attempts
    assert [a[2] for a in rm.attempts].count("retimed: ok, at the limit") == 1
    # the reference gate with refine's limits (the heading held below heading_speed_min)
    lim = fe.Limits(f_min=CFG.f_min, heading_speed_min=CFG.heading_speed_min)
    code, t = fe.check_bspline_reference(rm.ctrl, rm.dt, limits=lim, esdf=m.gate_grids(), samples_per_span=50)
    assert code[0] == fe.OK, (fe.VIOLATION_NAMES[code[0]], t)
    code, t = fe.check_bspline_reference(r.ctrl, r.dt, limits=lim, esdf=m.gate_grids(), samples_per_span=50)
    assert code[0] == fe.OK, (fe.VIOLATION_NAMES[code[0]], t)


def test_margin_capped_by_the_clearance_of_the_ends(device):
    """A start 0.73 m from a wall (map distance), under d_min + margin = 0.8 m: the
    optimiser's margin is capped 5 cm below what the start has, so it does not push the first free
    control points off the wall; the plan passes the gate and keeps d_min on the curve.
    A start in the open keeps the configured margin."""
    from rapid_app.planning.esdf_map import EsdfMap
    from rapid_kernels.esdf import esdf_reference
    from rapid_kernels.types import GridSpec

    res = 0.1
    grid = GridSpec((0.0, -3.0, 0.0), res, (250, 90, 40))          # 25 x 9 x 4 m, wall below y = 0
    occ = (grid.centres()[..., 1] < 0.0).astype(np.uint8)
    m = EsdfMap(esdf_reference(occ, res), grid)
    for y0, capped in ((0.68, True), (3.0, False)):
        start, goal = np.array([2.0, y0, 2.0]), np.array([22.0, 3.0, 2.0])
        d0 = float(m.distance(start[None])[0])                        # 0.73 m: voxel-centre distances
        want = d0 - CFG.d_min - 0.05 if capped else CFG.opt_clearance_margin
        assert (want < CFG.opt_clearance_margin) == capped
        kino = KinodynamicAstar(m, KinoParams.from_config(CFG)).search(start, goal)
        assert kino.ok, kino.reason
        r = refine(kino, m, CFG, lambda_obs=1.0, device=device)
        assert r.attempts[0][1] == pytest.approx(want, abs=0.02)
        assert r.ok, (r.reason, r.attempts)
        assert m.distance(r.evaluate(np.linspace(0, r.duration, 2000))[0]).min() >= CFG.d_min


def test_refine_reports_a_failed_kinodynamic_path():
    from rapid_app.planning.kinodynamic import KinoResult, KinoStatus

    _, m, _, _ = case("forest", 1, 0)
    r = refine(KinoResult(KinoStatus.NO_PATH, "search space exhausted"), m, CFG)
    assert not r.ok and "no kinodynamic path" in r.reason


def _refine_problem(family, seed, pair, precond=0.0):
    """(map, fitted control points, OptParams as refine's first attempt) of a planning case."""
    from rapid_app.planning.bspline_opt import fit_kino

    _, m, start, goal = case(family, seed, pair)
    kino = KinodynamicAstar(m, KinoParams.from_config(CFG)).search(start, goal)
    P = OptParams(dt=CFG.knot_dt, w_smooth=CFG.opt_w_smooth, w_collision=CFG.opt_w_collision,
                  w_feasibility=CFG.opt_w_feasibility, lambda_obs=1.0, d_min=CFG.d_min, margin=CFG.opt_clearance_margin,
                  v_lim=0.9 * CFG.v_max, a_lim=0.9 * CFG.a_max, j_lim=0.9 * CFG.j_max, max_iter=CFG.opt_max_iter,
                  ftol=CFG.opt_ftol, a_z_min=CFG.f_min / 1.1 - 9.81 + 1.0, tilt_lim=0.9 * CFG.omega_max,
                  precond=precond)
    return m, fit_kino(kino, CFG.knot_dt), P


@pytest.mark.parametrize("precond", [0.0, 0.01])
@pytest.mark.parametrize("family,seed,pair", [("forest", 1, 0), ("urban", 2, 1), ("cave", 3, 0),
                                              ("warehouse", 4, 0), ("office", 3, 2)])
def test_lbfgs_kernel_follows_scipy(family, seed, pair, precond):
    """The optimisation as one kernel thread (SplineCost.minimize, L-BFGS-B's unbounded
    algorithm) against scipy's L-BFGS-B on the same cost: short runs take the same steps
    (same iterations, evaluations and point to 1e-8 m), every run's first 15 iterations
    coincide to 1e-6 m (12 preconditioned); long runs drift apart by rounding only, both
    stopping by the same rule at costs close to each other. Preconditioned (precond = mu > 0), scipy runs in the
    variables x = L^T q of M = L L^T, a dense Cholesky: the kernel's banded factor and its
    scaling gamma = s.y / y^T M^-1 y must give the same iterates."""
    from rapid_app.planning.bspline_opt import optimize

    m, Q0, P = _refine_problem(family, seed, pair, precond)
    Qs, rs = optimize(Q0, m, P, method="scipy")
    Qk, rk = optimize(Q0, m, P)
    np.testing.assert_array_equal(Qk[:3], Q0[:3])
    np.testing.assert_array_equal(Qk[-3:], Q0[-3:])
    cost = m.spline_cost()
    cost.set_params(P)
    Js, Jk = cost(Qs, slice(3, len(Q0) - 3))[0], cost(Qk, slice(3, len(Q0) - 3))[0]
    assert Jk == pytest.approx(rk.fun, rel=1e-12) and Js == pytest.approx(rs.fun, rel=1e-12)
    assert rk.kernel_status == 1 and rs.message.startswith("CONVERGENCE: RELATIVE REDUCTION")
    assert (rk.status, rk.success) == (rs.status, rs.success) == (0, True)
    # Preconditioned steps are longer, and office-3-2's line searches from iteration 12 on
    # take up to 25 evaluations each: rounding moves the iterates apart sooner there.
    exact_runs, exact_iters = (60, 15) if precond == 0 else (30, 12)
    if rs.nit < exact_runs:  # rounding has not yet moved the iterates apart
        assert (rk.nit, rk.nfev) == (rs.nit, rs.nfev)
        np.testing.assert_allclose(Qk, Qs, atol=1e-8)
    # Long runs on this non-convex cost drift apart by rounding (scipy's BLAS differs from
    # machine to machine too) and may settle in nearby minima: both must have converged and
    # improved the fit, and the first 15 iterations must coincide. The end costs are compared
    # relative to the start's too: urban-2-1 with numpy 2.4 / scipy 1.17 settles at 0.114
    # against scipy's 0.078 from J0 = 603 (both removed 99.98% of it).
    J0 = cost(Q0, slice(3, len(Q0) - 3))[0]
    assert Jk < J0 and Jk <= 1.25 * Js + 1e-4 * J0, (Jk, Js, J0)
    P15 = dataclasses.replace(P, max_iter=exact_iters)
    (Qs15, rs15), (Qk15, rk15) = optimize(Q0, m, P15, method="scipy"), optimize(Q0, m, P15)
    assert (rk15.nit, rk15.nfev, rk15.status) == (rs15.nit, rs15.nfev, rs15.status)
    np.testing.assert_allclose(Qk15, Qs15, atol=1e-6)
    with pytest.raises(ValueError, match="method"):
        optimize(Q0, m, P, method="adam")


@pytest.mark.parametrize("n,lo,hi,w_s,mu", [(40, 3, 37, 1.0, 0.01), (300, 3, 297, 1.0, 0.01), (12, 0, 12, 2.5, 0.3),
                                         (9, 1, 8, 0.0, 1.0), (7, 3, 4, 1.0, 1e-3)])
def test_preconditioner_solve_equals_numpy(device, n, lo, hi, w_s, mu):
    """The kernel's banded Cholesky of M = 2 w_s D2^T D2 + mu I over rows [lo, hi) and its
    solve M z = b against numpy's dense solve, for interior and end rows, a smoothness
    weight of 0 and a single free row; n = 300 is a maze-length spline (M's condition
    number ~1e9 at mu = 0.01)."""
    import warp as wp

    from rapid_kernels.spline_cost import _pc_factor, _pc_solve

    @wp.kernel
    def solve(PB: wp.array2d(dtype=wp.float64), D: wp.array(dtype=wp.vec3d), n: int, lo: int, hi: int,
              w_s: wp.float64, mu: wp.float64):
        _pc_factor(PB, n, lo, hi, w_s, mu)
        _pc_solve(PB, D, lo, hi)

    rng = np.random.default_rng(n)
    b = rng.normal(0.0, 1.0, (n, 3))
    D = wp.array(b, dtype=wp.vec3d, device=device)
    PB = wp.zeros((3, n), dtype=wp.float64, device=device)
    wp.launch(solve, dim=1, inputs=[PB, D, n, lo, hi, wp.float64(w_s), wp.float64(mu)], device=device)
    D2 = np.zeros((n - 2, n))
    for i in range(n - 2):
        D2[i, i:i + 3] = (1.0, -2.0, 1.0)
    M = (2.0 * w_s * D2.T @ D2 + mu * np.eye(n))[lo:hi, lo:hi]
    want = b.copy()
    want[lo:hi] = np.linalg.solve(M, b[lo:hi])
    got = D.numpy()
    np.testing.assert_array_equal(got[:lo], b[:lo])
    np.testing.assert_array_equal(got[hi:], b[hi:])
    # relative to the solution's size: M's condition number is ~1e9 at n = 300
    np.testing.assert_allclose(got[lo:hi], want[lo:hi], rtol=0, atol=1e-9 * np.abs(want).max())
    L = np.linalg.cholesky(M)
    PBn = PB.numpy()[:, :hi - lo]
    np.testing.assert_allclose(PBn[0], np.diag(L), rtol=1e-12)
    np.testing.assert_allclose(PBn[1, 1:], np.diag(L, -1), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(PBn[2, 2:], np.diag(L, -2), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("family,seed,pair", [("forest", 1, 0), ("urban", 2, 1), ("office", 3, 2)])
def test_preconditioned_lbfgs_converges_lower_in_fewer_iterations(family, seed, pair):
    """Why refine preconditions (planner.opt_precondition): from the same fitted path, at
    the same stopping rule, the preconditioned optimisation stops in fewer iterations at a
    cost no higher than plain L-BFGS's."""
    from rapid_app.planning.bspline_opt import optimize

    m, Q0, P = _refine_problem(family, seed, pair)
    Qp, rp = optimize(Q0, m, P)
    Qc, rc = optimize(Q0, m, dataclasses.replace(P, precond=CFG.opt_precondition))
    assert rc.success and rp.success
    assert rc.nit < rp.nit and rc.fun <= rp.fun, ((rc.nit, rc.fun), (rp.nit, rp.fun))
    with pytest.raises(ValueError, match="precond"):
        m.spline_cost().minimize(Q0, slice(3, len(Q0) - 3), max_iter=5, ftol=1e-4, precond=-1.0)


def test_plans_at_the_limit_pass_the_gate_at_fine_sampling():
    """A forest query of the global-plan bench (scene 2, query 5) whose class 7 passed the
    gate at 10 samples a span on the first attempt with a body rate of 4.014 rad/s at 50:
    a pass within 5 % of a limit is now checked at 5x the sampling, so every feasible
    class of the query passes the numpy reference gate there."""
    from rapid_app.config import Config
    from rapid_app.pipeline.loop import privileged_map
    from rapid_app.planning.esdf_map import EsdfMap
    from rapid_app.planning.topo import plan_classes
    from rapid_app.scenes import generate_scene
    from rapid_app.scenes.startgoal import sample_start_goal

    cfg = Config()
    sc = generate_scene("forest", 2, cfg.scenes)
    m = EsdfMap.from_global_map(privileged_map(sc, cfg, "cpu"))
    rng = np.random.default_rng([7, 5])
    start, goal = sample_start_goal(sc, rng, cfg.scenes)
    _, classes = plan_classes(m, start, goal, cfg.planner, rng=rng, family="forest", device="cpu")
    ok = [c for c in classes if c.ok]
    assert len(ok) >= 7
    lim = fe.Limits(f_min=CFG.f_min, heading_speed_min=CFG.heading_speed_min)
    for c in ok:
        code, t = fe.check_bspline_reference(c.bspline.ctrl, c.bspline.dt, limits=lim, esdf=m.gate_grids(),
                                             samples_per_span=50)
        assert code[0] == fe.OK, (c.homotopy_id, c.bspline.reason, fe.VIOLATION_NAMES[code[0]], t)
