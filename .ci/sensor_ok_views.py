"""Diagnostic (not a test): share of free views (1-3 m high, or VIEW_Z=lo,hi) per family whose stored frame keeps < 80 % of its true returns (sensor_ok). Run: python .ci/sensor_ok_views.py urban,mine 8 [key=value ...]"""
import os
import sys

import numpy as np
from rapid_app.config import load_config
from rapid_app.scenes.generate import generate_scene
from rapid_app.scenes.startgoal import free_camera_poses
from rapid_app.sensors.depth_camera import DepthCamera
from rapid_kernels.shapes import optical_quat_from_yaw
fams = sys.argv[1].split(",")
nview = int(sys.argv[2])
over = sys.argv[3:]
cfg = load_config(None, over)
res = {}
for fam in fams:
    keep, tl, sp = [], [], []
    for seed in range(2):
        sc = generate_scene(fam, seed, cfg.scenes)
        pos, q = free_camera_poses(sc, 4000, seed=seed)
        zlo, zhi = (float(v) for v in os.environ.get("VIEW_Z", "1,3").split(","))
        pos = pos[(pos[:, 2] > zlo) & (pos[:, 2] < zhi)][:nview]
        q = optical_quat_from_yaw(np.random.default_rng(seed).uniform(0, 2*np.pi, len(pos)))
        cam = DepthCamera(sc, len(pos), cfg.sensor, seed=seed)
        d = cam.capture(pos, q, frame=3)
        k = cam.last_kept
        keep += list(k)
    keep = np.array(keep)
    print(f"{fam:12s} n={len(keep)} fail={np.mean(keep<0.8):.2f} kept mean={keep.mean():.3f} min={keep.min():.3f}", flush=True)
