"""Per-kernel time split of one benchmark case: every Warp launch synchronised and timed.
Usage: python .ci/kernel_split.py DEVICE BENCH SIZE [BENCH SIZE ...]
Prints the case's plain median (3 runs), then the top kernels of one timed run and the
time outside kernels (Python, host copies)."""
import sys
import time
from collections import defaultdict

import numpy as np
import warp as wp

import rapid_app.bench.cases  # noqa: F401  (registers the benchmarks)
import rapid_app.bench.generate_cases  # noqa: F401
import rapid_app.bench.planner_cases  # noqa: F401
import rapid_app.bench.sim_cases  # noqa: F401
from rapid_app.bench import REGISTRY

wp.config.quiet = True
from rapid_app.device import keep_memory_pool  # noqa: E402
dev = sys.argv[1]
keep_memory_pool(dev)
args = sys.argv[2:]
for name, size in zip(args[::2], args[1::2]):
    case = REGISTRY[name].prepare(size, dev)
    case.run()
    wp.synchronize_device(dev)
    ts = []
    for _ in range(3):
        t = time.perf_counter()
        case.run()
        wp.synchronize_device(dev)
        ts.append(time.perf_counter() - t)
    acc, cnt = defaultdict(float), defaultdict(int)
    orig, orig_t = wp.launch, wp.launch_tiled

    def timed(f):
        def g(kernel, *a, **k):
            wp.synchronize_device(dev)
            t0 = time.perf_counter()
            r = f(kernel, *a, **k)
            wp.synchronize_device(dev)
            acc[kernel.key] += time.perf_counter() - t0
            cnt[kernel.key] += 1
            return r
        return g
    wp.launch, wp.launch_tiled = timed(orig), timed(orig_t)
    try:
        t = time.perf_counter()
        case.run()
        wp.synchronize_device(dev)
        total = time.perf_counter() - t
    finally:
        wp.launch, wp.launch_tiled = orig, orig_t
    print(f"{name} {size}: median {np.median(ts) * 1e3:.2f} ms plain; timed run {total * 1e3:.2f} ms, "
          f"kernels {sum(acc.values()) * 1e3:.2f} ms, outside kernels {(total - sum(acc.values())) * 1e3:.2f} ms",
          flush=True)
    for k in sorted(acc, key=acc.get, reverse=True)[:25]:
        print(f"  {k:40s} {acc[k] * 1e3:9.3f} ms  x{cnt[k]}")
