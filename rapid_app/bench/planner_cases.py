"""Planner benchmarks (issue 5): ``rapid-app bench planner``.

* ``local-replan``: the batched local replan step (LocalReplanner.step: guess, L-BFGS,
  gate, Algorithm 8 retries, E-stop, final gate) for B drones on B local maps of
  100 x 100 x 30 at 0.2 m (truncated ESDF, 2 m) in a pillar forest, each drone flying
  at 5 m/s along a straight global reference. On CUDA the step is replayed as a CUDA
  graph. The CPU A* fallback is off (it is per drone and on the host by design); the
  work column gives the status counts of one replan.
* ``gate``: the feasibility gate on B candidate local plans (18 control points,
  151 samples each) on preallocated outputs; peer: the numpy reference (small sizes).
* ``global-plan``: one global plan on a forest scene (kinodynamic A* + B-spline refine
  with its gate and retries), host, start/goal 30-40 m apart.
"""

from __future__ import annotations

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

    B = int(size)
    esdf, origins, pos, vel, refs = _forest_fleet(B, device)
    rp = LocalReplanner(B, map_shape=_LOCAL_SHAPE, resolution=_RES, global_fallback=False, device=device)
    rp.set_reference(refs)
    rp.set_lambda_obs(np.random.default_rng(1).uniform(0.5, 2.0, B))
    r = rp.replan(np.ones(B, bool), pos, vel, np.zeros((B, 3)), np.zeros(B), esdf, origins)
    counts = ", ".join(f"{k} {v}" for k, v in r.counts().items())
    graph = wp.get_device(device).is_cuda
    if graph:
        rp.replan(np.ones(B, bool), pos, vel, np.zeros((B, 3)), np.zeros(B), esdf, origins, use_graph=True)
    p = rp.params
    work = (f"{B} drones x {rp.n} ctrl pts, {p.iterations} L-BFGS iters (m={p.memory}) x up to "
            f"{rp.attempts + 1} attempts, {'CUDA graph' if graph else 'launches'}; {counts}")
    return Case(size=size, work=work, run=lambda: rp._run_step(esdf, graph), items=B, unit="drones")


register(Benchmark(
    name="local-replan",
    description="batched local replan (L-BFGS on local ESDFs + gate + Algorithm 8 retries + E-stop), whole fleet",
    sizes=["16", "1024", "4096"],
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
    from ..config import PlannerConfig, ScenesConfig
    from ..planning.bspline_opt import refine
    from ..planning.esdf_map import EsdfMap
    from ..planning.kinodynamic import KinodynamicAstar, KinoParams
    from ..scenes import generate_scene
    from ..scenes.startgoal import sample_start_goal

    family, seed = size.split(":")
    scene = generate_scene(family, int(seed))
    emap = EsdfMap.from_scene(scene, 0.2, device=device)
    scfg = ScenesConfig()
    scfg.start_goal_distance = [30.0, 40.0]
    start, goal = sample_start_goal(scene, np.random.default_rng(0), scfg)
    cfg = PlannerConfig()

    def run():
        kino = KinodynamicAstar(emap, KinoParams.from_config(cfg)).search(start, goal)
        return refine(kino, emap, cfg, device=device)

    r = run()
    return Case(size=size, work=f"{family} {emap.grid.shape} ESDF, |goal - start| = "
                f"{np.linalg.norm(goal - start):.1f} m, kino A* + refine (host search), ok={r.ok}", run=run)


register(Benchmark(
    name="global-plan",
    description="one global plan: kinodynamic A* + B-spline refinement with gate and retries",
    sizes=["forest:7"],
    peer_name=None,
    prepare=_global_case,
))
