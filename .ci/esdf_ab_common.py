"""Shared by the .ci ESDF A/B scripts (gpu_esdf_fleet2.py, gpu_esdf_fleet4.py): a median
timer and the local-fleet bench's maps (B drones, 64x64 frames, 2-voxel rolls)."""
import math
import time

import numpy as np
import warp as wp

from rapid_app.bench.cases import _depth_frames
from rapid_kernels.occupancy import Intrinsics
from rapid_kernels.shapes import optical_quat_from_yaw


def timed(dev, f, reps=10):
    """Median ms of reps synchronised calls of f, after one warm-up call."""
    f()
    wp.synchronize_device(dev)
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        wp.synchronize_device(dev)
        ts.append(time.perf_counter() - t)
    return np.median(ts) * 1e3


def fleet_setup(fleet, dev, B):
    """Six updates of ``fleet`` as the local-fleet bench runs them; returns its step()."""
    w = h = 64
    f = 0.5 * w / math.tan(math.radians(36.0))
    intr = Intrinsics(f, f, 0.5 * w, 0.5 * h, w, h)
    depths = [wp.array(_depth_frames(B, h, w, dev, seed=s).reshape(-1), dtype=float, device=dev) for s in (0, 1)]
    rng = np.random.default_rng(3)
    pos0 = rng.uniform(-20, 20, (B, 3))
    quat = wp.array(optical_quat_from_yaw(rng.uniform(0, 2 * math.pi, B)).astype(np.float32), dtype=wp.quat,
                    device=dev)
    poses = [pos0, pos0 + np.array([0.4, 0.0, 0.0])]
    cams = [wp.array(p.astype(np.float32), dtype=wp.vec3, device=dev) for p in poses]
    k = {"i": 0}

    def step():
        k["i"] ^= 1
        i = k["i"]
        fleet.update(poses[i], depths[i], cams[i], quat, intr)
    for _ in range(6):
        step()
    return step
