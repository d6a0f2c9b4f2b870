"""The camera's side stream on and off (RAPID_SIDE_STREAM) on one generate bench case: wall
time of each fly (after a warm-up) and whether every step array of every episode is equal.
Usage: python .ci/gpu_pipeline_ab.py cuda:0 sgm:640x480:1024:4 [repeats]"""
import os
import sys
import time

import numpy as np
import warp as wp

import rapid_app.bench.generate_cases  # noqa: F401
from rapid_app.bench import REGISTRY

wp.config.quiet = True
dev, size = sys.argv[1], sys.argv[2]
reps = int(sys.argv[3]) if len(sys.argv) > 3 else 2
case = REGISTRY["generate"].prepare(size, dev)
runs = {}
case.run()  # warm-up (kernels loaded, pools grown)
for mode in ["1", "0"] * reps:
    os.environ["RAPID_SIDE_STREAM"] = mode
    wp.synchronize_device(dev)
    t = time.perf_counter()
    eps = case.run()
    wp.synchronize_device(dev)
    dt = time.perf_counter() - t
    runs.setdefault(mode, []).append(dt)
    runs["eps" + mode] = eps
    print(f"side stream {'on ' if mode == '1' else 'off'}: {dt:.2f} s, {case.items / dt:.1f} drone-s/s", flush=True)
a, b = runs["eps1"], runs["eps0"]
bad = [(i, k) for i, (x, y) in enumerate(zip(a, b)) for k in x.steps
       if not np.array_equal(np.asarray(x.steps[k]), np.asarray(y.steps[k]), equal_nan=True)]
print(f"episodes {len(a)} / {len(b)}; step arrays differing: {len(bad)} {bad[:5]}")
print("median on", np.median(runs["1"]), "off", np.median(runs["0"]))
