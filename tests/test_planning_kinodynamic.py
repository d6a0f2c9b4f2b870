"""Kinodynamic A*: paths on generated scenes keep the clearance (exact ESDF, fine
sampling) and the limits; the heuristic is a lower bound; failures are results."""

import dataclasses
import math

import numpy as np
import pytest

from planning_cases import case
from rapid_app.config import PlannerConfig
from rapid_app.planning.esdf_map import EsdfMap
from rapid_app.planning.kinodynamic import KinodynamicAstar, KinoParams, KinoStatus, heuristic
from rapid_kernels.types import GridSpec

P = KinoParams.from_config(PlannerConfig())


def _open_map(size=(30.0, 30.0, 10.0), res=0.4, value=5.0):
    grid = GridSpec((0.0, 0.0, 0.0), res, tuple(int(s / res) for s in size))
    return EsdfMap(np.full(grid.shape, value), grid)


def _check_path(r, m, goal, p=P, dt=0.01):
    t, pos, vel, acc = r.sample(dt)
    assert np.linalg.norm(pos[-1] - goal) <= p.goal_tolerance + 1e-9
    assert np.linalg.norm(vel, axis=1).max() <= p.v_max + 1e-6
    assert np.linalg.norm(acc, axis=1).max() <= p.a_max + 1e-6
    d = m.distance(pos)
    assert d.min() >= p.d_min, d.min()
    return pos


@pytest.mark.parametrize("family,seed,pair", [("forest", 1, 0), ("urban", 2, 1), ("cave", 3, 0),
                                              ("warehouse", 4, 0), ("office", 3, 2)])
def test_paths_on_scenes_keep_clearance_and_limits(family, seed, pair):
    sc, m, start, goal = case(family, seed, pair)
    r = KinodynamicAstar(m, P).search(start, goal)
    assert r.ok, (r.status, r.reason, r.expansions)
    pos = _check_path(r, m, goal)
    # against the primitives themselves: the ESDF is exact at voxel centres, so the true
    # distance may be lower by up to half a voxel diagonal
    d_true = sc.primitives().distance(pos[::5], cutoff=3.0)
    assert d_true.min() >= P.d_min - 0.2 * np.sqrt(3) / 2 - 1e-3, d_true.min()
    assert r.cost >= r.heuristic_start


def test_heuristic_is_a_lower_bound():
    rng = np.random.default_rng(0)
    d = rng.normal(0, 8, (200, 3))
    v = rng.normal(0, 3, (200, 3))
    h = heuristic(d, v, 10.0, 8.0)
    # brute force over T of the relaxation's cost (the same bound, found by search)
    T = np.linspace(1e-3, 30, 30001)[None, :]
    dn = np.linalg.norm(d, axis=1)
    e = d[:, None, :] - v[:, None, :] * T[..., None]
    J = 3 * (e * e).sum(-1) / T ** 3 + 10.0 * T
    J = np.where(T >= dn[:, None] / 8.0, J, np.inf)
    np.testing.assert_allclose(h, J.min(1), rtol=1e-3)
    # and h is below the cost of a real motion: constant acceleration d = v T + a T^2/2
    Tm = rng.uniform(0.5, 5, 200)
    a = 2 * (d - v * Tm[:, None]) / Tm[:, None] ** 2
    vend = np.linalg.norm(v + a * Tm[:, None], axis=1)
    ok = np.maximum(vend, np.linalg.norm(v, axis=1)) <= 8.0
    cost = (a * a).sum(1) * Tm + 10.0 * Tm
    assert (h[ok] <= cost[ok] + 1e-9).all()


@pytest.mark.parametrize("v0", [(0.0, 0.0, 0.0), (3.0, -2.0, 0.5)])
def test_admissible_search_on_open_space(v0):
    m = _open_map()
    p = dataclasses.replace(P, heuristic_weight=1.0, geodesic=False, shot_radius=0.0, goal_tolerance=0.6,
                            resolution=0.6)
    r = KinodynamicAstar(m, p).search([5, 5, 5], [20, 14, 4], v0)
    assert r.ok, r.reason
    _check_path(r, m, np.array([20, 14, 4.0]), p)
    # every node's heuristic is below the cost the path still had to pay from it
    assert r.heuristic_start <= r.cost
    togo = r.cost - r.node_g
    assert (r.node_h <= togo + 1e-9).all(), (r.node_h, togo)


def test_analytic_shot_reaches_the_goal_exactly_in_open_space():
    m = _open_map()
    r = KinodynamicAstar(m, P).search([5, 5, 5], [25, 20, 6])
    assert r.ok and r.shot and r.expansions <= 1
    t, pos, vel, _ = r.sample(0.01)
    np.testing.assert_allclose(pos[-1], [25, 20, 6], atol=1e-9)
    np.testing.assert_allclose(vel[-1], 0.0, atol=1e-9)


def test_failures_are_clear_results():
    m = _open_map()
    vals = m.values.copy()
    # a hollow box around the goal: walls 0.8 m thick, inside free
    c = m.grid.centres()
    inner = (np.abs(c - [20, 20, 5]) < 2.0).all(-1)
    outer = (np.abs(c - [20, 20, 5]) < 2.8).all(-1)
    vals[outer & ~inner] = -0.4
    from rapid_kernels.esdf import esdf_reference
    occ = (vals < 0).astype(np.uint8)
    shell = EsdfMap(esdf_reference(occ, m.res), m.grid)
    s = KinodynamicAstar(shell, P)
    r = s.search([5, 5, 5], [20, 20, 5])
    assert r.status == KinoStatus.UNREACHABLE and not r.ok and "not connected" in r.reason
    r = s.search([20, 20, 5], [5, 5, 5])  # the start enclosed
    assert r.status == KinoStatus.UNREACHABLE and not r.ok and "not connected" in r.reason
    assert s.search([20, 17.6, 5], [5, 5, 5]).status == KinoStatus.START_IN_COLLISION
    assert s.search([5, 5, 5], [20, 17.6, 5]).status == KinoStatus.GOAL_IN_COLLISION
    assert s.search([5, 5, 5], [50, 5, 5]).status == KinoStatus.GOAL_OUTSIDE_MAP
    assert s.search([-1, 5, 5], [5, 5, 5]).status == KinoStatus.START_OUTSIDE_MAP
    assert s.search([5, 5, 5], [10, 5, 5], v0=[9, 0, 0]).status == KinoStatus.INFEASIBLE_START
    # the shot from the start is blocked by the shell: 3 expansions cannot reach the goal
    tiny = dataclasses.replace(P, max_expansions=3)
    r = KinodynamicAstar(shell, tiny).search([5, 5, 5], [26, 26, 5])
    assert r.status == KinoStatus.BUDGET and r.cost == np.inf and "3 expansions" in r.reason


def test_guide_path_keeps_the_search_in_its_tube():
    # A wall across the map with two gaps; the guide goes through the far one.
    m = _open_map(size=(30.0, 30.0, 6.0))
    c = m.grid.centres()
    wall = (np.abs(c[..., 0] - 15) < 0.6) & ~(np.abs(c[..., 1] - 6) < 2.0) & ~(np.abs(c[..., 1] - 24) < 2.0)
    from rapid_kernels.esdf import esdf_reference
    mm = EsdfMap(esdf_reference(wall.astype(np.uint8), m.res), m.grid)
    guide = np.array([[5, 15, 3], [15, 24, 3], [25, 15, 3.0]])
    r = KinodynamicAstar(mm, P).search([5, 15, 3], [25, 15, 3], guide=guide)
    assert r.ok, r.reason
    pos = _check_path(r, mm, np.array([25, 15, 3.0]))
    crossing = pos[np.argmin(np.abs(pos[:, 0] - 15))]
    assert crossing[1] > 20  # through the guide's gap, not the near one


def test_geodesic_steps_equal_a_dilation_breadth_first_search():
    """The BFS kernel of EsdfMap.geodesic_steps equals the level-by-level binary dilation
    (26-neighbourhood) over the free coarse cells it replaced, on random fields and goals."""
    from scipy import ndimage

    rng = np.random.default_rng(5)
    for _ in range(4):
        shape = tuple(int(v) for v in rng.integers(12, 50, 3))
        vals = ndimage.uniform_filter(rng.uniform(-1, 3, shape), 5) * 3
        m = EsdfMap(vals, GridSpec((0.0, 0.0, 0.0), 0.2, shape))
        goal = rng.uniform(0.2, 1.0, 3) * np.array(shape) * 0.2 * 0.8
        steps, _ = m.geodesic_steps(goal, 0.5)
        safe = m.safe_cells(0.5)
        n = np.array(safe.shape)
        cn = -(-n // 3)
        pad = np.zeros(cn * 3, bool)
        pad[:n[0], :n[1], :n[2]] = safe
        free = pad.reshape(cn[0], 3, cn[1], 3, cn[2], 3).any(axis=(1, 3, 5))
        gc = tuple(int(v) for v in m.cell_of(goal.reshape(1, 3))[0][0] // 3)
        ref = np.full(free.shape, -1, np.int32)
        if free[gc]:
            front = np.zeros(free.shape, bool)
            front[gc] = True
            seen, k = front.copy(), 0
            while front.any():
                ref[front] = k
                k += 1
                front = ndimage.binary_dilation(front, structure=np.ones((3, 3, 3), bool)) & free & ~seen
                seen |= front
        np.testing.assert_array_equal(steps, ref)


def test_expansion_kernel_equals_the_numpy_child_evaluation():
    """rapid_kernels.kino_expand (what the search runs) gives every child of random nodes
    the numpy evaluation: speed limit, closed-set cell, sample clearance, guide progress and
    distance, geodesic bound and reach, and the heuristic there."""
    from rapid_app.planning.kinodynamic import _Guide
    from rapid_kernels.kino_expand import IN_TUBE, REACH, SAFE, V_OK

    sc, m, start, goal = case("forest", 1, 0)
    a = KinodynamicAstar(m, P)
    guide = _Guide(np.stack([start, 0.5 * (start + goal) + np.array([0.0, 4.0, 0.0]), goal]))
    a._geo = m.geodesic_steps(goal, P.d_min)
    ex = a._expander(guide, goal)
    rng = np.random.default_rng(2)
    lo, hi = m.origin, m.origin + np.array(m.grid.shape) * m.res
    checked = yaw_cut = few = 0
    assert math.isfinite(P.yaw_rate_max)
    for _ in range(60):
        p = rng.uniform(lo, hi)
        v = rng.normal(0, 3, 3)
        s_par = rng.uniform(0, guide.length)
        win = guide.window(s_par - P.guide_tube, s_par + P.v_max * float(a.tau.max()) + P.guide_tube)
        flags, k3, p1, v1, s1, lb, h = (x.copy() for x in ex.expand(p, v, win))
        U, tau = a.U, a.tau
        v_ref = v + U * tau[:, None]
        p_ref = p + v * tau[:, None] + 0.5 * U * tau[:, None] ** 2
        np.testing.assert_allclose(v1, v_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(p1, p_ref, rtol=0, atol=1e-12)
        # The heading's turn rate at 4001 samples a primitive (held below heading_speed_min);
        # children within 0.1% of the limit may take either answer (the samples miss the peak).
        ts = tau[:, None] * np.linspace(0.0, 1.0, 4001)[None]
        vx, vy = v[0] + U[:, :1] * ts, v[1] + U[:, 1:2] * ts
        vxy2 = vx ** 2 + vy ** 2
        rate = np.where(vxy2 >= P.heading_speed_min ** 2,
                        np.abs(vx * U[:, 1:2] - vy * U[:, :1]) / np.maximum(vxy2, 1e-300), 0.0).max(1)
        clear = np.abs(rate - P.yaw_rate_max) > 1e-3 * P.yaw_rate_max
        want = (np.linalg.norm(v_ref, axis=1) <= P.v_max * (1 + 1e-9)) & (rate <= P.yaw_rate_max)
        np.testing.assert_array_equal((flags & V_OK != 0)[clear], want[clear])
        yaw_cut += int((~(rate <= P.yaw_rate_max) & (np.linalg.norm(v_ref, axis=1) <= P.v_max))[clear].sum())
        np.testing.assert_array_equal(k3, np.floor((p_ref - m.origin) / P.resolution).astype(np.int64))
        # Samples t k / n, k = 1..n, n from the primitive's top speed (at an end), <= K.
        top = np.maximum(np.linalg.norm(v), np.linalg.norm(v_ref, axis=1))
        n = np.minimum(np.ceil(top * tau / (0.5 * m.res)).astype(int) + 1, a.K)
        safe = np.array([m.is_safe(p + v * s[:, None] + 0.5 * U[c] * s[:, None] ** 2, P.d_min).all()
                         for c in range(len(U)) for s in [tau[c] * np.arange(1, n[c] + 1) / n[c]]])
        np.testing.assert_array_equal(flags & SAFE != 0, safe)
        # consecutive samples (and the parent) within res / 2 wherever the speed is within
        # v_max (as every node of a search is; these random nodes may be faster)
        gap = top * tau / n
        assert np.all(gap[top <= P.v_max] <= 0.5 * m.res * (1 + 1e-12))
        few += int((n < a.K).sum())
        gd, s_ref = guide.project(p_ref, s_par - P.guide_tube, s_par + P.v_max * float(a.tau.max()) + P.guide_tube)
        np.testing.assert_array_equal(flags & IN_TUBE != 0, gd <= P.guide_tube)
        np.testing.assert_array_equal(s1, s_ref)
        lb_ref, reach = a._length_lb(p_ref)
        np.testing.assert_array_equal(flags & REACH != 0, reach)
        np.testing.assert_allclose(lb[reach], lb_ref[reach], rtol=0, atol=1e-12)
        np.testing.assert_allclose(h[reach], heuristic(goal - p_ref, v_ref, P.lambda_time, P.v_max, lb_ref)[reach],
                                   rtol=1e-9)
        checked += int(safe.sum())
    assert checked > 0  # some children were safe (the test saw both outcomes)
    assert yaw_cut > 0  # and some were cut by the heading's turn rate alone
    assert few > 0      # and some slow primitives tested fewer than K samples


def test_safe_distance_equals_the_scipy_chessboard_transform():
    """EsdfMap.safe_distance (what the host kernels read: they skip the samples a safe
    distance proves) is scipy's chessboard distance transform with the outside of the grid
    not safe, capped; 0 exactly on the cells that are not safe."""
    from scipy import ndimage

    from rapid_app.planning.esdf_map import SAFE_DISTANCE_CAP, chessboard_distance_capped

    def ref(mask, cap):
        d = ndimage.distance_transform_cdt(np.pad(mask, 1), metric="chessboard")[1:-1, 1:-1, 1:-1]
        return np.minimum(d, cap)

    _, m, _, _ = case("forest", 1, 0)
    for th in (P.d_min, 0.25):
        got = m.safe_distance(th)
        np.testing.assert_array_equal(got, ref(m.safe_cells(th), SAFE_DISTANCE_CAP))
        np.testing.assert_array_equal(got > 0, m.safe_cells(th))
        assert got.max() == SAFE_DISTANCE_CAP and (got == 2).any()  # the kernels skip samples here
        np.testing.assert_array_equal(m.safe_cells_warp(th).numpy(), got)
    rng = np.random.default_rng(3)
    for shape, p_free, cap in [((40, 31, 9), 0.97, 6), ((5, 1, 4), 1.0, 4), ((2, 7, 7), 0.9, 3), ((12, 12, 12), 0.999, 9)]:
        mask = rng.random(shape) < p_free
        np.testing.assert_array_equal(chessboard_distance_capped(mask, cap), ref(mask, cap))


def test_shot_tube_test_equals_the_dense_distance_reference():
    """_shot_in_tube (k-d trees) decides as the dense distance matrices do, on random
    guides and shots near and away from them."""
    from rapid_app.planning.kinodynamic import _Guide

    m = _open_map()
    a = KinodynamicAstar(m, P)
    rng = np.random.default_rng(4)
    outcomes = set()
    for _ in range(80):
        poly = np.cumsum(rng.normal(0, 3, (5, 3)), axis=0) + 15
        g = _Guide(poly)
        t = np.linspace(0, 1, 60)[:, None]
        i, j = sorted(rng.choice(len(g.pts), 2, replace=False))
        pts = g.pts[i] + (g.pts[j] - g.pts[i]) * t + rng.normal(0, rng.uniform(0.1, 2.5), (60, 3))
        s_par = g.s[i]
        tube = P.guide_tube
        d, _ = g.project(pts, s_par - tube)
        rest = g.pts[g.s >= s_par + tube]
        want = bool(d.max() <= tube) and (len(rest) == 0 or bool(
            np.sqrt(((rest[:, None, :] - pts[None]) ** 2).sum(-1).min(1)).max() <= tube))
        assert a._shot_in_tube(pts, g, s_par) == want
        outcomes.add(want)
    assert outcomes == {True, False}


def test_kernel_heuristic_equals_the_numpy_reference():
    """kino_expand.heuristic_at (what the search runs) equals heuristic() on random
    offsets and velocities, with and without a geodesic length bound, including a goal
    reached (d = 0), velocities toward and away from the goal and the three-root case."""
    import warp as wp

    from rapid_kernels.kino_expand import heuristic_at

    @wp.kernel
    def _h(d: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d), lb: wp.array(dtype=wp.float64),
           rho: wp.float64, vmax: wp.float64, out: wp.array(dtype=wp.float64)):
        i = wp.tid()
        out[i] = heuristic_at(d[i], v[i], rho, vmax, lb[i])

    rng = np.random.default_rng(11)
    M = 4000
    scale = rng.choice([0.01, 0.3, 3.0, 30.0], (M, 1))
    d = rng.normal(0, 1, (M, 3)) * scale
    v = rng.normal(0, 1, (M, 3)) * rng.choice([0.0, 0.5, 3.0, 8.0], (M, 1))
    d[:5] = 0.0  # at the goal
    v[5:40] = -d[5:40] / np.linalg.norm(d[5:40], axis=1, keepdims=True) * 6.0  # flying away
    lb = np.where(rng.random(M) < 0.5, np.linalg.norm(d, axis=1) * rng.uniform(1.0, 3.0, M), 0.0)
    for rho in (0.5, 10.0, 100.0):
        out = wp.zeros(M, dtype=wp.float64, device="cpu")
        wp.launch(_h, dim=M, inputs=[wp.array(d, dtype=wp.vec3d), wp.array(v, dtype=wp.vec3d),
                                     wp.array(lb, dtype=wp.float64), rho, P.v_max], outputs=[out], device="cpu")
        ref = heuristic(d, v, rho, P.v_max, lb)
        np.testing.assert_allclose(out.numpy(), ref, rtol=1e-9, atol=1e-12)


def _same_result(a, b):
    assert (a.status, a.reason, a.expansions, a.shot) == (b.status, b.reason, b.expansions, b.shot)
    for name in ("coef", "durations", "node_g", "node_h"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12, err_msg=name)
    assert a.cost == pytest.approx(b.cost, rel=1e-12) or a.cost == b.cost == np.inf


@pytest.mark.parametrize("family,seed,pair", [("forest", 1, 0), ("urban", 2, 1), ("cave", 3, 0),
                                              ("warehouse", 4, 0), ("office", 3, 2)])
def test_search_kernel_equals_the_python_search(family, seed, pair):
    """The whole search as one kernel thread (rapid_kernels.kino_search) expands the same
    nodes in the same order as the Python loop and returns the same path: unguided, guided
    by each topological class, with fine primitives, in a narrow tube, and at a budget."""
    from rapid_app.planning.topo import TopoParams, TopoPlanner

    sc, m, start, goal = case(family, seed, pair)
    cfg = PlannerConfig()
    classes = TopoPlanner(m, TopoParams.from_config(cfg, family=family)).search(
        start, goal, rng=np.random.default_rng(seed)).classes
    guides = [None] + [c.path for c in classes[:3]]
    fine = dataclasses.replace(P, durations=(0.25, 0.5))
    narrow = dataclasses.replace(P, guide_tube=1.0)
    budget = dataclasses.replace(P, max_expansions=40)
    runs = 0
    for params in (P, fine, narrow, budget):
        astar = KinodynamicAstar(m, params)
        for g in guides:
            _same_result(astar.search(start, goal, guide=g, method="python"), astar.search(start, goal, guide=g))
            runs += 1
        assert astar.pool_fallbacks == 0
    assert runs >= 4 * 2


def test_search_kernel_failures_and_pool_overflow_match_python():
    m = _open_map(size=(30.0, 30.0, 6.0))
    c = m.grid.centres()
    from rapid_kernels.esdf import esdf_reference

    wall = np.abs(c[..., 0] - 15) < 0.6
    wall &= ~(np.abs(c[..., 1] - 6) < 2.0)
    mm = EsdfMap(esdf_reference(wall.astype(np.uint8), m.res), m.grid)
    # A guide straight through the wall: its tube holds no way round, so the search
    # exhausts its space (NO_PATH) the same way in both.
    guide = np.array([[5, 24, 3], [25, 24, 3.0]])
    astar = KinodynamicAstar(mm, dataclasses.replace(P, guide_tube=1.0))
    a = astar.search([5, 24, 3], [25, 24, 3], guide=guide, method="python")
    assert a.status == KinoStatus.NO_PATH
    _same_result(a, astar.search([5, 24, 3], [25, 24, 3], guide=guide))
    # A pool too small for the search: the kernel stops and the Python loop answers.
    small = KinodynamicAstar(mm, P)
    small.pool_cap = 30
    b = small.search([5, 24, 3], [25, 24, 3])
    assert small.pool_fallbacks == 1 and b.ok
    _same_result(KinodynamicAstar(mm, P, method="python").search([5, 24, 3], [25, 24, 3]), b)
    with pytest.raises(ValueError, match="method"):
        KinodynamicAstar(mm, P, method="numba")


# Queries whose unlimited paths break the limit (maze 2/0's did until the expansion's
# sample count followed the primitive's speed; its unlimited path now turns at 2 rad/s).
@pytest.mark.parametrize("family,seed,pair", [("office", 1, 0), ("maze", 1, 1)])
def test_paths_keep_the_heading_turn_rate(family, seed, pair):
    """A path found under yaw_rate_max turns the heading (along the horizontal velocity,
    held below heading_speed_min) no faster than that, at fine samples of every primitive
    and of the shot (checked at its samples ~res/2 apart: 2% slack between them); without
    the limit the same query turns faster (the limit binds)."""
    _, m, start, goal = case(family, seed, pair)
    rates = {}
    for wl in (P.yaw_rate_max, math.inf):
        r = KinodynamicAstar(m, dataclasses.replace(P, yaw_rate_max=wl)).search(start, goal)
        assert r.ok and not r.yaw_relaxed, r.reason
        p, v, a = r.state_at(np.linspace(0.0, r.duration, 20001))
        vxy2 = v[:, 0] ** 2 + v[:, 1] ** 2
        rate = np.where(vxy2 >= P.heading_speed_min ** 2,
                        np.abs(v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.maximum(vxy2, 1e-300), 0.0)
        rates[wl] = rate.max()
    assert rates[P.yaw_rate_max] <= 1.02 * P.yaw_rate_max
    assert rates[math.inf] > 1.02 * P.yaw_rate_max


def test_search_that_fails_under_the_heading_limit_runs_again_without_it():
    """A limit this query's paths cannot meet (0.05 rad/s: turns only below
    heading_speed_min) fails the first search; the second, unlimited, finds the same path
    as a search without the limit, and the result says so."""
    _, m, start, goal = case("maze", 2, 1)
    r = KinodynamicAstar(m, dataclasses.replace(P, yaw_rate_max=0.05)).search(start, goal)
    free = KinodynamicAstar(m, dataclasses.replace(P, yaw_rate_max=math.inf)).search(start, goal)
    assert r.ok and r.yaw_relaxed and free.ok and not free.yaw_relaxed
    np.testing.assert_array_equal(r.coef, free.coef)
    assert r.expansions > free.expansions


def _fresh(mm, params, start, goal, guide):
    """The same search on a new planner (nothing remembered)."""
    return KinodynamicAstar(mm, params).search(start, goal, guide=guide)


def test_a_failure_is_reused_only_for_a_guide_that_agrees_where_the_search_read_it():
    """A wall with one gap far from the guides: every guide along y = 24 stalls at the wall
    (the tube holds no way round). Guides that share the first 17 m (the search reads up to
    its progress at the wall + look-ahead) get the first failure back without a search, and
    that is what a search of their own gives; a guide that differs within that part, and a
    search that succeeds, are searched."""
    m = _open_map(size=(30.0, 30.0, 6.0))
    c = m.grid.centres()
    from rapid_kernels.esdf import esdf_reference

    wall = (np.abs(c[..., 0] - 15) < 0.6) & ~(np.abs(c[..., 1] - 6) < 2.0)
    mm = EsdfMap(esdf_reference(wall.astype(np.uint8), m.res), m.grid)
    p = dataclasses.replace(P, guide_tube=1.0)
    start, goal = np.array([5.0, 24.0, 3.0]), np.array([25.0, 15.0, 3.0])
    guide_a = np.array([start, [22, 24, 3], goal])
    guide_b = np.array([start, [22, 24, 3], [20, 15, 3], goal])      # splits from a at 17 m
    guide_c = np.array([start, [10, 25, 3], [22, 24, 3], goal])      # differs from a at once
    astar = KinodynamicAstar(mm, p)
    astar.reuse_failures = True
    a = astar.search(start, goal, guide=guide_a)
    assert a.status == KinoStatus.NO_PATH and a.expansions > 0 and not a.reused
    b = astar.search(start, goal, guide=guide_b)
    fb = _fresh(mm, p, start, goal, guide_b)
    assert b.reused and b.expansions == 0
    assert (b.status, b.reason, b.yaw_relaxed) == (fb.status, fb.reason, fb.yaw_relaxed)
    assert fb.expansions == a.expansions  # the fresh search of b repeats a's, node for node
    cc = astar.search(start, goal, guide=guide_c)
    assert not cc.reused and cc.expansions > 0
    _same_result(cc, _fresh(mm, p, start, goal, guide_c))
    # through the gap: found, and never remembered (only failures are)
    n_failed = len(astar._failures)
    guide_d = np.array([start, [15, 6, 3], goal])
    d = astar.search(start, goal, guide=guide_d)
    assert d.ok and not d.reused and len(astar._failures) == n_failed
    # other start, goal or v0: searched
    e = astar.search(start, goal, (0.5, 0.0, 0.0), guide=guide_b)
    assert not e.reused


def test_a_failure_whose_shot_read_the_whole_guide_is_reused_only_for_that_guide():
    """In open space the start's straight shot is collision-free and within the speed
    limits, so its tube test runs (and fails: the guide detours), reading the guide to its
    end; a budget of a few expansions then ends the search. A guide that shares the first
    part but ends otherwise is searched again; the same guide gets the failure back."""
    m = _open_map(size=(30.0, 30.0, 6.0))
    p = dataclasses.replace(P, max_expansions=5, yaw_rate_max=math.inf)
    start, goal = np.array([5.0, 15.0, 3.0]), np.array([25.0, 15.0, 3.0])
    guide_a = np.array([start, [5, 27, 3], [25, 27, 3], goal])
    guide_b = np.array([start, [5, 27, 3], [20, 27, 3], goal])
    astar = KinodynamicAstar(m, p)
    astar.reuse_failures = True
    a = astar.search(start, goal, guide=guide_a)
    assert a.status == KinoStatus.BUDGET and not a.reused
    assert astar._failures[-1][3]  # remembered with the whole guide
    b = astar.search(start, goal, guide=guide_b)
    assert not b.reused and b.expansions == 5
    again = astar.search(start, goal, guide=guide_a)
    assert again.reused and again.status == KinoStatus.BUDGET
