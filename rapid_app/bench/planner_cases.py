"""Planner benchmarks (issue 5): ``rapid-app bench planner``.

* ``local-replan``: the batched local replan step (LocalReplanner.step: guess, L-BFGS,
  gate, Algorithm 8 retries, E-stop, final gate) for B drones on B local maps of
  100 x 100 x 30 at 0.2 m (truncated ESDF, 2 m) in a pillar forest, each drone flying
  at 5 m/s along a straight global reference. On CUDA the step is replayed as a CUDA
  graph. The CPU A* fallback is off (it is per drone and on the host by design); the
  work column gives the status counts of one replan.
* ``gate``: the feasibility gate on B candidate local plans (18 control points,
  151 samples each) on preallocated outputs; peer: the numpy reference (small sizes).
* ``global-plan FAMILY``: global planning as plan_map does it, one query (start-goal
  pair) per repeat on two scenes of the family; details: median and p95 per stage
  (topological query, kinodynamic search, B-spline optimisation) and success rates.
"""

from __future__ import annotations

import time

import numpy as np

from . import Benchmark, Case, register

_LOCAL_SHAPE = (100, 100, 30)
_RES = 0.2


def _forest_fleet(B: int, device: str, *, seed: int = 0, unique: int = 64, speed: float = 5.0):
    """(esdf flat wp.array (B * 300k,), origins (B, 3), pos, vel (B, 3), refs (B, 80, 3)):
    ``min(B, unique)`` distinct pillar-forest maps, tiled over the fleet (each drone its
    own copy in the flat array, as LocalMapFleet holds them)."""
    import warp as wp

    from rapid_kernels.esdf import ExactEsdf

    rng = np.random.default_rng(seed)
    M = min(B, unique)
    nx, ny, nz = _LOCAL_SHAPE
    ext = np.array(_LOCAL_SHAPE) * _RES
    X, Y = np.meshgrid((np.arange(nx) + 0.5) * _RES, (np.arange(ny) + 0.5) * _RES, indexing="ij")
    occ = np.zeros((M, nx, ny, nz), np.uint8)
    c = ext[:2] / 2
    for m in range(M):
        col = np.zeros((nx, ny), bool)
        for _ in range(rng.integers(25, 45)):
            p = rng.uniform(0, ext[:2])
            if np.linalg.norm(p - c) < 2.0:  # keep the drone's own spot free
                continue
            col |= (X - p[0]) ** 2 + (Y - p[1]) ** 2 <= rng.uniform(0.2, 0.6) ** 2
        occ[m][col] = 1
    small = ExactEsdf(_LOCAL_SHAPE, _RES, batch=M, device=device).compute(occ, truncation=2.0, far=2.0)
    small = small.reshape((small.size,))
    V = nx * ny * nz
    esdf = wp.empty(B * V, dtype=float, device=device)
    for b in range(B):
        wp.copy(esdf, small, dest_offset=b * V, src_offset=(b % M) * V, count=V)
    origins = rng.uniform(-50, 50, (B, 3)).round(1)
    origins[:, 2] = 0.0
    pos = origins + ext / 2
    yaw = rng.uniform(-np.pi, np.pi, B)
    vel = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(B)], 1) * speed
    k = np.arange(80) - 1.0
    refs = pos[:, None] + vel[:, None] * (k[None, :, None] * 0.1)
    return esdf, origins, pos, vel, refs


def _local_case(size: str, device: str) -> Case:
    import warp as wp

    from ..planning.local import LocalReplanner
    from . import bench_config

    B = int(size)
    esdf, origins, pos, vel, refs = _forest_fleet(B, device)
    rp = LocalReplanner(B, map_shape=_LOCAL_SHAPE, resolution=_RES, cfg=bench_config().planner, global_fallback=False,
                        device=device)
    rp.set_reference(refs)
    rp.set_lambda_obs(np.random.default_rng(1).uniform(0.5, 2.0, B))
    r = rp.replan(np.ones(B, bool), pos, vel, np.zeros((B, 3)), np.zeros(B), esdf, origins)
    counts = ", ".join(f"{k} {v}" for k, v in r.counts().items())
    graph = wp.get_device(device).is_cuda
    if graph:
        rp.replan(np.ones(B, bool), pos, vel, np.zeros((B, 3)), np.zeros(B), esdf, origins, use_graph=True)
    p = rp.params
    work = (f"{B} drones x {rp.n} ctrl pts, {p.iterations} L-BFGS iters (m={p.memory}, precond mu={p.precond:g}) x up to "
            f"{rp.attempts + 1} attempts, {'CUDA graph' if graph else 'launches'}; {counts}")
    return Case(size=size, work=work, run=lambda: rp._run_step(esdf, graph), items=B, unit="drones")


register(Benchmark(
    name="local-replan",
    description="batched local replan (L-BFGS on local ESDFs + gate + Algorithm 8 retries + E-stop), whole fleet",
    sizes=["1", "16", "64", "1024", "4096"],  # issue 5: N = 1, 64, 1024
    quick_sizes=["16"],
    heavy=["1024", "4096"],
    peer_name=None,
    prepare=_local_case,
))


def _gate_case(size: str, device: str) -> Case:
    import warp as wp

    from rapid_kernels.feasibility import EsdfGrids, Limits, check_bspline_reference
    from rapid_kernels.local_opt import GateBuffers

    B = int(size)
    esdf, origins, pos, vel, refs = _forest_fleet(B, device, unique=16)
    n = 18
    rng = np.random.default_rng(2)
    ctrl = refs[:, :n] + rng.normal(0, 0.01, (B, n, 3))
    gb = GateBuffers(B, n, Limits(), map_shape=_LOCAL_SHAPE, resolution=_RES, device=device)
    c = wp.array(ctrl.astype(np.float32), dtype=wp.vec3, device=device)
    o = wp.array(origins.astype(np.float32), dtype=wp.vec3, device=device)
    peer = None
    if B <= 1024:
        host = esdf.numpy().copy().reshape((B,) + _LOCAL_SHAPE)
        grids = EsdfGrids(host, origins, _RES)

        def peer():
            return check_bspline_reference(ctrl, 0.1, esdf=grids, map_index=np.arange(B))

    S = (n - 3) * gb.per_span + 1
    return Case(size=size, work=f"{B} candidates x {S} samples (v, a, jerk, thrust, body rate, clearance)",
                run=lambda: gb.launch(c, esdf, o, 0.1), peer=peer, items=B, unit="candidates")


register(Benchmark(
    name="gate",
    description="feasibility gate on candidate local plans (preallocated outputs) vs the numpy reference",
    # One local map per candidate, as in the replanner: 4096 maps of 100x100x30 are 1.2 G
    # floats, near Warp's int32 array limit (16384 maps would be 4.9 G, refused).
    sizes=["1024", "4096"],
    quick_sizes=["1024"],
    heavy=["4096"],
    peer_name="numpy reference",
    prepare=_gate_case,
))


def _global_case(size: str, device: str) -> Case:
    """Global planning as plan_map does it, on one scene family: each run() is the next
    query of a fixed stream (start-goal pairs at scenes.start_goal_distance on two scenes of
    the family):
    topological classes, then guided kinodynamic A* and the gated B-spline per class. The
    median over the repeats is the median per query; ``details`` gives median and p95 per
    stage and the success rates over every query run (warm-up included), and the query's
    time divided by its feasible classes ("per feasible trajectory": the spec's "<50 ms per
    trajectory" of the C++ planner, 2.3; queries with none are left out of it and counted
    by "queries with a feasible class")."""
    from . import bench_config
    from ..pipeline.loop import privileged_map
    from ..planning.esdf_map import EsdfMap
    from ..planning.topo import plan_classes
    from ..scenes import generate_scene
    from ..scenes.startgoal import sample_start_goal

    family = size
    cfg = bench_config()
    maps = []
    for seed in (1, 2):
        scene = generate_scene(family, seed, cfg.scenes)
        maps.append((scene, EsdfMap.from_global_map(privileged_map(scene, cfg, "cpu"))))
    rec = {"query": [], "topo": [], "kino": [], "refine": [], "classes": [], "kino_ok": [], "refine_ok": [],
           "query_ok": [], "per_traj": [], "distinct": [], "per_distinct": []}
    k = [0]

    def run():
        i = k[0]
        k[0] += 1
        scene, emap = maps[i % 2]
        rng = np.random.default_rng([7, i])
        start, goal = sample_start_goal(scene, rng, cfg.scenes)
        t0 = time.perf_counter()
        res, classes = plan_classes(emap, start, goal, cfg.planner, rng=rng, family=family, device="cpu")
        rec["query"].append(time.perf_counter() - t0)
        rec["topo"].append(res.time_s)
        rec["classes"].append(len(classes))
        rec["query_ok"].append(any(c.ok for c in classes))
        n_ok = sum(c.ok for c in classes)
        if n_ok:
            rec["per_traj"].append(rec["query"][-1] / n_ok)
        # feasible and not the class of another's trajectory (topo.mark_duplicates): what generate flies
        n_distinct = sum(c.ok and not c.duplicate_of for c in classes)
        rec["distinct"].append(n_distinct)
        if n_distinct:
            rec["per_distinct"].append(rec["query"][-1] / n_distinct)
        for c in classes:  # the kept search and refinement of each class
            rec["kino"].append(c.kino.time_s)
            rec["kino_ok"].append(c.kino.ok)
            if c.bspline is not None:
                rec["refine"].append(c.bspline.time_s)
                rec["refine_ok"].append(c.ok)
        return classes

    def details():
        def stat(name):
            v = np.asarray(rec[name], float)
            return {"n": int(v.size), "median_ms": float(np.median(v) * 1e3) if v.size else None,
                    "p95_ms": float(np.percentile(v, 95) * 1e3) if v.size else None}

        return {"queries": stat("query"), "per feasible trajectory": stat("per_traj"),
                "per distinct feasible trajectory": stat("per_distinct"),
                "topological query": stat("topo"), "kinodynamic search": stat("kino"),
                "B-spline optimisation": stat("refine"),
                "classes per query": float(np.mean(rec["classes"])) if rec["classes"] else 0.0,
                "distinct feasible classes per query": float(np.mean(rec["distinct"])) if rec["distinct"] else 0.0,
                "queries with a feasible class": float(np.mean(rec["query_ok"])) if rec["query_ok"] else 0.0,
                "kinodynamic success": float(np.mean(rec["kino_ok"])) if rec["kino_ok"] else None,
                "B-spline success": float(np.mean(rec["refine_ok"])) if rec["refine_ok"] else None}

    return Case(size=size, work=f"{family}: topo classes + guided kino A* + gated B-spline per class, "
                f"pairs {cfg.scenes.start_goal_distance[0]:g}-{cfg.scenes.start_goal_distance[1]:g} m, "
                f"two {maps[0][1].grid.shape} maps at 0.2 m, host", run=run, items=1, unit="queries",
                details=details)


register(Benchmark(
    name="global-plan",
    description="global planning per scene family: topological query + guided kinodynamic A* + gated B-spline "
                "per class, median and p95 per stage (host)",
    sizes=["office", "warehouse", "forest", "urban", "cave", "maze", "mine", "industrial", "ruins", "jungle"],
    quick_sizes=["warehouse"],
    heavy=["office", "forest", "urban", "cave", "maze", "mine", "industrial", "ruins", "jungle"],
    peer_name=None,
    prepare=_global_case,
))
