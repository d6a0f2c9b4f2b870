"""Local replan A/B on a GPU: the L-BFGS a thread a drone against a block a drone, and the
preconditioned default (planner.local_opt_iterations / local_opt_precondition) against plain
L-BFGS at 200 iterations ("plain").
Usage: python .ci/gpu_local.py cuda:0 [B ...] [block|thread] [plain]   (the bench's forest fleet; the whole
replan step as a CUDA graph, median of 10 after a warm-up; status counts and mean final cost)."""
import sys
import time

import numpy as np
import warp as wp

from rapid_app.bench.planner_cases import _LOCAL_SHAPE, _RES, _forest_fleet
from rapid_app.config import PlannerConfig
from rapid_app.planning.local import LocalReplanner

dev = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
sizes = [int(a) for a in sys.argv[2:] if a.isdigit()] or [16, 1024, 4096]
methods = [a for a in sys.argv[2:] if a in ("block", "thread")] or ["block", "thread"]
configs = [("default", PlannerConfig())]
if "plain" in sys.argv[2:]:
    configs.append(("plain-200", PlannerConfig(local_opt_iterations=200, local_opt_precondition=0.0)))
wp.config.quiet = True
for B in sizes:
    esdf, origins, pos, vel, refs = _forest_fleet(B, dev)
    for method, (cname, cfg) in [(m, c) for m in methods for c in configs]:
        rp = LocalReplanner(B, map_shape=_LOCAL_SHAPE, resolution=_RES, global_fallback=False, opt_method=method,
                            cfg=cfg, device=dev)
        rp.set_reference(refs)
        rp.set_lambda_obs(np.random.default_rng(1).uniform(0.5, 2.0, B))
        args = (np.ones(B, bool), pos, vel, np.zeros((B, 3)), np.zeros(B), esdf, origins)
        r = rp.replan(*args)
        rp.replan(*args, use_graph=True)
        ts = []
        for _ in range(10):
            t = time.perf_counter()
            rp._run_step(esdf, True)
            wp.synchronize_device(dev)
            ts.append(time.perf_counter() - t)
        lbfgs = []
        act = wp.ones(B, dtype=wp.int32, device=dev)
        for _ in range(3):  # the optimiser alone on the first attempt's inputs
            t = time.perf_counter()
            rp.opt.launch(esdf, rp.origins, rp.guess, rp.par, rp.target, rp.target_v, act)
            wp.synchronize_device(dev)
            lbfgs.append(time.perf_counter() - t)
        print(f"local-replan B={B} {method} {cname} (iters {rp.params.iterations}, mu {rp.params.precond}): step {np.median(ts) * 1e3:.2f} ms, one L-BFGS launch "
              f"{np.median(lbfgs) * 1e3:.2f} ms, mean iters {rp.opt.iters_out.numpy().mean():.0f}, {r.counts()}",
              flush=True)
