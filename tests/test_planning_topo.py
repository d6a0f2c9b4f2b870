"""Topological paths (Algorithm 2): class paths are collision-free against the exact
ESDF at fine sampling, pairwise VD-inequivalent, sorted by length with ids 1..K; an
obstacle between start and goal gives a class on each side; shortening never lengthens;
the classes refine into gated trajectories."""

import math

import numpy as np
import pytest

from planning_cases import case, covered_case, pillar_map
from rapid_app.config import PlannerConfig
from rapid_app.planning.topo import TopoParams, TopoPlanner, max_classes_for, path_length, plan_classes, resample

CFG = PlannerConfig()


def _fine(path, step=0.02):
    return resample(path, max(2, int(math.ceil(path_length(path) / step)) + 1))


def _check_classes(tp, r, start, goal, k_max):
    m = tp.map
    assert r.ok, r.reason
    assert 1 <= len(r.classes) <= k_max
    assert [c.homotopy_id for c in r.classes] == list(range(1, len(r.classes) + 1))
    lengths = [c.length for c in r.classes]
    assert lengths == sorted(lengths)
    # Lipschitz slack of the sampled visibility test (module docstring of topo)
    slack = math.sqrt(3) * m.res / 4 + 1e-9
    for c in r.classes:
        np.testing.assert_allclose(c.path[0], start)
        np.testing.assert_allclose(c.path[-1], goal)
        assert abs(path_length(c.path) - c.length) < 1e-9
        d = m.distance(_fine(c.path))
        assert d.min() >= tp.p.clearance - slack, d.min()
    for i in range(len(r.classes)):
        for j in range(i + 1, len(r.classes)):
            assert not tp.equivalent(r.classes[i].path, r.classes[j].path), (i, j)


@pytest.mark.parametrize("family,seed,pair", [("forest", 1, 0), ("urban", 2, 1), ("office", 3, 2), ("maze", 2, 0)])
def test_classes_on_scenes(family, seed, pair):
    # covered_case: occupancy covers shapes thinner than a voxel (planning_cases), so the
    # primitives themselves can be checked too
    sc, m, start, goal = covered_case(family, seed, pair)
    if not (m.is_safe(start[None], CFG.d_min)[0] and m.is_safe(goal[None], CFG.d_min)[0]):
        pytest.skip("start or goal too close to a sub-voxel shape in the covering map")
    tp = TopoPlanner(m, TopoParams.from_config(CFG, family=family))
    r = tp.search(start, goal, rng=np.random.default_rng(seed))
    _check_classes(tp, r, start, goal, max_classes_for(family, CFG))
    # against the primitives: true distance >= map distance - half a voxel diagonal
    pts = np.concatenate([_fine(c.path, 0.05) for c in r.classes])
    d_true = sc.primitives().distance(pts, cutoff=3.0)
    assert d_true.min() >= CFG.d_min - math.sqrt(3) * m.res * (0.25 + 0.5) - 1e-3, d_true.min()


def test_obstacle_between_start_and_goal_gives_a_class_each_side():
    m, start, goal = pillar_map()
    tp = TopoPlanner(m, TopoParams(max_classes=5))
    r = tp.search(start, goal, rng=np.random.default_rng(0))
    _check_classes(tp, r, start, goal, 5)
    assert len(r.classes) >= 2
    # side of the pillar (centre y = 5) where each class crosses x = 8
    sides = set()
    for c in r.classes:
        p = _fine(c.path)
        sides.add(np.sign(p[np.argmin(np.abs(p[:, 0] - 8.0)), 1] - 5.0))
    assert sides == {-1.0, 1.0}
    # the two ways round are not equivalent, two paths on the same side are
    a = np.array([start, [8.0, 2.5, 1.5], goal])
    b = np.array([start, [8.0, 7.5, 1.5], goal])
    a2 = np.array([start, [7.0, 2.2, 1.2], [9.0, 2.6, 1.6], goal])
    assert not tp.equivalent(a, b) and tp.equivalent(a, a2)


def test_shortening_never_increases_length():
    sc, m, start, goal = case("forest", 1, 0)
    tp = TopoPlanner(m, TopoParams.from_config(CFG, family="forest"))
    guards, conns, _ = tp.build_roadmap(start, goal, np.random.default_rng(3))
    raw = tp.raw_paths(guards, conns, start, goal)
    assert len(raw) >= 3
    for p in raw[:40]:
        s = tp.shorten(p)
        assert path_length(s) <= path_length(p) + 1e-9
        np.testing.assert_allclose(s[0], p[0])
        np.testing.assert_allclose(s[-1], p[-1])
        assert m.distance(_fine(s)).min() >= tp.p.clearance - math.sqrt(3) * m.res / 4 - 1e-9


@pytest.mark.parametrize("family", ["forest", "warehouse", "urban"])
def test_shorten_kernel_equals_the_python_shortening(family):
    """shorten_many (a kernel thread a path) against shorten (the Python chords): the same
    corners, to rounding (the kernel's arithmetic may fuse a multiply-add), on a query's
    raw paths and on paths bent by random detours."""
    sc, m, start, goal = case(family, 1, 0)
    tp = TopoPlanner(m, TopoParams.from_config(CFG, family=family))
    guards, conns, _ = tp.build_roadmap(start, goal, np.random.default_rng(3))
    paths = tp.raw_paths(guards, conns, start, goal)[:30]
    rng = np.random.default_rng(2)
    for p in list(paths[:10]):
        q = p.copy()
        q[1:-1] += rng.normal(0, 0.3, q[1:-1].shape)
        paths.append(q)
    paths.append(np.stack([start, goal]))
    got = tp.shorten_many(paths)
    assert len(got) == len(paths) > 5
    for p, g in zip(paths, got):
        want = tp.shorten(p)
        assert g.shape == want.shape
        np.testing.assert_allclose(g, want, rtol=0, atol=1e-9)


@pytest.mark.parametrize("family", ["forest", "warehouse", "urban"])
def test_representatives_kernel_equals_the_python_filter(family):
    """The greedy VD filter as one kernel thread keeps the paths the Python loop of
    first_equivalent keeps, in order, at several caps."""
    sc, m, start, goal = case(family, 1, 0)
    tp = TopoPlanner(m, TopoParams.from_config(CFG, family=family))
    guards, conns, _ = tp.build_roadmap(start, goal, np.random.default_rng(3))
    raw = sorted(tp.raw_paths(guards, conns, start, goal), key=path_length)
    assert len(raw) >= 3
    for cap in (1, 4, 50):
        got = tp.representatives(raw, cap)
        want = tp.representatives(raw, cap, method="python")
        assert [id(p) for p in got] == [id(p) for p in want]
    if family == "forest":  # many variants of few classes
        assert 1 < len(tp.representatives(raw, 50)) < len(raw)


def test_same_seed_same_classes_and_failures_are_results():
    m, start, goal = pillar_map()
    tp = TopoPlanner(m, TopoParams())
    r1 = tp.search(start, goal, rng=np.random.default_rng(5))
    r2 = tp.search(start, goal, rng=np.random.default_rng(5))
    assert len(r1.classes) == len(r2.classes)
    for a, b in zip(r1.classes, r2.classes):
        np.testing.assert_array_equal(a.path, b.path)
    bad = tp.search([8.0, 5.0, 1.5], goal, rng=np.random.default_rng(0))  # inside the pillar
    assert not bad.ok and "start" in bad.reason
    out = tp.search(start, [50.0, 5.0, 1.5], rng=np.random.default_rng(0))
    assert not out.ok and "goal" in out.reason


def test_classes_refine_into_gated_trajectories_in_their_class():
    m, start, goal = pillar_map()
    r, plans = plan_classes(m, start, goal, CFG, rng=np.random.default_rng(0), max_classes=3)
    assert len(plans) == len(r.classes) >= 2
    for p in plans:
        assert p.ok, p.reason
        assert p.in_class
        b = p.bspline
        pos = b.evaluate(np.linspace(0.0, b.duration, 400))[0]
        assert m.distance(pos).min() >= CFG.d_min - 1e-6
        np.testing.assert_allclose(pos[-1], goal, atol=1e-6)
    assert {p.bspline.lambda_obs for p in plans} == {1.0}
    # 7.2.2: lambda_obs per episode, i.e. per class, when given as a function of the class index
    lams = (0.5, 2.0, 1.3)
    r2, per = plan_classes(m, start, goal, CFG, rng=np.random.default_rng(0), max_classes=3, lambda_obs=lams.__getitem__)
    assert [p.bspline.lambda_obs for p in per] == list(lams[:len(per)])


@pytest.mark.parametrize("limit", [dict(f_max=8.0), dict(v_max=0.1), dict(a_max=0.1), dict(omega_max=0.1),
                                   dict(j_max=0.1)])
def test_limits_no_motion_can_meet_give_failed_plans_not_exceptions(limit):
    """Limits that make every motion infeasible (thrust below the weight, crawling speed,
    no acceleration, no turning): each class comes back not ok, with a reason."""
    import dataclasses

    m, start, goal = pillar_map()
    r, plans = plan_classes(m, start, goal, dataclasses.replace(CFG, **limit), rng=np.random.default_rng(0),
                            max_classes=2)
    assert plans and not any(p.ok for p in plans)
    assert all(p.reason and p.reason != "feasible" for p in plans)


def test_duplicate_trajectories_are_marked_and_the_rest_are_distinct():
    """A warehouse query of the global-plan bench (scene 2, query 1, 4 classes) whose class
    paths are pairwise VD-inequivalent but whose trajectories 2 and 3 are VD-equivalent to
    class 1's: they are marked duplicates of 1 (generate skips them), and the trajectories
    kept are pairwise inequivalent by the numpy test; on the pillar map (one class each
    side) nothing is marked."""
    from rapid_app.config import Config
    from rapid_app.pipeline.loop import privileged_map
    from rapid_app.planning.esdf_map import EsdfMap
    from rapid_app.scenes import generate_scene
    from rapid_app.scenes.startgoal import sample_start_goal

    cfg = Config()
    sc = generate_scene("warehouse", 2, cfg.scenes)
    m = EsdfMap.from_global_map(privileged_map(sc, cfg, "cpu"))
    rng = np.random.default_rng([7, 1])
    start, goal = sample_start_goal(sc, rng, cfg.scenes)
    r, plans = plan_classes(m, start, goal, cfg.planner, rng=rng, family="warehouse", max_classes=4)
    tp = TopoPlanner(m, TopoParams.from_config(cfg.planner, family="warehouse"))
    for a in range(len(r.classes)):
        for b in range(a + 1, len(r.classes)):
            assert not tp.equivalent_reference(r.classes[a].path, r.classes[b].path)

    def traj(c):
        return c.bspline.evaluate(np.linspace(0.0, c.bspline.duration, max(2, int(c.bspline.duration / 0.05) + 1)))[0]

    ok = {c.homotopy_id: c for c in plans if c.ok}
    dups = {h: c.duplicate_of for h, c in ok.items() if c.duplicate_of}
    assert dups, "this query has trajectories in the same class"
    kept = [c for c in ok.values() if not c.duplicate_of]
    for h, d in dups.items():
        assert d in ok and not ok[d].duplicate_of
        assert tp.equivalent_reference(traj(ok[h]), traj(ok[d]))
        assert ok[d].in_class or not ok[h].in_class  # an in-class trajectory is kept first
    for a in range(len(kept)):
        for b in range(a + 1, len(kept)):
            assert not tp.equivalent_reference(traj(kept[a]), traj(kept[b]))
    pm, ps, pg = pillar_map()
    _, pplans = plan_classes(pm, ps, pg, CFG, rng=np.random.default_rng(0), max_classes=3)
    assert all(p.duplicate_of == 0 for p in pplans)
    # As generate asks (distinct=slots, the family's K classes from the roadmap): classes
    # are planned in order until that many distinct feasible ones are found, the rest are
    # not planned; the same plans and marks as far as it goes. Here class 4 fills the second
    # slot past the duplicates 2 and 3, and class 5 (not among 4 classes) the third.
    want = len(kept)
    for n_slots, n_planned in ((want, max(ok)), (want + 1, max(ok) + 1)):
        rng = np.random.default_rng([7, 1])
        start2, goal2 = sample_start_goal(sc, rng, cfg.scenes)
        np.testing.assert_array_equal(start2, start)
        r2, p2 = plan_classes(m, start, goal, cfg.planner, rng=rng, family="warehouse", distinct=n_slots)
        assert len(r2.classes) > len(r.classes)
        assert sum(c.ok and not c.duplicate_of for c in p2) == n_slots
        assert len(p2) == n_planned and p2[-1].ok and not p2[-1].duplicate_of
        for a, b in zip(p2, plans):
            assert (a.homotopy_id, a.ok, a.duplicate_of) == (b.homotopy_id, b.ok, b.duplicate_of)
            np.testing.assert_array_equal(a.bspline.ctrl, b.bspline.ctrl)


def test_visibility_kernel_equals_the_numpy_sampling():
    """TopoPlanner.visible (one launch, a thread a segment, kept buffers) decides as the numpy sampling
    of visible_reference on random segments of a forest map, short and long, blocked and
    free, at the roadmap's and the VD clearance; and broadcasts a single start point."""
    _, m, start, goal = case("forest", 1, 0)
    tp = TopoPlanner(m, TopoParams.from_config(PlannerConfig()))
    rng = np.random.default_rng(9)
    lo, hi = m.origin, m.origin + np.array(m.grid.shape) * m.res
    a = rng.uniform(lo, hi, (3000, 3))
    b = a + rng.normal(0, 1, (3000, 3)) * rng.choice([0.05, 1.0, 8.0], (3000, 1))
    seen = set()
    for th in (None, tp.p.vd_clearance):
        got, want = tp.visible(a, b, th), tp.visible_reference(a, b, th)
        np.testing.assert_array_equal(got, want)
        seen |= set(want.tolist())
    np.testing.assert_array_equal(tp.visible(start, b[:50]), tp.visible_reference(start, b[:50]))
    assert seen == {True, False} and tp.visible(a[:0], b[:0]).shape == (0,)
    # The buffers are kept between calls: batches that shrink and grow past them agree too.
    for n in (7, 3, 700, 1, 5000, 64):
        i = rng.integers(0, 3000, n)
        np.testing.assert_array_equal(tp.visible(a[i], b[i]), tp.visible_reference(a[i], b[i]))


def test_visibility_kernel_finds_a_block_at_any_sample_of_its_strided_sweep():
    """The kernel visits a segment's samples every LOS_STRIDE-th first, then the ones
    between: segments whose only unsafe samples are their last few (ending just inside the
    unsafe ball round one occupied voxel), of every sample count from 1 to 60, so the
    blocked samples fall at every position of the sweep, decide as the numpy sampling."""
    from rapid_app.planning.esdf_map import EsdfMap
    from rapid_kernels.esdf import esdf_reference
    from rapid_kernels.types import GridSpec

    res = 0.2
    grid = GridSpec((0.0, 0.0, 0.0), res, (60, 60, 30))            # 12 x 12 x 6 m
    occ = np.zeros(grid.shape, np.uint8)
    occ[30, 30, 15] = 1
    m = EsdfMap(esdf_reference(occ, res), grid)
    tp = TopoPlanner(m, TopoParams(clearance=0.5))
    centre = grid.centres()[30, 30, 15]
    rng = np.random.default_rng(4)
    u = rng.normal(size=(2000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    b = centre + u * rng.uniform(0.3, 0.9, (2000, 1))                # near the unsafe ball's surface
    n = rng.integers(1, 61, 2000)                                     # samples per segment
    w = rng.normal(size=(2000, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w = np.where((w * u).sum(1, keepdims=True) < 0, -w, w)             # a starts on b's side, outside
    a = b + w * ((n - 1) * tp.step - 1e-9)[:, None]
    got, want = tp.visible(a, b), tp.visible_reference(a, b)
    np.testing.assert_array_equal(got, want)
    assert want.any() and not want.all()


def test_retries_grow_the_box_and_keep_the_roadmap():
    """A wall across the map whose only gap lies outside the first sampling box (lateral
    6 m): the first attempt finds no roadmap path, a retry (box and samples x2) does, and
    every retry adds to the roadmap built so far (the earlier guards stay, in order)."""
    from rapid_app.planning.esdf_map import EsdfMap
    from rapid_kernels.esdf import esdf_reference
    from rapid_kernels.types import GridSpec

    res = 0.4
    grid = GridSpec((0.0, 0.0, 0.0), res, (75, 100, 10))        # 30 x 40 x 4 m
    c = grid.centres()
    wall = (np.abs(c[..., 0] - 15.0) < 0.6) & ~(np.abs(c[..., 1] - 33.0) < 2.0)   # gap 13 m off the line
    m = EsdfMap(esdf_reference(wall.astype(np.uint8), res), grid)
    start, goal = np.array([5.0, 20.0, 2.0]), np.array([25.0, 20.0, 2.0])
    p = TopoParams(clearance=0.5, max_samples=300, inflate=(3.0, 6.0, 1.0), retries=2)
    tp = TopoPlanner(m, p)
    g1, c1, _ = tp.build_roadmap(start, goal, np.random.default_rng(0))
    assert tp.raw_paths(g1, c1, start, goal) == []            # the gap is outside the first box
    g2, c2, _ = tp.build_roadmap(start, goal, np.random.default_rng(1), inflate=(6.0, 12.0, 2.0), samples=600,
                                 roadmap=tp._last_roadmap)
    np.testing.assert_array_equal(g2[:len(g1)], g1)
    assert len(c2) >= len(c1)
    r = TopoPlanner(m, p).search(start, goal, rng=np.random.default_rng(0))
    assert r.ok, r.reason
    for cl in r.classes:
        assert (cl.path[:, 1] > 30.0).any()                    # through the far gap
        assert m.is_safe(_fine(cl.path), 0.5 - math.sqrt(3) * res / 4).all()


def test_grid_path_gives_a_class_where_the_roadmap_finds_none():
    """The same wall, gap far off the line, with a sampling box that never reaches the gap
    and no retries: the roadmap has no start-goal path, so the class comes from the
    6-connected grid path (through the gap, collision-free at the clearance against the
    map at fine sampling). A goal sealed off by a box of walls has no path at all: no
    class, and the reason says so."""
    from rapid_app.planning.esdf_map import EsdfMap
    from rapid_kernels.esdf import esdf_reference
    from rapid_kernels.types import GridSpec

    res = 0.4
    grid = GridSpec((0.0, 0.0, 0.0), res, (75, 100, 10))        # 30 x 40 x 4 m
    c = grid.centres()
    wall = (np.abs(c[..., 0] - 15.0) < 0.6) & ~(np.abs(c[..., 1] - 33.0) < 2.0)
    m = EsdfMap(esdf_reference(wall.astype(np.uint8), res), grid)
    start, goal = np.array([5.0, 20.0, 2.0]), np.array([25.0, 20.0, 2.0])
    p = TopoParams(clearance=0.5, max_samples=100, inflate=(1.0, 2.0, 0.5), retries=0)
    tp = TopoPlanner(m, p)
    r = tp.search(start, goal, rng=np.random.default_rng(0))
    assert r.ok and r.grid_fallback and len(r.classes) == 1, r.reason
    path = r.classes[0].path
    np.testing.assert_allclose(path[[0, -1]], [start, goal])
    assert (path[:, 1] > 30.0).any()                           # through the far gap
    assert m.is_safe(_fine(path), 0.5 - math.sqrt(3) * res / 4).all()
    raw = tp.grid_path(start, goal)
    assert m.is_safe(_fine(raw), 0.5).all()                    # the unshortened cell path too
    # a roadmap that finds the path takes no grid fallback
    wide = TopoPlanner(m, TopoParams(clearance=0.5, max_samples=300, inflate=(3.0, 6.0, 1.0), retries=2))
    assert not wide.search(start, goal, rng=np.random.default_rng(0)).grid_fallback
    # a goal inside a closed box of walls: no path
    box = wall | ((np.abs(c[..., 0] - 25.0) < 3.0) & (np.abs(c[..., 1] - 20.0) < 3.0) &
                  ~((np.abs(c[..., 0] - 25.0) < 2.0) & (np.abs(c[..., 1] - 20.0) < 2.0)))
    sealed = TopoPlanner(EsdfMap(esdf_reference(box.astype(np.uint8), res), grid), p)
    r = sealed.search(start, goal, rng=np.random.default_rng(0))
    assert not r.ok and not r.grid_fallback and "no path" in r.reason, r.reason


def test_depth_first_paths_skip_only_branches_that_cannot_reach_the_goal():
    """raw_paths' hops-to-goal bound returns the same paths in the same order as the plain
    enumeration, on random roadmaps: connected, disconnected (no start-goal route: it
    returns at once instead of walking every simple path) and depth-limited; the search
    as a kernel thread returns the Python loop's paths in its order."""
    _, m, _, _ = case("forest", 1, 0)
    rng = np.random.default_rng(4)
    kinds = set()
    for trial in range(40):
        G = int(rng.integers(3, 16))
        guards = rng.uniform(0, 20, (G, 3))
        conns = []
        for _ in range(int(rng.integers(0, 2 * G))):
            g1, g2 = rng.choice(G, 2, replace=False)
            if trial % 4 == 0 and 1 in (g1, g2):  # some roadmaps never reach the goal
                continue
            conns.append([rng.uniform(0, 20, 3), int(min(g1, g2)), int(max(g1, g2))])
        tp = TopoPlanner(m, TopoParams(max_raw_paths=int(rng.choice([5, 50, 300])),
                                       max_path_nodes=int(rng.choice([4, 8, 12]))))
        want = tp.raw_paths(guards, conns, guards[0], guards[1], bound=False, method="python")
        for bound in (True, False):
            for method in ("kernel", "python"):  # the kernel's search is the Python loop's
                got = tp.raw_paths(guards, conns, guards[0], guards[1], bound=bound, method=method)
                assert len(got) == len(want), (trial, bound, method)
                for a, b in zip(got, want):
                    np.testing.assert_array_equal(a, b)
        kinds.add(min(len(want), 2))
    assert kinds == {0, 1, 2}


def test_depth_first_step_budget_keeps_a_prefix_and_bounds_the_work():
    """With max_dfs_steps the search stops after that many steps: its paths are the first
    ones of the unbudgeted search, in order, the kernel's the same as the Python loop's;
    on a dense graph whose only short route is hidden behind long detours (the industrial
    query that took 26 s) the kernel takes exactly the budget's steps."""
    from rapid_kernels.graph_paths import simple_paths

    _, m, _, _ = case("forest", 1, 0)
    rng = np.random.default_rng(11)
    truncated = 0
    for trial in range(30):
        G = int(rng.integers(6, 14))
        guards = rng.uniform(0, 20, (G, 3))
        conns = [[rng.uniform(0, 20, 3), int(a), int(b)] for a, b in
                 (sorted(rng.choice(G, 2, replace=False)) for _ in range(3 * G))]
        full = TopoPlanner(m, TopoParams(max_raw_paths=300, max_path_nodes=12))
        want = full.raw_paths(guards, conns, guards[0], guards[1], method="python")
        budget = int(rng.integers(5, 400))
        tp = TopoPlanner(m, TopoParams(max_raw_paths=300, max_path_nodes=12, max_dfs_steps=budget))
        got = {meth: tp.raw_paths(guards, conns, guards[0], guards[1], method=meth) for meth in ("kernel", "python")}
        assert len(got["kernel"]) == len(got["python"]) <= len(want), trial
        for a, b, c in zip(got["kernel"], got["python"], want):
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(a, c)
        truncated += len(got["python"]) < len(want)
        # the planner says when the budget cut the search short (both methods)
        assert tp._dfs_budget_hit == (len(got["python"]) < len(want)), trial
    assert truncated >= 5
    # Dense: a clique of 60 nodes (1-based ids 2..61) that reaches the goal only through
    # node 62, itself reached only from the clique's last node: every ordering walks the
    # clique's simple paths first.
    n = 64
    order = [[] for _ in range(n)]
    clique = list(range(2, 62))
    order[0] = [2]
    for v in clique:
        order[v] = [u for u in clique if u != v] + ([62] if v == 61 else [])
    order[62] = [1]
    hops = np.zeros(n, np.int32)
    st = {}
    paths = simple_paths(order, hops, 40, 300, 100_000, stats=st)
    assert st["steps"] == 100_000
    assert all(p[0] == 0 and p[-1] == 1 and len(set(p)) == len(p) for p in paths)


def test_vd_kernel_equals_the_numpy_test():
    """TopoPlanner.equivalent / first_equivalent (one launch, a thread a pair, buffers kept)
    decide as equivalent_reference (numpy resampling + line of sight) on pairs of class
    paths and random detours of them in a forest map, equivalent and not, including a
    zero-length path; first_equivalent returns the first equivalent index."""
    _, m, start, goal = case("forest", 1, 0)
    tp = TopoPlanner(m, TopoParams.from_config(CFG, family="forest"))
    r = tp.search(start, goal, rng=np.random.default_rng(1))
    assert len(r.classes) >= 2
    rng = np.random.default_rng(5)
    paths = [c.path for c in r.classes]
    for c in r.classes:
        for _ in range(6):
            mid = c.path[len(c.path) // 2] + rng.normal(0, rng.choice([0.1, 1.0, 3.0]), 3)
            paths.append(np.vstack([c.path[:len(c.path) // 2], mid[None], c.path[len(c.path) // 2:]]))
    paths.append(np.stack([start, start]))
    seen = set()
    for i, p in enumerate(paths):
        want = [tp.equivalent_reference(p, q) for q in paths]
        got = [tp.equivalent(p, q) for q in paths]
        assert got == want, i
        first = tp.first_equivalent(p, paths[:i] + paths[i + 1:])
        rest = want[:i] + want[i + 1:]
        assert first == (rest.index(True) if True in rest else -1)
        seen |= set(rest)
    assert seen == {True, False}


@pytest.mark.parametrize("family", ["forest", "office"])
def test_batched_roadmap_equals_a_launch_a_sample(family):
    """build_roadmap's batched lines of sight (one launch up front, one a new guard) give
    the same guards and connectors as a launch a sample, also when a retry adds samples
    to the roadmap so far."""
    sc, m, start, goal = case(family, 1, 0)
    tp = TopoPlanner(m, TopoParams.from_config(CFG, family=family))
    out = {}
    for batched in (True, False):
        g1, c1, n1 = tp.build_roadmap(start, goal, np.random.default_rng(5), batched=batched, method="python")
        g2, c2, n2 = tp.build_roadmap(start, goal, np.random.default_rng(6), samples=400, roadmap=tp._last_roadmap,
                                      batched=batched, method="python")
        out[batched] = (g1, [(q.copy(), a, b) for q, a, b in c1], g2, c2, n1, n2)
    (g1, c1, g2, c2, n1, n2), (h1, d1, h2, d2, k1, k2) = out[True], out[False]
    assert (n1, n2) == (k1, k2) and len(g1) > 2 and len(c2) >= len(c1) > 0
    np.testing.assert_array_equal(g1, h1)
    np.testing.assert_array_equal(g2, h2)
    for c, d in ((c1, d1), (c2, d2)):
        assert [(a, b) for _, a, b in c] == [(a, b) for _, a, b in d]
        np.testing.assert_array_equal(np.array([q for q, _, _ in c]), np.array([q for q, _, _ in d]))
    # and the depth-first search as a kernel thread walks this roadmap as the Python loop
    got, want = (tp.raw_paths(g2, c2, start, goal, method=mt) for mt in ("kernel", "python"))
    assert len(got) == len(want)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("family,seed", [("forest", 1), ("office", 1), ("maze", 2), ("warehouse", 1)])
def test_roadmap_kernel_equals_the_python_loop(family, seed):
    """build_roadmap's sample loop as one kernel thread gives the Python loop's guards and
    connectors (positions bit for bit, guard pairs, order), also when a retry adds
    samples to the roadmap so far."""
    sc, m, start, goal = case(family, seed, 0)
    prm = TopoParams.from_config(CFG, family=family)
    tp = TopoPlanner(m, prm)
    out = {}
    for method in ("kernel", "python"):
        g1, c1, n1 = tp.build_roadmap(start, goal, np.random.default_rng(5), method=method)
        c1 = [(q.copy(), a, b) for q, a, b in c1]
        g2, c2, n2 = tp.build_roadmap(start, goal, np.random.default_rng(6), samples=400, roadmap=tp._last_roadmap,
                                      method=method)
        out[method] = (g1, c1, g2, c2, n1, n2)
    (g1, c1, g2, c2, n1, n2), (h1, d1, h2, d2, k1, k2) = out["kernel"], out["python"]
    assert (n1, n2) == (k1, k2) and len(g2) > 2 and len(c2) > 0
    np.testing.assert_array_equal(g1, h1)
    np.testing.assert_array_equal(g2, h2)
    for c, d in ((c1, d1), (c2, d2)):
        assert [(a, b) for _, a, b in c] == [(a, b) for _, a, b in d]
        np.testing.assert_array_equal(np.array([q for q, _, _ in c]).reshape(-1, 3),
                                      np.array([q for q, _, _ in d]).reshape(-1, 3))
    with pytest.raises(ValueError, match="cannot be continued"):
        tp.build_roadmap(start, goal, np.random.default_rng(6), roadmap=tp._last_roadmap, method="kernel")
    with pytest.raises(ValueError, match="method"):
        tp.build_roadmap(start, goal, np.random.default_rng(6), method="gpu")


def test_retracted_samples_find_a_door_uniform_ones_miss():
    """Two rooms, one 2.2 m door off the start-goal line (an office's): with 300 samples and
    no retry, uniform samples find the door in 1 of 8 queries, samples moved three 0.25 m
    steps up the ESDF gradient (towards the door's centre line) in 5 (the grid path gives
    the rest their class); every class found goes through the door and keeps the clearance. The indoor families get the retraction
    by default, the open ones not."""
    from rapid_app.planning.topo import RETRACT_STEPS
    from rapid_kernels.esdf import esdf_reference
    from rapid_kernels.types import GridSpec
    from rapid_app.planning.esdf_map import EsdfMap

    res = 0.2
    grid = GridSpec((0.0, 0.0, 0.0), res, (150, 100, 20))                     # 30 x 20 x 4 m
    c = grid.centres()
    wall = (np.abs(c[..., 0] - 15.0) < 0.2) & ~((c[..., 1] > 13.0) & (c[..., 1] < 15.2))
    m = EsdfMap(esdf_reference(wall.astype(np.uint8), res), grid)
    start, goal = np.array([5.0, 8.0, 2.0]), np.array([25.0, 8.0, 2.0])
    found = {}
    for steps in (0, 3):
        found[steps] = 0
        for seed in range(8):
            p = TopoParams(clearance=0.5, max_samples=300, inflate=(3.0, 6.0, 1.0), retries=0, retract_steps=steps)
            r = TopoPlanner(m, p).search(start, goal, rng=np.random.default_rng(seed))
            found[steps] += bool(r.classes) and not r.grid_fallback  # the roadmap's own finds
            assert r.classes  # the grid path stands in for the others
            for cl in r.classes:
                f = _fine(cl.path)
                near = f[np.abs(f[:, 0] - 15.0) < 0.3]
                assert ((near[:, 1] > 13.0) & (near[:, 1] < 15.2)).all()        # through the door
                assert m.is_safe(f, 0.5 - math.sqrt(3) * res / 4).all()
    assert found[3] >= 4 and found[3] > found[0], found
    assert TopoParams.from_config(CFG, family="office").retract_steps == RETRACT_STEPS["office"] > 0
    assert TopoParams.from_config(CFG, family="forest").retract_steps == 0
    import dataclasses

    assert TopoParams.from_config(dataclasses.replace(CFG, topo_retract_steps=0), family="office").retract_steps == 0


@pytest.mark.parametrize("faces", [True, False])
def test_bfs_steps_stop_keeps_every_nearer_count(faces):
    """bfs_steps with a stop cell against the full search (and scipy's taxicab / chessboard
    reference on an open grid): every cell nearer than the stop cell has its full count."""
    from scipy import ndimage

    from rapid_kernels.kino_expand import bfs_steps

    rng = np.random.default_rng(4)
    free = rng.random((30, 24, 12)) > 0.25
    free[5, 5, 5] = free[25, 18, 9] = True
    full = bfs_steps(free, (5, 5, 5), faces=faces)
    stopped = bfs_steps(free, (5, 5, 5), faces=faces, stop=(25, 18, 9))
    s = full[25, 18, 9]
    assert s > 0 and stopped[25, 18, 9] == s
    near = (full >= 0) & (full < s)
    np.testing.assert_array_equal(stopped[near], full[near])
    assert (stopped >= 0).sum() < (full >= 0).sum()
    open_ = np.ones((15, 15, 15), bool)
    seed = np.ones_like(open_)
    seed[7, 7, 7] = False
    metric = "taxicab" if faces else "chessboard"
    ref = ndimage.distance_transform_cdt(seed, metric=metric)
    np.testing.assert_array_equal(bfs_steps(open_, (7, 7, 7), faces=faces), ref)


def test_grid_astar_path_is_a_shortest_path_of_free_cells():
    """rapid_kernels.grid_path.shortest_cell_path (A*, Manhattan heuristic, 0-2 deque) on
    random grids below and above the percolation density and on a comb of walls that
    sends the path away from the target: connected exactly where the full breadth-first
    count says, its length that count, every step to a face neighbour, every cell free;
    a full deque falls back to the BFS path, of the same length."""
    from rapid_kernels.grid_path import bfs_cell_path, shortest_cell_path
    from rapid_kernels.kino_expand import bfs_steps

    rng = np.random.default_rng(11)
    grids = [rng.random((26, 21, 9)) > p for p in (0.2, 0.35, 0.45, 0.6)]
    comb = np.ones((40, 30, 3), bool)
    for x in range(4, 36, 6):                      # walls across y, gaps alternating far ends
        comb[x, :, :] = False
        comb[x, 1 if (x // 6) % 2 else 28, :] = True
    grids.append(comb)
    reached = {True: 0, False: 0}
    for free in grids:
        cells = np.argwhere(free)
        for _ in range(12):
            s, t = (tuple(int(v) for v in cells[rng.integers(len(cells))]) for _ in range(2))
            want = bfs_steps(free, t, faces=True)[s]
            path = shortest_cell_path(free, s, t)
            reached[want >= 0] += 1
            if want < 0:
                assert path is None
                continue
            assert len(path) == want + 1
            np.testing.assert_array_equal(path[[0, -1]], [s, t])
            assert (np.abs(np.diff(path, axis=0)).sum(axis=1) == 1).all()
            assert free[tuple(path.T)].all()
    assert reached[True] > 20 and reached[False] > 3
    # the comb's path winds through every gap: far longer than the straight distance
    s, t = (1, 15, 1), (38, 15, 1)
    path = shortest_cell_path(comb, s, t)
    assert len(path) - 1 > 2 * 37
    assert len(shortest_cell_path(comb, s, t, capacity=1)) == len(path) == len(bfs_cell_path(comb, s, t))
    # endpoints: the same cell, a blocked one; a Warp array is used in place
    np.testing.assert_array_equal(shortest_cell_path(comb, s, s), [s])
    assert shortest_cell_path(comb, (4, 15, 1), t) is None and bfs_cell_path(comb, (4, 15, 1), t) is None
    import warp as wp

    np.testing.assert_array_equal(shortest_cell_path(wp.array(comb.astype(np.uint8), dtype=wp.uint8, device="cpu"), s, t),
                                  path)
