"""SGM layout A/B on a GPU: per-pair median time and a per-kernel split.
Usage: python .ci/gpu_sgm.py cuda:0 [KIND ... | chunks | ab]   (prints one line per config, then
the splits; ``chunks``: the CUDA default at three volume budgets; ``ab``: this tree against the
copy of an earlier rapid_kernels under abold/ (``old-*`` kinds), at 64 and 512 pairs)."""
import sys
import time
from collections import defaultdict

import numpy as np
import warp as wp

from rapid_app.device import keep_memory_pool
from rapid_kernels import sgm as S

dev = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
keep_memory_pool(dev)
wp.config.quiet = True
wp.init()
try:
    from abold.rapid_kernels import sgm as O  # an earlier tree's kernels, for A/B runs
except ImportError:
    O = None
H, W = 480, 640
rng = np.random.default_rng(0)


def pairs(n):
    # the same 8 pairs tiled, so that every config's first pairs match (equality check)
    g = np.random.default_rng(0)
    base = g.uniform(0, 255, (8, H, W)).astype(np.float32)
    right = np.roll(base, -5, axis=2) + g.normal(0, 4, base.shape).astype(np.float32)
    reps = (n + 7) // 8
    L, R = np.concatenate([base] * reps)[:n], np.concatenate([right] * reps)[:n]
    return wp.array(L, device=dev), wp.array(R, device=dev)


def make(kind, n, mb):
    mod = S
    if kind.startswith("old-"):
        mod, kind = O, kind[4:]
    layout, _, otf = kind.partition("-")
    return mod.Sgm(n, H, W, device=dev, layout=layout, max_bytes=mb, cost_volume=otf != "otf")


configs = [("planar-otf", 64, None), ("planar", 64, None), ("pixel", 64, None), ("planar-otf", 512, None),
           ("planar", 512, None)]
if sys.argv[2:] == ["chunks"]:  # the CUDA default at chunks of 13, ~34 and all pairs (the volume budget)
    configs = [("planar-otf", 64, mb) for mb in (3 << 30, 8 << 30, None)]
elif sys.argv[2:] == ["ab"]:
    configs = [("old-planar-otf", 64, None), ("planar-otf", 64, None), ("planar-otf", 64, 8 << 30),
               ("old-planar-otf", 512, None), ("planar-otf", 512, None)]
elif sys.argv[2:] == ["ab64"]:  # the short A/B
    configs = [("old-planar-otf", 64, None), ("planar-otf", 64, None)]
elif len(sys.argv) > 2:
    configs = [c for c in configs if c[0] in sys.argv[2:]]
results = {}
for kind, n, mb in configs:
    if kind.startswith("old-") and O is None:
        continue
    try:
        s = make(kind, n, mb)
        Lw, Rw = pairs(n)
        s.disparity_device(Lw, Rw)
        wp.synchronize_device(dev)
        ts = []
        for _ in range(5):
            t = time.perf_counter()
            s.disparity_device(Lw, Rw)
            wp.synchronize_device(dev)
            ts.append(time.perf_counter() - t)
        med = float(np.median(ts))
        results[(kind, n, mb)] = s.disparity_device(Lw, Rw).numpy()
        print(f"{kind:7s} n={n:4d} chunk={s.chunk:4d} max_bytes={(mb or 0) >> 30} GiB: {med * 1e3:8.2f} ms batch, "
              f"{med / n * 1e3:.3f} ms/pair", flush=True)
        # split: synchronise after every launch
        acc = defaultdict(float)
        orig, orig_t = wp.launch, wp.launch_tiled

        def timed(f):
            def g(kernel, *a, **k):
                wp.synchronize_device(dev)
                t0 = time.perf_counter()
                f(kernel, *a, **k)
                wp.synchronize_device(dev)
                acc[kernel.key.split("_")[1] if kernel.key.startswith("sgm_") else kernel.key] += time.perf_counter() - t0
            return g
        wp.launch, wp.launch_tiled = timed(orig), timed(orig_t)
        try:
            s.disparity_device(Lw, Rw)
        finally:
            wp.launch, wp.launch_tiled = orig, orig_t
        print("   split ms/pair: " + ", ".join(f"{k} {v / n * 1e3:.3f}" for k, v in acc.items()), flush=True)
    except Exception as e:  # report and go on with the next config
        print(f"{kind} n={n}: FAILED {type(e).__name__}: {e}", flush=True)
keys = list(results)
for k in keys[1:]:
    a, b = results[keys[0]], results[k]
    m = min(len(a), len(b))
    print(f"{k[0]} n={k[1]} equal to {keys[0][0]} n={keys[0][1]}: {np.array_equal(a[:m], b[:m])}")
