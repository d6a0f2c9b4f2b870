"""Actions (spec 6.1-6.4, Algorithms 7 and 9, 7.2.1): kernels against their numpy
references on every device; cylindrical <-> Cartesian round trips to 1e-6 (wrap-around at
+-pi included); eq. 30 cases; the speed profile never exceeds eq. 33's curvature limit,
eq. 35's clearance limit, eq. 36's acceleration step nor v_max; the perturbation is
bounded and leaves the waypoints where they were."""

import math

import numpy as np
import pytest

from rapid_app.config import ActionConfig, PlannerConfig
from rapid_app.planning.actions import ExpertActions, heading_frame, sample_perturbation
from rapid_kernels import actions as A
from rapid_kernels import bspline as bs
from rapid_kernels.esdf import esdf_reference
from rapid_kernels.types import GridSpec

B, N = 64, A.N_MAX


def _valid(n):
    return np.arange(N)[None] < np.asarray(n)[:, None]


def _random_actions(rng, near_pi=False):
    dr = rng.uniform(0.05, 0.8, (B, N))
    dpsi = rng.uniform(-math.pi, math.pi, (B, N))
    if near_pi:  # steps at and around the wrap
        dpsi[:, ::2] = rng.choice([-1.0, 1.0], (B, N // 2)) * (math.pi - rng.uniform(0, 1e-7, (B, N // 2)))
    dz = rng.uniform(-0.5, 0.5, (B, N)) * dr * 0.5
    p0 = rng.normal(0, 50, (B, 3))
    psi0 = rng.uniform(-math.pi, math.pi, B)
    psi0[:4] = [math.pi, -math.pi, math.pi - 1e-9, -math.pi + 1e-9]
    n = rng.choice([10, 15, 20], B)
    return dr, dpsi, dz, p0, psi0, n


@pytest.mark.parametrize("near_pi", [False, True])
def test_round_trips_and_kernels_match_references(device, near_pi):
    rng = np.random.default_rng(1 + near_pi)
    dr, dpsi, dz, p0, psi0, n = _random_actions(rng, near_pi)
    k = A.ActionKernels(B, device=device)
    w = A.copy_out(k.to_cartesian(dr, dpsi, p0, psi0, n, dz))
    np.testing.assert_allclose(w, A.to_cartesian_reference(dr, dpsi, p0, psi0, n, dz), atol=1e-9)
    cyl = [A.copy_out(x) for x in k.to_cylindrical(w, p0, psi0, n)]
    ref = A.to_cylindrical_reference(w, p0, psi0, n)
    np.testing.assert_allclose(cyl[0], ref[0], atol=1e-9)
    np.testing.assert_allclose(A.wrap_reference(cyl[1] - ref[1]), 0.0, atol=1e-9)
    v = _valid(n)
    # cylindrical -> Cartesian -> cylindrical (dpsi = +pi and -pi are one angle)
    assert np.abs(np.where(v, cyl[0] - dr, 0)).max() < 1e-6
    assert np.abs(np.where(v, A.wrap_reference(cyl[1] - dpsi), 0)).max() < 1e-6
    assert np.abs(np.where(v, cyl[2] - dz, 0)).max() < 1e-6
    assert (cyl[1] >= -math.pi).all() and (cyl[1] < math.pi).all()
    assert (np.where(v, 0, np.abs(cyl[0]) + np.abs(cyl[1])) == 0).all() and (w[~v] == 0).all()  # padding
    # Cartesian -> cylindrical -> Cartesian, 3-D waypoints
    pts = p0[:, None] + np.cumsum(rng.normal(0, 0.4, (B, N, 3)), axis=1)
    c2 = [A.copy_out(x) for x in k.to_cylindrical(pts, p0, psi0, n)]
    back = A.copy_out(k.to_cartesian(*c2[:2], p0, psi0, n, c2[2]))
    assert np.abs(np.where(v[..., None], back - pts, 0)).max() < 1e-6
    # planar (spec Algorithm 7 with dz = 0)
    flat = pts.copy()
    flat[..., 2] = p0[:, None, 2]
    c3 = A.to_cylindrical_reference(flat, p0, psi0, n)
    assert np.abs(np.where(v[..., None], A.to_cartesian_reference(*c3[:2], p0, psi0, n) - flat, 0)).max() < 1e-6


def test_horizon_eq30(device):
    cases = [  # d_clear, speed, N
        (1.0, 2.0, 10), (2.99, 0.0, 10), (3.0, 6.0, 15), (5.99, 3.0, 15), (6.0, 5.0, 20), (20.0, 0.0, 20),
        (10.0, 6.01, 10), (4.0, 7.0, 10), (6.0, 5.5, 15),  # the last: eq. 30's gap, medium
        (1e9, 0.0, 20),  # empty cone
    ]
    d, v, want = (np.array(x) for x in zip(*cases))
    np.testing.assert_array_equal(A.horizon_reference(d, v), want)
    k = A.ActionKernels(len(cases), device=device)
    np.testing.assert_array_equal(A.copy_out(k.horizon(d, v)), want)


def _open_esdf(batch, wall_y=None):
    grid = GridSpec((-2.0, -6.0, 0.0), 0.2, (90, 60, 20))
    occ = np.zeros(grid.shape, np.uint8)
    if wall_y is not None:
        c = grid.centres()
        occ[np.abs(c[..., 1] - wall_y) < 0.3] = 1
    e = esdf_reference(occ, grid.resolution).astype(np.float32)
    return np.repeat(e[None], batch, 0), np.repeat(np.array(grid.origin)[None], batch, 0), grid


def test_speed_profile_limits_and_kernel(device):
    rng = np.random.default_rng(3)
    P = PlannerConfig()
    esdf, org, grid = _open_esdf(B, wall_y=3.0)
    # planar paths that turn: headings a random walk, speeds 2-8 m/s, some near the wall
    turn = rng.normal(0, 0.25, (B, N))
    turn[:8] = rng.normal(0, 0.9, (8, N))
    step = rng.uniform(0.2, 0.8, (B, N))
    p0 = np.stack([np.zeros(B), rng.uniform(-4, 2.5, B), np.full(B, 2.0)], 1)
    path = A.to_cartesian_reference(step, turn, p0, np.zeros(B), np.full(B, N))
    n = rng.choice([10, 15, 20], B)
    v0 = rng.uniform(0, 8, B)
    clear = A.to_cylindrical_reference(path, p0, np.zeros(B), n)  # for limits below
    from rapid_app.planning.esdf_map import EsdfMap
    m = EsdfMap(esdf[0], grid)
    c = m.distance(path.reshape(-1, 3)).reshape(B, N)
    for cap in (True, False):
        k = A.ActionKernels(B, device=device)
        vk, wk, sk, ck = (A.copy_out(x) for x in k.speed_profile(esdf, org, 0.2, grid.shape, path, p0, n, v0,
                                                                 v_max=P.v_max, a_max=P.a_max, cap_to_path=cap))
        val = _valid(n)
        np.testing.assert_allclose(np.where(val, ck, 0), np.where(val, c, 0), atol=1e-4)
        # The profile from the kernel's own clearance: the clearance bands (eq. 34-35) are
        # steps, so a clearance within float32 rounding of a band edge (CUDA's fused
        # multiply-adds round differently from the CPU's) may take either band.
        c = np.where(val, ck, c)
        vr, wr, sr = A.speed_profile_reference(path, p0, n, v0, c, v_max=P.v_max, a_max=P.a_max, cap_to_path=cap)
        np.testing.assert_allclose(vk, vr, atol=1e-4)
        np.testing.assert_array_equal(sk, sr)
        np.testing.assert_allclose(wk, wr, atol=1e-4)
        # limits, segment by segment (segment sr of the input path holds each step's start)
        dr, dpsi = clear[0], clear[1].copy()
        dpsi[:, 0] = 0.0
        vc, vcl = A.speed_limits_reference(dr, dpsi, c, v_max=P.v_max, a_max=P.a_max)
        seg_curve = np.take_along_axis(vc, sr, 1)
        seg_clear = np.take_along_axis(vcl, sr, 1)
        R = np.take_along_axis(dr / np.maximum(np.abs(np.sin(0.5 * dpsi)), 1e-300), sr, 1)
        turning = np.take_along_axis(np.abs(dpsi) > 0.1, sr, 1)
        tol = 1e-5
        assert (vr[val] <= P.v_max + tol).all()
        assert (vr[val & turning] <= np.sqrt(P.a_max * R[val & turning]) + tol).all()  # eq. 33
        assert (vr[val] <= seg_curve[val] + tol).all() and (vr[val] <= seg_clear[val] + tol).all()
        prev = np.concatenate([v0[:, None], vr[:, :-1]], 1)
        assert (vr[val] <= prev[val] + P.a_max * 0.1 + tol).all()  # eq. 36
        if cap:
            assert (vr[val] <= np.take_along_axis(dr / 0.1, sr, 1)[val] + tol).all()
        # the new waypoints lie on the path, in order, never past its end
        assert (np.diff(np.where(val, sr, N), axis=1)[val[:, 1:]] >= 0).all()
    assert (vr[:8] < P.v_max - 1).any()  # sharp turns did slow some drones


def test_perturbation_bounded_and_waypoints_kept(device):
    rng = np.random.default_rng(4)
    delta = sample_perturbation(rng, B)
    assert np.abs(delta).max() <= 0.3 and np.abs(delta).max() > 0.2
    q = rng.normal(0, 1, (B, 4))
    q[:B // 2, 1:3] *= 0.1   # mostly level attitudes, and some arbitrary ones
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    dr, dpsi, dz, p0, psi0, n = _random_actions(rng)
    k = A.ActionKernels(B, device=device)
    qk, pk, dk = (A.copy_out(x) for x in k.perturb(q, psi0, dpsi, delta))
    qr, pr, dref = A.perturb_reference(q, psi0, dpsi, delta)
    np.testing.assert_allclose(qk, qr, atol=1e-12)
    np.testing.assert_allclose(pk, pr, atol=1e-12)
    np.testing.assert_allclose(dk, dref, atol=1e-12)
    # rotation between q and q' is |(roll, 0, yaw)| rotation angle <= |roll| + |yaw|
    dot = np.abs((qk * q).sum(1)).clip(0, 1)
    assert (2 * np.arccos(dot) <= np.abs(delta).sum(1) + 1e-9).all()
    assert np.abs(np.linalg.norm(qk, axis=1) - 1).max() < 1e-12
    # only the first step changes, and the waypoints stay where they were
    np.testing.assert_array_equal(dk[:, 1:], dpsi[:, 1:])
    np.testing.assert_allclose(A.to_cartesian_reference(dr, dk, p0, pk, n, dz),
                               A.to_cartesian_reference(dr, dpsi, p0, psi0, n, dz), atol=1e-9)
    # for a level attitude the heading moves by exactly the yaw perturbation
    level = A.euler_wxyz(np.zeros(B), np.zeros(B), psi0)
    _, pl, _ = A.perturb_reference(level, psi0, dpsi, delta)
    assert np.abs(A.wrap_reference(pl - psi0 - delta[:, 1])).max() < 1e-9


def test_expert_actions_from_bsplines(device):
    rng = np.random.default_rng(5)
    nb = 6
    esdf, org, grid = _open_esdf(nb, wall_y=3.0)
    # splines: straight lines at speeds 1-7 m/s along x from y in [-3, 2]
    ctrl = np.zeros((nb, 40, 3))
    speeds = np.linspace(1.0, 7.0, nb)
    y0 = np.linspace(-3, 2, nb)
    for b in range(nb):
        t = np.arange(40) * 0.1
        ctrl[b] = np.stack([speeds[b] * (t - 0.1), np.full(40, y0[b]), np.full(40, 2.0)], 1)
    ex = ExpertActions(nb, device=device)
    p0, wpts, vel = ex.sample(ctrl, np.full(nb, 40), np.zeros(nb))
    np.testing.assert_allclose(np.linalg.norm(vel, axis=1), speeds, rtol=1e-5)
    psi = np.zeros(nb)
    q = A.euler_wxyz(np.zeros(nb), np.zeros(nb), psi)
    delta = sample_perturbation(rng, nb)
    out = ex.extract(p0, wpts, vel, psi, esdf, org, 0.2, grid.shape, q_wxyz=q, delta=delta)
    assert set(out.n.tolist()) <= {10, 15, 20}
    want_n = A.horizon_reference(out.d_clear, np.linalg.norm(vel, axis=1))
    np.testing.assert_array_equal(out.n, want_n)
    val = _valid(out.n)
    assert (out.dr[~val] == 0).all() and (out.dr[val] > 0).all()
    assert (out.dr <= ActionConfig().dr_range[1] + 1e-6).all()   # Table 6: dr <= 0.8 m
    # the action rebuilds its world waypoints from the (perturbed) heading
    back = A.to_cartesian_reference(out.dr, out.dpsi, p0, out.psi, out.n, out.dz)
    np.testing.assert_allclose(np.where(val[..., None], back, 0), np.where(val[..., None], out.waypoints, 0), atol=1e-6)
    np.testing.assert_allclose(out.waypoints_body, heading_frame(out.waypoints, p0, out.psi, out.n))
    # near the wall (y0 = 2: 1 m away) the clearance limit (0.75 v_max = 6 m/s) slows the fast drone
    assert out.v[-1, :out.n[-1]].max() <= 0.75 * 8.0 + 1e-5
    pos, _, _, _ = bs.evaluate_reference(ctrl[-1], np.array([0.0]), 0.1)
    np.testing.assert_allclose(p0[-1], pos[0, 0], atol=1e-5)


def test_logged_actions_pass_the_gate_or_are_named(device):
    # Eq. 36 bounds only the rise of the speed: a plan accelerating at 6 m/s^2 into a
    # clearance band (the wall 1.2 m away: 0.75 v_max = 6 m/s) has its profile cut from
    # 6 m/s^2 to 0 within a step (60 m/s^3 > 30). extract_gated logs the plan flown
    # uniformly slower there, which passes; a plan that fails by itself stays failed.
    from rapid_kernels.feasibility import VIOLATION_NAMES, EsdfGrids, Limits, check_waypoints_reference

    nb, h, K = 4, 0.1, 40
    esdf, org, grid = _open_esdf(nb, wall_y=3.0)
    tau = (np.arange(K) - 1) * h
    ctrl = np.zeros((nb, K, 3))
    #            v0 m/s, a m/s^2, y m
    for b, (v0, acc, y) in enumerate([(2.0, 6.0, 1.5), (2.0, 0.0, -3.0), (3.0, 1.0, -2.0), (3.0, 0.0, -2.0)]):
        # a uniform cubic B-spline reproduces a quadratic with control points p(tau_k) - a h^2 / 6
        ctrl[b, :, 0] = v0 * tau + 0.5 * acc * tau ** 2 - acc * h * h / 6
        ctrl[b, :, 1], ctrl[b, :, 2] = y, 2.0
    ctrl[3, 6:, 1] += 0.15 * (-1.0) ** np.arange(K - 6)  # a zigzag: the plan's own jerk is far over
    lim = Limits()
    ex = ExpertActions(nb, device=device)
    t0, psi, n_ctrl = np.zeros(nb), np.zeros(nb), np.full(nb, K)
    _, vel, _, _ = bs.evaluate_reference(ctrl[0], np.array([0.0, 0.5]), h)
    np.testing.assert_allclose(vel[0, :, 0], [2.0, 5.0], atol=1e-9)
    p0, wpts, v = ex.sample(ctrl, n_ctrl, t0)
    plain = ex.extract(p0, wpts, v, psi, esdf, org, 0.2, grid.shape)
    grids = EsdfGrids(esdf, org, 0.2)

    def ref_code(ab):
        pts = np.concatenate([p0[:, None], ab.waypoints], axis=1)
        return check_waypoints_reference(pts, 0.1, ab.n + 1, limits=lim, esdf=grids, map_index=np.arange(nb))[0]

    assert VIOLATION_NAMES[ref_code(plain)[0]] == "jerk"  # the profile as eq. 36 writes it
    got, code, rescaled, scale = ex.extract_gated(ctrl, n_ctrl, t0, psi, esdf, org, 0.2, grid.shape, limits=lim)
    np.testing.assert_array_equal(code, ref_code(got))  # the kernel's verdict is the reference's on what is logged
    assert code[0] == 0 and rescaled[0]
    # the rescaled action lies on the plan, sampled at t + alpha i dt, and keeps the band
    alpha = scale[0]
    times = alpha * 0.1 * np.arange(1, N + 1)
    pos, _, _, _ = bs.evaluate_reference(ctrl[0], times, h)
    np.testing.assert_allclose(got.waypoints[0, :got.n[0]], pos[0, :got.n[0]], atol=1e-5)
    assert 0.5 < alpha < 1 and got.v[0, :got.n[0]].max() <= 0.75 * 8.0 + 1e-4
    back = A.to_cartesian_reference(got.dr, got.dpsi, p0, got.psi, got.n, got.dz)
    val = _valid(got.n)
    np.testing.assert_allclose(np.where(val[..., None], back, 0), np.where(val[..., None], got.waypoints, 0), atol=1e-6)
    # profiles that pass are logged as extract gives them
    assert (code[1:3] == 0).all() and not rescaled[1:3].any() and (scale[1:3] == 1).all()
    for f in ("dr", "dpsi", "waypoints", "waypoints_body", "v"):
        np.testing.assert_array_equal(getattr(got, f)[1:3], getattr(plain, f)[1:3])
    # an infeasible plan is not made feasible: its action is reported
    assert rescaled[3] and VIOLATION_NAMES[code[3]] in ("acceleration", "jerk")
