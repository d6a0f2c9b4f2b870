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


# ---- moving obstacles and the rolling shutter in the camera stage --------------------------
def _quiet(mode, **kw):
    """A config whose artefacts are off, so frames show the geometry (and SGM's own errors)."""
    return SensorConfig(depth_mode=mode, dropout=0.0, specular_dropout=0.0, textureless_dropout=0.0,
                        edge_jump_m=100.0, rgb=False, rain=False, frame_delay_s=0.0, **kw)


@pytest.mark.parametrize("mode", ["sgm", "analytic"])
def test_moving_sphere_is_seen_at_its_position_at_t(device, mode):
    from scipy import ndimage

    from rapid_app.scenes.dynamic import LINEAR, SHAPE_SPHERE, DynamicObstacles
    from rapid_kernels.shapes import optical_quat_from_yaw
    from sensor_cases import CAM_Z, edge_scene_object, sphere_depth

    sc = edge_scene_object(5.0, 6.0)  # walls far behind
    cfg = _quiet(mode, width=320, height=240, sigma0=0.0, k_d=0.0)  # analytic: exact ray-cast depth
    cam = DepthCamera(sc, 1, cfg, device=device, seed=5)
    pos = np.array([[0.0, 0.0, CAM_Z]])
    q = optical_quat_from_yaw([0.0])
    # One sphere (r 0.35 m) 1.6 m ahead, moving 1 m/s towards world -y (optical +x, right).
    dyn = DynamicObstacles(kind=np.array([LINEAR]), shape=np.array([SHAPE_SPHERE]), size=np.full((1, 3), 0.35),
                           p0=np.array([[1.6, 0.25, CAM_Z]]), vel=np.array([[0.0, -1.0, 0.0]]), amp=np.zeros(1),
                           omega=np.zeros(1), phase=np.zeros(1), direction=np.array([[1.0, 0.0, 0.0]]))
    none = cam.capture(pos, q, frame=1, full_resolution=True)
    assert not (none[(none > 0)] < 4.0).any()  # no obstacle: only the walls
    masks = []
    for t in (0.0, 0.5):
        d = cam.capture(pos, q, frame=1, dyn=dyn, t=t, full_resolution=True)
        # Row v is read v / (H - 1) of the 30 ms read-out after t: the obstacle has moved on by then.
        row_t = t + cfg.rolling_shutter_s * np.arange(cfg.height) / (cfg.height - 1)
        ref = np.stack([sphere_depth(cam.intr, pos[0], dyn.positions(rt)[0], 0.35)[v] for v, rt in enumerate(row_t)])
        inner = ndimage.binary_erosion(ref > 0, iterations=6)  # away from the silhouette
        valid = d[0][inner] > 0
        rel = np.abs(d[0][inner][valid] - ref[inner][valid]) / ref[inner][valid]
        print(mode, t, "valid", valid.mean(), "median rel", np.median(rel))
        if mode == "analytic":
            assert valid.all() and rel.max() < 1e-4
        else:
            # SGM's own error: on this dome it reads ~4 % far (about -0.4 px of disparity, the
            # rendered pair itself is consistent to 0.06 grey levels; see docs/sensors.md).
            assert valid.mean() > 0.8 and np.median(rel) < 0.06 and (rel < 0.15).mean() > 0.8
            assert abs(np.median(d[0][inner][valid] - ref[inner][valid])) < 0.08
        outside = ndimage.binary_dilation(ref > 0, iterations=6)
        assert not (d[0][~outside] > 0).any() or (d[0][~outside][d[0][~outside] > 0] > 3.0).mean() > 0.98
        masks.append(inner)
    # The sphere moved 0.5 m right: where it was at t = 0 and is not at t = 0.5, the walls show.
    d = cam.capture(pos, q, frame=1, dyn=dyn, t=0.5, full_resolution=True)
    left_behind = masks[0] & ~ndimage.binary_dilation(masks[1], iterations=10)
    assert left_behind.sum() > 500 and (d[0][left_behind][d[0][left_behind] > 0] > 4.0).mean() > 0.95
    # step takes the obstacles too (no delay in this config: the frame of this tick).
    np.testing.assert_array_equal(cam.step(pos, q, frame=1, dyn=dyn, t=0.5), cam.capture(pos, q, frame=1, dyn=dyn,
                                                                                         t=0.5))


@pytest.mark.parametrize("mode", ["sgm", "analytic"])
def test_rolling_shutter_bends_a_vertical_edge_in_both_modes(device, mode):
    from rapid_kernels.shapes import optical_quat_from_yaw
    from sensor_cases import CAM_Z, edge_scene_object, near_columns

    z_near = 1.0
    sc = edge_scene_object(z_near, 3.0)
    cfg = _quiet(mode, width=160, height=120, sigma0=0.0, k_d=0.0)  # 30 ms read-out (10.2.2)
    cam = DepthCamera(sc, 1, cfg, device=device, seed=2)
    pos = np.array([[0.0, 0.0, CAM_Z]])
    q = optical_quat_from_yaw([0.0])
    v = 7.0  # m/s along optical +x (world -y): 0.21 m over the read-out, f s / z = 23 px
    d = cam.capture(pos, q, cam_vel=[[0.0, -v, 0.0]], full_resolution=True)[0]
    rows = np.arange(cfg.height)
    want = near_columns(cam.intr, z_near, v * cfg.rolling_shutter_s * rows / (cfg.height - 1))
    near = (d > 0) & (d < 2.0)
    # The edge of each row: one past the last near-wall pixel (holes inside do not matter).
    got = np.array([np.flatnonzero(r).max() + 1 if r.any() else 0 for r in near])
    ok = slice(3, -3)  # SGM's 5x5 census and median leave the border rows
    err = np.abs(got[ok] - want[ok])
    print(mode, "edge error px: max", err.max(), "mean", err.mean())
    slope = np.polyfit(rows[ok], got[ok], 1)[0]
    expect = -cam.intr.fx * v * cfg.rolling_shutter_s / z_near / (cfg.height - 1)
    if mode == "analytic":
        assert err.max() <= 1 and abs(slope - expect) < 0.02 * abs(expect)
    else:
        assert np.median(err) <= 1.0 and err.max() <= 4 and abs(slope - expect) < 0.1 * abs(expect)
    # Hovering (no velocity) or no read-out time: a straight edge.
    for c, kw in ((cam, {}), (DepthCamera(sc, 1, _quiet(mode, width=160, height=120, rolling_shutter_s=0.0,
                                                          sigma0=0.0, k_d=0.0), device=device, seed=2),
                              dict(cam_vel=[[0.0, -v, 0.0]]))):
        g = c.capture(pos, q, full_resolution=True, **kw)[0]
        gn = (g > 0) & (g < 2.0)
        ge = np.array([np.flatnonzero(r).max() + 1 if r.any() else 0 for r in gn])[ok]
        assert np.ptp(ge) <= (0 if mode == "analytic" else 2)


def test_extrapolated_pose_turns_about_the_world_angular_velocity():
    from rapid_app.sensors.depth_camera import extrapolate_pose
    from rapid_kernels.shapes import optical_quat_from_yaw

    q = optical_quat_from_yaw([0.2, -1.0])
    p, qe = extrapolate_pose([[0, 0, 1.0], [1, 2, 3.0]], q, [[1.0, 0, 0], [0, 2.0, 0]], [[0, 0, 3.0], [0, 0, -1.0]],
                             0.03)
    np.testing.assert_allclose(p, [[0.03, 0, 1.0], [1, 2.06, 3.0]])
    np.testing.assert_allclose(np.abs(np.sum(qe * optical_quat_from_yaw([0.29, -1.03]), axis=1)), 1.0, atol=1e-12)


def test_sgm_mode_keeps_the_analytic_frame_of_the_same_render(device):
    """keep_analytic: an sgm-mode capture also yields the analytic-mode frame without its
    dropouts (the same noise draws, every pixel kept), and step() delays it like the sensor
    frame (the generator's expert map reads it)."""
    from rapid_app.config import SensorConfig
    from rapid_app.scenes import generate_scene
    from rapid_app.scenes.startgoal import free_camera_poses
    from rapid_app.sensors.depth_camera import DepthCamera

    scene = generate_scene("warehouse", 3)
    pos, quat = free_camera_poses(scene, 2, seed=1)
    base = dict(width=96, height=72, output_size=32)
    ana = DepthCamera(scene, 2, SensorConfig(depth_mode="analytic", dropout=0.0, specular_dropout=0.0,
                                             textureless_dropout=0.0, **base), device=device, seed=4)
    sgm = DepthCamera(scene, 2, SensorConfig(depth_mode="sgm", **base), device=device, seed=4)
    sgm.keep_analytic = True
    want = [np.asarray(ana.capture(pos, quat, frame=f)).copy() for f in range(3)]
    got, delayed = [], []
    for f in range(3):
        sgm.step(pos, quat, frame=f)
        got.append(np.asarray(sgm.last_analytic).copy())
        delayed.append(np.asarray(sgm.analytic_delayed).copy())
    for f in range(3):
        np.testing.assert_array_equal(got[f], want[f])
    # The analytic-mode camera's own twin is its frame with the dropped pixels restored.
    full = DepthCamera(scene, 2, SensorConfig(depth_mode="analytic", **base), device=device, seed=4)
    full.keep_analytic = True
    seen = np.asarray(full.capture(pos, quat, frame=0)).copy()
    twin = np.asarray(full.last_analytic)
    assert (seen == 0).sum() > (twin == 0).sum()
    np.testing.assert_array_equal(seen[seen > 0], twin[seen > 0])
    lag = sgm.delay.frames
    for f in range(lag, 3):
        np.testing.assert_array_equal(delayed[f], want[f - lag])


@pytest.mark.parametrize("mode", ["sgm", "analytic"])
def test_device_resident_capture_equals_the_host_chain(device, mode):
    """DepthCamera.capture keeps its full-resolution images on the device between kernels
    (rapid_kernels.arrays); the same kernels chained through numpy give the same frame,
    bit for bit, with rain, fog, RGB, rolling shutter and motion blur on."""
    from rapid_kernels.sgm import disparity_to_depth
    from rapid_kernels.stereo import add_image_noise

    sc = _rainy_forest()
    cfg = SensorConfig(width=160, height=120, depth_mode=mode, rgb=True, rain=True)
    cam = DepthCamera(sc, 3, cfg, device=device, seed=5)
    pos, q = free_camera_poses(sc, 3, seed=4, device=device)
    speed = np.array([0.0, 3.0, 7.0])
    vel = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]])
    kw = dict(frame=2, speed=speed, cam_vel=vel, cam_omega=0.3 * vel)
    d = cam.capture(pos, q, **kw)
    assert isinstance(d, np.ndarray) and d.shape == (3, 64, 64) and (d > 0).mean() > 0.2

    from rapid_app.sensors.depth_camera import extrapolate_pose

    pe, qe = extrapolate_pose(pos, q, vel, 0.3 * vel, cfg.rolling_shutter_s)
    fr = cam.stereo.render(pos, q, right=mode == "sgm", rgb=True, fog=cam.fog, rain=cam.rain,
                           rain_params=cam.rain_params, seed=cam.seed, frame=2, cam_pos_end=pe, cam_quat_end=qe,
                           ir_dots=cam.ir_dots)
    assert isinstance(fr.left, np.ndarray) and fr.rgb.shape == (3, 120, 160, 3)
    np.testing.assert_array_equal(cam.last_truth_valid, (fr.depth > 0).mean(axis=(1, 2)))
    left = fr.left
    if mode == "sgm":
        left = add_image_noise(fr.left, cam.illuminance, seed=cam.seed, frame=2, eye=0, device=device)
        right = add_image_noise(fr.right, cam.illuminance, seed=cam.seed, frame=2, eye=1, device=device)
        disp = cam.sgm.disparity(left, right)
        assert isinstance(disp, np.ndarray)
        z = disparity_to_depth(disp, cam.intr.fx, cfg.baseline, out_size=None, device=device)
    else:
        z = fr.depth
    # The artefacts, downsample and output-grid noise model, every step through numpy.
    ref = cam._artefacts(z, fr.objects, left, 2, speed, mode == "analytic", False)
    np.testing.assert_array_equal(d, ref)
    col = add_image_noise(fr.rgb.reshape(3, 120, 480), cam.illuminance, seed=cam.seed, frame=2, eye=2, device=device)
    np.testing.assert_array_equal(cam.rgb, np.rint(col).reshape(3, 120, 160, 3).astype(np.uint8))


def test_image_wrappers_take_warp_arrays_and_return_them(device):
    """numpy in -> numpy out; Warp in -> Warp out with the same values; a Warp array of
    the wrong dtype or device is refused by name."""
    import warp as wp

    from rapid_kernels import noise
    from rapid_kernels.sgm import disparity_to_depth, downsample_depth
    from rapid_kernels.stereo import add_image_noise

    rng = np.random.default_rng(0)
    depth = np.where(rng.random((2, 24, 32)) < 0.8, rng.uniform(0.5, 9.0, (2, 24, 32)), 0).astype(np.float32)
    img = rng.uniform(0, 255, (2, 24, 32)).astype(np.float32)
    obj = rng.integers(-1, 3, (2, 24, 32)).astype(np.int32)
    disp = np.where(rng.random((2, 24, 32)) < 0.9, rng.uniform(1, 60, (2, 24, 32)), -1).astype(np.float32)
    share = rng.uniform(0, 1, (2, 24, 32)).astype(np.float32)

    def W(a):
        return wp.array(a, device=device)

    calls = [
        (lambda x: noise.add_depth_noise(x, obj if isinstance(x, np.ndarray) else W(obj), [0.1, 0.9, 0.0],
                                         seed=1, frame=2, device=device), depth),
        (lambda x: noise.edge_fatten(x, jump=1.0, device=device), depth),
        (lambda x: noise.motion_blur(x, [2.0, 6.0], device=device), depth),
        (lambda x: noise.textureless_dropout(x, img if isinstance(x, np.ndarray) else W(img), grad_min=80.0,
                                             p_drop=0.5, device=device), depth),
        (lambda x: add_image_noise(x, 50.0, seed=3, device=device), img),
        (lambda x: disparity_to_depth(x, 100.0, 0.075, out_size=None, device=device), disp),
        (lambda x: disparity_to_depth(x, 100.0, 0.075, out_size=8, device=device), disp),
        (lambda x: downsample_depth(x, 8, device=device), depth),
        (lambda x: noise.apply_noise_model(x, *(share if isinstance(x, np.ndarray) else W(share),) * 2,
                                           seed=1, frame=2, device=device), depth),
        (lambda x: noise.footprint_shares(x, obj if isinstance(x, np.ndarray) else W(obj), [0.1, 0.9, 0.0],
                                          img if isinstance(x, np.ndarray) else W(img), (8, 8), grad_min=80.0,
                                          device=device)[0], depth),
        (lambda x: noise.footprint_shares(x, obj if isinstance(x, np.ndarray) else W(obj), [0.1, 0.9, 0.0],
                                          img if isinstance(x, np.ndarray) else W(img), (8, 8),
                                          device=device)[1], depth),
    ]
    for fn, x in calls:
        host = fn(x)
        dev = fn(W(x))
        assert isinstance(host, np.ndarray) and isinstance(dev, wp.array)
        np.testing.assert_array_equal(dev.numpy(), host)
    with pytest.raises(ValueError, match="edge_fatten: depth"):
        noise.edge_fatten(wp.array(depth.astype(np.int32), device=device), device=device)
    with pytest.raises(ValueError, match=r"expected \(N, H, W\)"):
        noise.edge_fatten(depth[0], device=device)


# ---- the 10.2.2 noise model in the output frame ---------------------------------------------
def _wall_camera(device, z, n, *, metallic=0.1, textureless=False, **kw):
    """n cameras at the origin facing calibration's wall (it fills the view) z m away."""
    from rapid_app.sensors.calibration import wall_scene
    from rapid_kernels.shapes import optical_quat_from_yaw

    sc = wall_scene(z)
    sc.materials = dict(sc.materials, metallic=np.array([metallic]))
    cam = DepthCamera(sc, n, SensorConfig(rgb=False, rain=False, frame_delay_s=0.0, **kw), device=device, seed=11)
    if textureless:
        cam.stereo.tex_contrast = 0.0  # a uniform surface: |grad I| ~ 0 everywhere
    return cam, np.tile([[0.0, 0.0, 1.5]], (n, 1)), optical_quat_from_yaw(np.zeros(n))


@pytest.mark.parametrize("z, size", [(0.5, 64), (2.0, 64), (5.0, 64), (8.0, 64), (3.0, 128)])
def test_output_frame_carries_eq77_sigma_and_random_dropout(device, z, size):
    """analytic mode, 4 VGA cameras on a flat wall: the stored frame (64x64 or 128x128)
    has eq. 77's sigma and the 5 % random dropout (before: 0.63x sigma, 0 % dropout, the
    model drawn at 640x480 and averaged away by the downsample)."""
    cam, pos, q = _wall_camera(device, z, 4, depth_mode="analytic", output_size=size, textureless_dropout=0.0,
                               specular_dropout=0.0)
    frame = int(10 * z)  # a dropout sample of its own per case
    d = cam.capture(pos, q, frame=frame)
    assert d.shape == (4, size, size) and (cam.last_truth_valid == 1).all()
    valid = d > 0
    want = 0.02 + 0.001 * z
    print(z, size, "sigma", d[valid].std(), "eq. 77", want, "dropout", 1 - valid.mean())
    assert abs(d[valid].std() - want) < 0.1 * want and abs(d[valid].mean() - z) < 0.1 * want
    assert abs((1 - valid.mean()) - 0.05) < 0.01
    np.testing.assert_array_equal(cam.capture(pos, q, frame=frame), d)  # reproducible
    assert not np.array_equal(cam.capture(pos, q, frame=frame + 1), d)


@pytest.mark.parametrize("kind", ["textureless", "specular"])
def test_output_frame_carries_textureless_and_specular_dropout(device, kind):
    """Each mask on its own (random dropout off), on a wall made uniform (gradient < 5
    everywhere: 10 %) or metallic (0.9 > 0.7: 30 %), 64x64 from 640x480."""
    if kind == "textureless":
        cam, pos, q = _wall_camera(device, 3.0, 4, textureless=True, depth_mode="analytic", dropout=0.0,
                                   specular_dropout=0.0)
        want = 0.10
    else:
        cam, pos, q = _wall_camera(device, 3.0, 8, metallic=0.9, depth_mode="analytic", dropout=0.0,
                                   textureless_dropout=0.0)
        want = 0.30
    d = cam.capture(pos, q, frame=1)
    print(kind, "dropout", (d == 0).mean(), "want", want)
    assert abs((d == 0).mean() - want) < 0.01
    assert abs(d[d > 0].std() - 0.023) < 0.0023
    if kind == "specular":  # the matte wall (metallic 0.1) keeps every pixel
        plain, pos, q = _wall_camera(device, 3.0, 2, depth_mode="analytic", dropout=0.0, textureless_dropout=0.0)
        assert (plain.capture(pos, q, frame=1) > 0).all()


def test_sgm_output_frame_carries_the_dropouts(device):
    """sgm mode: the matching noise stays SGM's at full resolution and the dropouts are
    drawn on the 64x64 frame: with 5 % random dropout the frame is the dropout-free frame
    (same render, image noise and SGM) with 5 % of its valid pixels emptied."""
    kw = dict(depth_mode="sgm", width=320, height=240, specular_dropout=0.0, textureless_dropout=0.0,
              sgm_dropouts="all")
    on, pos, q = _wall_camera(device, 2.0, 2, **kw)
    off, _, _ = _wall_camera(device, 2.0, 2, **{**kw, "dropout": 0.0})
    a, b = on.capture(pos, q, frame=2), off.capture(pos, q, frame=2)
    kept = a > 0
    assert (b > 0).mean() > 0.5 and not (kept & (b == 0)).any()
    np.testing.assert_array_equal(a[kept], b[kept])
    print("sgm dropout among valid", 1 - kept.sum() / (b > 0).sum())
    assert abs(1 - kept.sum() / (b > 0).sum() - 0.05) < 0.01


def test_full_resolution_calibration_still_measures_eq77(device):
    """calibration.sigma_curve reads full_resolution frames: those draw the model per
    native pixel, so in analytic mode they keep eq. 77's sigma (and the dropouts: 5 %
    random, 10 % textureless on this wall, whose texture is smooth at 640x480)."""
    from rapid_app.sensors.calibration import sigma_curve

    for z, sigma, want, valid in sigma_curve("analytic", [1.0, 8.0], device=device):
        print(z, sigma, want, valid)
        assert abs(sigma - want) < 0.1 * want and 0.84 < valid < 0.96


def test_128_disparities_see_nearer_than_64(device):
    """sensor.num_disparities: at 640x480 (f = 440 px) 64 disparities see no nearer than
    f b / 63 = 0.52 m; a wall at 0.35 m (94 px) needs 128."""
    kw = dict(depth_mode="sgm", dropout=0.0, specular_dropout=0.0, textureless_dropout=0.0, output_size=64)
    got = {}
    for nd in (64, 128):
        cam, pos, q = _wall_camera(device, 0.35, 1, num_disparities=nd, **kw)
        d = cam.capture(pos, q, frame=1)
        valid = d > 0
        got[nd] = (valid.mean(), float(np.median(d[valid])) if valid.any() else float("nan"))
    print(got)
    assert got[128][0] > 0.6 and abs(got[128][1] - 0.35) < 0.02, got
    assert got[64][0] < 0.2 or abs(got[64][1] - 0.35) > 0.05, got  # out of its range: no match or a wrong one


def test_sgm_cost_reaches_the_matcher(device):
    """sensor.sgm_cost selects the camera's SGM matching cost (SgmParams.cost, default the
    census): the camera's matcher has it, and ad_census changes the depth frame."""
    from rapid_kernels.sgm import COSTS

    assert SensorConfig().sgm_cost == "census"
    assert SensorConfig.__dataclass_fields__["sgm_cost"].metadata["choices"] == list(COSTS)
    kw = dict(depth_mode="sgm", width=160, height=120, dropout=0.0, specular_dropout=0.0, textureless_dropout=0.0)
    frames = {}
    for cost in COSTS:
        cam, pos, q = _wall_camera(device, 2.0, 2, sgm_cost=cost, **kw)
        assert cam.sgm.p.cost == cost
        frames[cost] = cam.capture(pos, q, frame=1)
        assert (frames[cost] > 0).mean() > 0.5
    assert not np.array_equal(frames["census"], frames["ad_census"])


def test_kept_share_counts_only_the_truths_returns():
    """QC sensor_ok's measure: returns where the truth has none (SGM matching sky or space
    past max range) do not make up for dropped truth returns; a frame whose truth returns
    under 2 % of its pixels counts as kept."""
    from rapid_app.sensors.depth_camera import kept_share

    truth = np.zeros((3, 10, 10))
    truth[0, :5] = 2.0  # half the view returns
    truth[1] = 3.0
    truth[2, 0, 0] = 4.0  # 1 % of the view
    frame = np.zeros_like(truth)
    frame[0, :4] = 2.0  # 40 of the 50 truth returns ...
    frame[0, 5:] = 9.0  # ... and 50 spurious ones
    frame[1] = np.where(np.arange(100).reshape(10, 10) % 10 < 9, 3.0, 0.0)
    np.testing.assert_allclose(kept_share(frame, truth), [0.8, 0.9, 1.0])


def test_kept_share_on_the_device_equals_numpy(device):
    """The pipeline counts sensor_ok's share where the frames are (imageops.positive_counts
    with a mask): the same shares as the numpy path, on random frames with holes."""
    import warp as wp

    from rapid_app.sensors.depth_camera import kept_share

    rng = np.random.default_rng(3)
    truth = np.where(rng.random((5, 64, 64)) < rng.uniform(0.0, 1.0, (5, 1, 1)), 3.0, 0.0).astype(np.float32)
    truth[0] = 0.0
    truth[1] = 0.0
    truth[1, :1, :40] = 2.0  # under 2 % of the grid
    frame = np.where(rng.random(truth.shape) < 0.85, rng.uniform(0.5, 9.0, truth.shape), 0.0).astype(np.float32)
    want = kept_share(frame, truth)
    got = kept_share(wp.array(frame, device=device), wp.array(truth, device=device), device=device)
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert want[0] == want[1] == 1.0 and (abs(want[2:] - 0.85) < 0.05).all()


def test_sgm_mode_draws_only_the_specular_dropout_by_default(device):
    """sgm mode matches its own failures on texture-poor surfaces, so by default
    (sensor.sgm_dropouts = specular) the random and textureless dropouts are not drawn
    again: the frame is the dropout-free one; the renderer has no reflections, so a
    metallic wall still loses its 30 %; "none" draws no dropout at all."""
    kw = dict(depth_mode="sgm", width=320, height=240)
    cam, pos, q = _wall_camera(device, 2.0, 2, **kw)
    quiet, _, _ = _wall_camera(device, 2.0, 2, **kw, dropout=0.0, textureless_dropout=0.0)
    a, b = cam.capture(pos, q, frame=2), quiet.capture(pos, q, frame=2)
    assert (b > 0).mean() > 0.9
    np.testing.assert_array_equal(a, b)
    kept = {}
    for mode in ("specular", "none"):
        metal, _, _ = _wall_camera(device, 2.0, 2, metallic=0.9, sgm_dropouts=mode, **kw)
        plain, _, _ = _wall_camera(device, 2.0, 2, metallic=0.9, sgm_dropouts="none", **kw)
        m, p = metal.capture(pos, q, frame=2), plain.capture(pos, q, frame=2)
        kept[mode] = (m > 0).sum() / max((p > 0).sum(), 1)
        assert not ((m > 0) & (p == 0)).any()
    print(kept)
    assert abs(kept["specular"] - 0.7) < 0.03 and kept["none"] == 1.0


def test_ir_projector_lets_sgm_match_a_textureless_wall_in_the_dark(device):
    """A texture-free wall 2.5 m away at 5 lux, one VGA camera: passive SGM finds little
    (the shot noise is all there is to match), the Oak-D Pro's dot projector (30 lux m^2)
    gives it the texture to return nearly the whole wall at the right depth."""
    out = {}
    for p in (0.0, 30.0):
        cam, pos, q = _wall_camera(device, 2.5, 1, textureless=True, depth_mode="sgm", dropout=0.0,
                                   specular_dropout=0.0, textureless_dropout=0.0, ir_projector_lux_m2=p)
        cam.illuminance = 5.0
        cam.ir_dots = p / 5.0
        d = cam.capture(pos, q, frame=1)
        out[p] = (float(cam.last_kept[0]), float(np.median(d[d > 0])) if (d > 0).any() else float("nan"),
                  float(np.mean(np.abs(d[d > 0] - 2.5) < 0.1)) if (d > 0).any() else 0.0)
    print(out)
    assert out[30.0][0] > 0.9 and abs(out[30.0][1] - 2.5) < 0.05 and out[30.0][2] > 0.9
    assert out[0.0][0] * out[0.0][2] < 0.5  # off: few returns, or returns at the wrong depth
