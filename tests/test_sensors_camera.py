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


@pytest.mark.parametrize("override, words", [
    ("sensor.rain_alpha=1.5", ["sensor.rain_alpha", "1.5", "1.0"]),
    ("sensor.rain_drops=-3", ["sensor.rain_drops", "-3", "100000"]),
    ("sensor.rain_exposure_s=0.5", ["sensor.rain_exposure_s", "0.5", "0.05"]),
    ("sensor.shading=phong", ["sensor.shading", "phong", "pbr", "lambert"]),
    ("sensor.rgb=3", ["sensor.rgb", "true or false"]),
    ("sensor.rain=yes please", ["sensor.rain", "true or false"]),
    ("sensor.frame_delay_s=2", ["sensor.frame_delay_s", "2", "1.0"]),
])
def test_bad_sensor_values_name_the_key(override, words):
    from rapid_app.config import ConfigError, load_config

    with pytest.raises(ConfigError) as e:
        load_config(overrides=[override])
    for w in words:
        assert w in str(e.value)


def _rainy_forest():
    sc = generate_scene("forest", 2)
    sc.appearance = dict(sc.appearance, rain_intensity=0.5, fog_density=0.02)
    return sc


def test_rgb_and_rain_switches(device):
    sc = _rainy_forest()
    pos, q = free_camera_poses(sc, 2, seed=4, device=device)
    base = dict(width=96, height=72, depth_mode="analytic")
    on = DepthCamera(sc, 2, SensorConfig(**base), device=device, seed=1)
    d_on = on.capture(pos, q, frame=2)
    assert on.rgb.shape == (2, 72, 96, 3) and on.rgb.dtype == np.uint8 and on.rgb.std() > 3.0
    rgb_rain = on.rgb.copy()
    off = DepthCamera(sc, 2, SensorConfig(**base, rain=False), device=device, seed=1)
    d_off = off.capture(pos, q, frame=2)
    # Rain is in the images (and so in the textureless dropout), not in the ray-cast depth.
    assert (np.abs(rgb_rain.astype(int) - off.rgb.astype(int)) > 40).mean() > 0.005
    assert d_on.shape == d_off.shape
    none = DepthCamera(sc, 2, SensorConfig(**base, rgb=False), device=device, seed=1)
    none.capture(pos, q, frame=2)
    assert none.rgb is None
    assert np.abs(on.rgb[..., 0].astype(int) - on.rgb[..., 1].astype(int)).mean() > 2.0  # tinted, not grey
    assert np.array_equal(on.capture(pos, q, frame=2), d_on) and np.array_equal(on.rgb, rgb_rain)  # reproducible


def test_step_returns_the_frame_captured_one_delay_earlier(device):
    sc = generate_scene("warehouse", 2)
    pos, q = free_camera_poses(sc, 2, seed=2, device=device)
    cfg = SensorConfig(width=96, height=72, depth_mode="analytic")  # 50 ms at 20 Hz: one frame
    cam = DepthCamera(sc, 2, cfg, device=device, seed=3)
    assert cam.delay.frames == 1
    first = cam.step(pos, q, frame=0)
    assert not first.any() and not cam.delay.valid.any()  # nothing is older than the delay yet
    pos2 = pos + np.array([0.3, 0.0, 0.0])
    second = cam.step(pos2, q, frame=1)
    np.testing.assert_array_equal(second, cam.capture(pos, q, frame=0))
    assert cam.delay.valid.all()
    cam.reset([True, False])  # drone 0 starts a new episode
    third = cam.step(pos, q, frame=2)
    assert not third[0].any()
    np.testing.assert_array_equal(third[1], cam.capture(pos2, q, frame=1)[1])
    nodelay = DepthCamera(sc, 2, SensorConfig(width=96, height=72, depth_mode="analytic", frame_delay_s=0.0),
                          device=device, seed=3)
    np.testing.assert_array_equal(nodelay.step(pos, q, frame=0), cam.capture(pos, q, frame=0))
    with pytest.raises(ValueError, match="full_resolution"):
        cam.step(pos, q, full_resolution=True)
