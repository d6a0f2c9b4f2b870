"""ESDF first-pass A/B on a GPU: ExactEsdf scan method with first_axis scan vs sweep.
Usage: python .ci/gpu_esdf.py cuda:0   (the bench's forest occupancy at 250x250x50 and
jungle at 500x500x100; median of 20 after a warm-up, results checked equal)."""
import sys
import time

import numpy as np
import warp as wp

from rapid_app.bench.cases import _scene_occupancy
from rapid_kernels.esdf import ExactEsdf

dev = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
wp.config.quiet = True
for size in ("250x250x50", "500x500x100"):
    grid, occ, family = _scene_occupancy(size, dev)
    outs = {}
    for first in ("scan", "sweep"):
        e = ExactEsdf(grid.shape, grid.resolution, device=dev, method="scan", first_axis=first)
        out = e.compute(occ)
        wp.synchronize_device(dev)
        ts = []
        for _ in range(20):
            t = time.perf_counter()
            e.compute(occ, out=out)
            wp.synchronize_device(dev)
            ts.append(time.perf_counter() - t)
        outs[first] = out.numpy().copy()
        print(f"esdf {size} ({family}) first_axis={first}: {np.median(ts) * 1e3:.3f} ms", flush=True)
    print("  equal:", np.array_equal(outs["scan"], outs["sweep"]))
