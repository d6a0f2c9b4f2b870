"""SGM census vs ad_census on a GPU, stage by stage with flushed prints (the twentieth
session's `bench sgm ... :ad_census` printed nothing within 80 s / 130 s on an H200):
construction, first call (compiles), then the median of 10 device-resident calls, on N
random VGA pairs with a known shift.
Usage: python .ci/gpu_sgm_ad.py cuda:0 [N]"""
import sys
import time

import numpy as np
import warp as wp

from rapid_kernels.sgm import Sgm, SgmParams

wp.config.quiet = True
dev = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
n = int(sys.argv[2]) if len(sys.argv) > 2 else 64
h, w = 480, 640
rng = np.random.default_rng(0)
left = rng.uniform(0, 255, (n, h, w)).astype(np.float32)
right = np.roll(left, -7, axis=2)
lw, rw = wp.array(left, dtype=float, device=dev), wp.array(right, dtype=float, device=dev)
for cost in ("census", "ad_census"):
    t = time.perf_counter()
    s = Sgm(n, h, w, params=SgmParams(cost=cost), device=dev)
    print(f"{cost}: construct {time.perf_counter() - t:.2f} s (layout {s.layout})", flush=True)
    t = time.perf_counter()
    d = s.disparity_device(lw, rw)
    wp.synchronize_device(dev)
    print(f"{cost}: first call {time.perf_counter() - t:.2f} s", flush=True)
    ts = []
    for _ in range(10):
        t = time.perf_counter()
        d = s.disparity_device(lw, rw)
        wp.synchronize_device(dev)
        ts.append(time.perf_counter() - t)
    good = np.mean(np.abs(d.numpy()[:, 20:-20, 80:-20] - 7.0) <= 1.0)
    print(f"{cost}: median {np.median(ts) * 1e3:.2f} ms a batch of {n}, {np.median(ts) * 1e3 / n:.3f} ms a pair; "
          f"{good:.3f} of interior pixels within 1 px of the shift", flush=True)
    del s
