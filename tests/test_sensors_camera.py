"""The depth camera stage in both modes on a scene."""

import numpy as np
import pytest

from rapid_app.config import SensorConfig
from rapid_app.scenes import generate_scene
from rapid_app.scenes.startgoal import free_camera_poses
from rapid_app.sensors.depth_camera import DepthCamera


@pytest.mark.parametrize("mode", ["sgm", "analytic"])
def test_depth_camera_frames_follow_the_scene(device, mode):
    sc = generate_scene("warehouse", 2)
    # 320 x 240: f = 220 px, so f b = 16.5 px m; stereo depth error grows as z^2 / (f b).
    cfg = SensorConfig(width=320, height=240, depth_mode=mode)
    cam = DepthCamera(sc, 2, cfg, device=device, seed=3)
    pos, q = free_camera_poses(sc, 2, seed=2, device=device)
    d = cam.capture(pos, q, frame=1)
    assert d.shape == (2, 64, 64)
    truth = cam.stereo.depth.render(pos, q)[0]
    from rapid_kernels.sgm import downsample_depth
    ref = downsample_depth(truth, 64, device=device)
    both = (d > 0) & (ref > 0)
    assert (ref > 0).mean() > 0.3 and both.sum() / (ref > 0).sum() > 0.8  # most in-range pixels have depth
    # Most pixels close to the true depth (edges and dropouts aside); stereo is looser.
    rel = np.abs(d[both] - ref[both]) / ref[both]
    med, within, tol = (0.05, 0.8, 0.15) if mode == "sgm" else (0.02, 0.8, 0.05)
    print(mode, "median relative error", np.median(rel), "share within", tol, (rel < tol).mean())
    assert np.median(rel) < med and (rel < tol).mean() > within
    assert np.array_equal(cam.capture(pos, q, frame=1), d)  # reproducible frame
    assert (d <= cfg.max_range).all() and (d[d > 0] >= cfg.min_range * 0.99).all()
