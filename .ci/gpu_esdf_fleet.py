"""Truncated exact ESDF A/B on a GPU (the local maps' "full" update and the global maps):
ExactEsdf's z pass (sweep, the capped per-voxel scan, or windowed) x its y/x passes
(_scan_pass, or window passes of qb voxels a thread). Every variant's field must equal the first one's.
Usage: python .ci/gpu_esdf_fleet.py cuda:0 [B]"""
import math
import sys
import time

import numpy as np
import warp as wp

from rapid_app.bench.cases import _depth_frames, _scene_occupancy
from rapid_app.mapping.local_map import LocalMapFleet
from rapid_kernels.esdf import ExactEsdf
from rapid_kernels.occupancy import Intrinsics
from rapid_kernels.shapes import optical_quat_from_yaw

wp.config.quiet = True
dev = sys.argv[1] if len(sys.argv) > 1 else "cuda:0"
B = int(sys.argv[2]) if len(sys.argv) > 2 else 1024
# (first_axis, window, window_qb, window_qb_z)
VARIANTS = [("sweep", 0, 4, 8), ("scan", 32, 4, 8), ("scan", 32, 8, 8), ("window", 32, 4, 8), ("window", 32, 8, 8),
            ("window", 32, 8, 16), ("window", 32, 16, 8)]


def timed(f, reps=10):
    f()
    wp.synchronize_device(dev)
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        wp.synchronize_device(dev)
        ts.append(time.perf_counter() - t)
    return np.median(ts) * 1e3


def ab(label, shape, res, batch, state, trunc):
    ref = None
    for fa, w, qb, qz in VARIANTS:
        e = ExactEsdf(shape, res, batch=batch, device=dev, method="scan", first_axis=fa, window=w, window_qb=qb,
                      window_qb_z=qz)
        out = wp.empty(state.size, dtype=float, device=dev)
        ms = timed(lambda: e.compute(state, truncation=trunc, far=trunc, out=out))
        got = out.numpy()
        same = "" if ref is None else f", max diff to the first {np.abs(got - ref).max():.2e}"
        ref = got if ref is None else ref
        print(f"{label} first_axis={fa} window={w} qb={qb} qb_z={qz}: {ms:.3f} ms{same}", flush=True)


# The local-fleet bench's maps after a few updates (1024 drones, 64x64 frames, 2-voxel rolls).
fleet = LocalMapFleet(B, device=dev, esdf_method="full")
w = h = 64
f = 0.5 * w / math.tan(math.radians(36.0))
intr = Intrinsics(f, f, 0.5 * w, 0.5 * h, w, h)
depths = [wp.array(_depth_frames(B, h, w, dev, seed=s).reshape(-1), dtype=float, device=dev) for s in (0, 1)]
rng = np.random.default_rng(3)
pos0 = rng.uniform(-20, 20, (B, 3))
quat = wp.array(optical_quat_from_yaw(rng.uniform(0, 2 * math.pi, B)).astype(np.float32), dtype=wp.quat, device=dev)
poses = [pos0, pos0 + np.array([0.4, 0.0, 0.0])]
cams = [wp.array(p.astype(np.float32), dtype=wp.vec3, device=dev) for p in poses]
for k in range(6):
    fleet.update(poses[k % 2], depths[k % 2], cams[k % 2], quat, intr)
st = fleet.state
codes = np.bincount(st.numpy(), minlength=3) / st.size
print(f"local maps {B} x 100x100x30: free {codes[0]:.3f} occupied {codes[1]:.4f} unknown {codes[2]:.3f}", flush=True)
ab(f"local {B}x100x100x30 T=2", fleet.shape, fleet.res, B, st, 2.0)
for size in ("250x250x50", "500x500x100"):
    grid, occ, fam = _scene_occupancy(size, dev)
    ab(f"global {size} ({fam}) T=4", grid.shape, grid.resolution, 1, occ, 4.0)
