"""Per-kernel time of one local-fleet update (GPU run behind docs/benchmarks.md).

Usage: python .ci/gpu_profile.py DEVICE METHOD:64x64:N ... ; prints ms per kernel per
update, with a device synchronise around every launch (so the sum exceeds the
pipelined total a little).
"""

import collections
import sys
import time

import warp as wp

import rapid_kernels  # noqa: F401
from rapid_app.bench import REGISTRY, cases  # noqa: F401
from rapid_app.device import synchronize

dev = sys.argv[1]
for size in sys.argv[2:]:
    c = REGISTRY["local-fleet"].prepare(size, dev)
    for _ in range(3):
        c.run()
    synchronize(dev)
    spent = collections.Counter()
    calls = collections.Counter()
    orig = wp.launch

    def timed(kernel, *a, **kw):
        synchronize(dev)
        t0 = time.perf_counter()
        r = orig(kernel, *a, **kw)
        synchronize(dev)
        spent[kernel.key] += time.perf_counter() - t0
        calls[kernel.key] += 1
        return r

    wp.launch = timed
    reps = 5
    t0 = time.perf_counter()
    for _ in range(reps):
        c.run()
    synchronize(dev)
    total = (time.perf_counter() - t0) / reps
    wp.launch = orig
    print(f"{size}: {total * 1e3:.2f} ms per update (synchronised launches)")
    for k, v in spent.most_common():
        print(f"  {k:28s} {v / reps * 1e3:8.3f} ms  x{calls[k] / reps:.0f}")
