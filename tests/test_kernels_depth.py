"""Batched depth rendering against analytic references (planes, boxes, spheres, cylinders)."""

import math

import numpy as np
import pytest

from rapid_kernels.camera import Intrinsics
from rapid_kernels.depth import DepthRenderer
from rapid_kernels.reference import ray_hit_reference
from rapid_kernels.shapes import optical_quat_from_yaw, quat_from_axis_angle, quat_to_matrix
from rapid_kernels.types import BOX, CONE, CYLINDER, SPHERE


def scene_prims(rng, n=25):
    kind = rng.choice([BOX, SPHERE, CYLINDER], n)
    pos = np.c_[rng.uniform(2, 9, n), rng.uniform(-4, 4, n), rng.uniform(0.5, 3, n)]
    quat = quat_from_axis_angle(rng.normal(size=(n, 3)), rng.uniform(0, 2 * np.pi, n))
    params = np.zeros((n, 4))
    params[:, :3] = rng.uniform(0.1, 0.8, (n, 3))
    # A ground plane: a thin, wide box.
    kind = np.r_[kind, BOX]
    pos = np.r_[pos, [[5, 0, -0.1]]]
    quat = np.r_[quat, [[0, 0, 0, 1.0]]]
    params = np.r_[params, [[20, 20, 0.1, 0]]]
    return kind, pos, quat, params, np.arange(n + 1)


def test_intrinsics_from_fov():
    i = Intrinsics.from_fov(640, 480, 72.0)
    assert i.fx == pytest.approx(440.442, abs=1e-3) and i.fx == i.fy and (i.cx, i.cy) == (320, 240)
    assert i.vfov_deg == pytest.approx(57.17, abs=0.01) and i.hfov_deg == pytest.approx(72.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_depth_equals_analytic_reference(device, seed):
    rng = np.random.default_rng(seed)
    kind, pos, quat, params, obj = scene_prims(rng)
    intr = Intrinsics.from_fov(64, 48, 72.0)
    cams = np.array([[0.0, 0.0, 1.5], [0.5, -1.0, 2.0], [-1.0, 1.0, 1.0]])
    yaws = np.array([0.0, 0.3, -0.2])
    q = optical_quat_from_yaw(yaws)
    r = DepthRenderer(kind, pos, quat, params, obj, intr, device=device, max_range=10.0)
    depth, hit = r.render(cams, q)
    rays = intr.rays().reshape(-1, 3)
    for c in range(3):
        Rc = quat_to_matrix(q[c])
        dw = (rays / np.linalg.norm(rays, axis=1, keepdims=True)) @ Rc.T
        t = ray_hit_reference(kind, pos, quat, params, np.broadcast_to(cams[c], dw.shape), dw)
        z = t / np.linalg.norm(rays, axis=1)
        want = np.where((z >= 0.3) & (z <= 10.0), z, 0.0).reshape(48, 64)
        got = depth[c]
        assert (want > 0).mean() > 0.3
        np.testing.assert_allclose(got, want, atol=1e-4)
        assert ((hit[c] >= 0) == (want > 0)).all()


def test_self_body_excluded_and_moving_obstacles(device):
    intr = Intrinsics.from_fov(32, 24, 72.0)
    # A wall 5 m ahead, the drone's own body box around the camera (object 1).
    kind = [BOX, BOX]
    pos = [[5.0, 0, 1.5], [0.0, 0, 1.5]]
    params = [[0.1, 5, 5, 0], [0.15, 0.15, 0.05, 0]]
    r = DepthRenderer(kind, pos, [[0, 0, 0, 1.0]] * 2, params, [0, 1], intr, device=device, min_range=0.0)
    q = optical_quat_from_yaw([0.0])
    d_in, h_in = r.render([[0.0, 0, 1.5]], q)
    d_ex, h_ex = r.render([[0.0, 0, 1.5]], q, exclude_obj=[1])
    assert (h_in == 1).all()  # the camera inside its own body sees the body
    assert (h_ex == 0).all() and np.allclose(d_ex[0, 12, 16], 4.9, atol=1e-4)
    # A moving sphere of radius 0.5 at 3 m straight ahead.
    d_dyn, h_dyn = r.render([[0.0, 0, 1.5]], q, exclude_obj=[1], dyn_kind=[SPHERE], dyn_pos=[[3.0, 0, 1.5]],
                            dyn_size=[[0.5, 0.5, 0.5]])
    assert h_dyn[0, 12, 16] == -2 and d_dyn[0].min() == pytest.approx(2.5 * math.cos(0), abs=0.05)
    assert (h_dyn == 0).any()


def test_cone_hits_lie_on_the_cone(device):
    # Capped cones have no closed-form reference here: check every hit is on the surface.
    from rapid_kernels.geometry import PrimitiveSet

    rng = np.random.default_rng(3)
    n = 8
    kind = np.full(n, CONE)
    pos = np.c_[rng.uniform(3, 6, n), rng.uniform(-2, 2, n), rng.uniform(1, 2, n)]
    quat = quat_from_axis_angle(rng.normal(size=(n, 3)), rng.uniform(0, 6, n))
    params = np.c_[rng.uniform(0.1, 0.6, n), rng.uniform(0.0, 0.6, n), rng.uniform(0.2, 0.8, n), np.zeros(n)]
    intr = Intrinsics.from_fov(48, 36, 72.0)
    cam = np.array([[0.0, 0.0, 1.5]])
    q = optical_quat_from_yaw([0.0])
    depth, hit = DepthRenderer(kind, pos, quat, params, np.arange(n), intr, device=device).render(cam, q)
    rays = intr.rays()
    pts = cam + (rays * depth[0][..., None]).reshape(-1, 3) @ quat_to_matrix(q[0]).T
    pts = pts[depth[0].reshape(-1) > 0]
    assert len(pts) > 50
    d = PrimitiveSet(kind, pos, quat, params, device=device).distance(pts, cutoff=1.0)
    assert np.abs(d).max() < 2e-4


@pytest.mark.parametrize("dist", [0.5, 2.0, 5.0, 8.0])
def test_analytic_noise_on_a_flat_wall(device, dist):
    from rapid_kernels.noise import NoiseParams, add_depth_noise

    intr = Intrinsics.from_fov(256, 192, 72.0)
    # Two walls facing the camera side by side: matte (object 0) and metallic (object 1).
    kind = [BOX, BOX]
    pos = [[dist + 0.05, 10.0, 1.5], [dist + 0.05, -10.0, 1.5]]
    params = [[0.05, 10, 10, 0], [0.05, 10, 10, 0]]
    r = DepthRenderer(kind, pos, [[0, 0, 0, 1.0]] * 2, params, [0, 1], intr, device=device)
    depth, hit = r.render([[0.0, 0.0, 1.5]], optical_quat_from_yaw([0.0]))
    assert (depth[0] > 0).all()
    np.testing.assert_allclose(depth[0], dist, atol=1e-4)
    metallic = np.array([0.1, 0.9])
    for lux, sigma0 in ((1e4, 0.02), (50.0, 0.05)):
        noisy = add_depth_noise(depth, hit, metallic, illuminance_lux=lux, seed=1, device=device)[0]
        matte = hit[0] == 0
        valid = noisy > 0
        sigma = noisy[matte & valid].std()
        want = sigma0 + 0.001 * dist
        assert abs(sigma - want) < 0.1 * want, (lux, sigma, want)
        assert abs(noisy[matte & valid].mean() - dist) < 0.1 * want
        # Dropout rates within one point: 5 % everywhere, 30 % more on the metallic wall.
        assert abs((~valid[matte]).mean() - 0.05) < 0.01
        if dist - 3 * want > 0.3:  # near 0.3 m the range clip adds dropouts too
            assert abs((~valid[~matte]).mean() - (1 - 0.95 * 0.7)) < 0.01
    # Same seed and frame, same noise; another frame, other noise.
    a = add_depth_noise(depth, hit, metallic, seed=1, frame=3, device=device)
    b = add_depth_noise(depth, hit, metallic, seed=1, frame=3, device=device)
    c = add_depth_noise(depth, hit, metallic, seed=1, frame=4, device=device)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert NoiseParams().p_drop == 0.05


def test_rolling_shutter_rows_use_their_own_pose(device):
    from scipy.spatial.transform import Rotation, Slerp

    rng = np.random.default_rng(6)
    kind, pos, quat, params, obj = scene_prims(rng)
    intr = Intrinsics.from_fov(40, 30, 72.0)
    r = DepthRenderer(kind, pos, quat, params, obj, intr, device=device)
    p0, p1 = np.array([0.0, -0.3, 1.5]), np.array([0.0, 0.3, 1.6])  # 20 m/s sideways over 30 ms
    q0, q1 = optical_quat_from_yaw([0.0])[0], optical_quat_from_yaw([0.25])[0]  # and a fast yaw
    rs, _ = r.render([p0], [q0], cam_pos_end=[p1], cam_quat_end=[q1])
    slerp = Slerp([0, 1], Rotation.from_quat([q0, q1]))
    for row in (0, 7, 15, 29):
        a = row / 29
        d, _ = r.render([p0 * (1 - a) + p1 * a], [slerp([a]).as_quat()[0]])
        np.testing.assert_allclose(rs[0, row], d[0, row], atol=2e-4)
    g, _ = r.render([p0], [q0])
    assert np.abs(rs[0, -1] - g[0, -1]).max() > 0.05  # the last row really moved
    np.testing.assert_allclose(rs[0, 0], g[0, 0], atol=1e-5)


def test_edge_fattening_matches_median_reference(device):
    from scipy import ndimage

    from rapid_kernels.noise import edge_fatten
    rng = np.random.default_rng(7)
    d = np.full((2, 20, 30), 6.0, np.float32)
    d[:, 5:14, 8:20] = 1.5  # a foreground box: jumps of 4.5 m at its edges
    d += rng.normal(0, 0.01, d.shape).astype(np.float32)
    d[:, 0, :4] = 0.0  # some invalid pixels
    got = edge_fatten(d, jump=2.0, device=device)
    for c in range(2):
        med = ndimage.median_filter(d[c], size=3, mode="nearest")
        valid = np.where(d[c] > 0, d[c], np.nan)
        lo = ndimage.minimum_filter(np.nan_to_num(valid, nan=1e30), size=3, mode="nearest")
        hi = ndimage.maximum_filter(np.nan_to_num(valid, nan=-1e30), size=3, mode="nearest")
        want = np.where(hi - lo > 2.0, med, d[c])
        np.testing.assert_allclose(got[c], want, atol=1e-6)
        assert (hi - lo > 2.0).sum() > 40  # the edges were really touched


def test_motion_blur_matches_normalised_gaussian_reference(device):
    from scipy import ndimage

    from rapid_kernels.noise import motion_blur
    rng = np.random.default_rng(8)
    d = rng.uniform(1, 8, (3, 24, 32)).astype(np.float32)
    d[rng.random(d.shape) < 0.1] = 0.0
    speed = np.array([0.0, 5.0, 8.0])
    got = motion_blur(d, speed, px_per_mps=0.3, device=device)
    np.testing.assert_array_equal(got[0], d[0])  # hovering: no blur
    for c in (1, 2):
        s = 0.3 * speed[c]
        valid = (d[c] > 0).astype(np.float64)
        num = ndimage.gaussian_filter(d[c] * valid, s, mode="nearest", truncate=3.0)
        den = ndimage.gaussian_filter(valid, s, mode="nearest", truncate=3.0)
        want = np.where(d[c] > 0, num / den, 0.0)
        np.testing.assert_allclose(got[c], want, atol=2e-4)


def test_textureless_dropout_rate(device):
    from rapid_kernels.noise import textureless_dropout
    rng = np.random.default_rng(9)
    img = np.full((1, 200, 300), 120.0, np.float32)
    img[0, :, 150:] += rng.uniform(0, 80, (200, 150)).astype(np.float32)  # textured right half
    depth = np.full(img.shape, 3.0, np.float32)
    out = textureless_dropout(depth, img, device=device)[0]
    flat = out[2:-2, 2:148]
    tex = out[2:-2, 152:-2]
    assert abs((flat == 0).mean() - 0.10) < 0.01
    gy, gx = np.gradient(img[0])
    weak = (np.hypot(gx, gy) < 5.0)[2:-2, 152:-2]  # the few flat spots of the texture
    assert abs((tex == 0).mean() - 0.10 * weak.mean()) < 0.01 and weak.mean() < 0.2


# ---- random streams and the model on the output grid --------------------------------------
def max_shift_corr(a, b):
    """max over every shift s of |sum_t a[t] b[t + s]| / n for a, b standardised (n each):
    1 for a shifted copy, its overlap share for a partial one, about 5 / sqrt(n) for
    independent noise (the largest of 2n lags)."""
    a = (a - a.mean()) / a.std()
    b = (b - b.mean()) / b.std()
    m = 1 << (2 * a.size - 1).bit_length()
    c = np.fft.irfft(np.fft.rfft(a, m) * np.conj(np.fft.rfft(b, m)), m)
    return np.abs(c).max() / a.size


def test_stream_keys_are_distinct_and_int32():
    from rapid_kernels.noise import STREAMS, stream_key

    for seed in (0, 1, 2**31 - 3, -5):
        keys = {stream_key(seed, f, s) for f in [*range(3000), *range(10**7 - 1000, 10**7 + 1000)]
                for s in range(7)}
        assert len(keys) == 5000 * 7  # injective in (frame, stage) for one seed
        assert all(-2**31 <= k < 2**31 for k in keys)
    assert stream_key(1, 5, 0) != stream_key(2, 5, 0)
    with pytest.raises(ValueError, match="stage"):
        stream_key(0, 0, STREAMS)


def test_noise_streams_do_not_repeat_across_frames_cameras_and_stages(device):
    """A batch of 4 VGA cameras (1.23 M pixels, past the old key's 1,000,003 stride): the
    depth noise of consecutive frames, the textureless stream and the depth stream, and
    cameras within a frame, are uncorrelated at every shift; the same (seed, frame)
    repeats exactly; frames past int32 of the old key (10^7) work."""
    from rapid_kernels.noise import NoiseParams, add_depth_noise, textureless_dropout

    n, h, w = 4, 480, 640
    depth = np.full((n, h, w), 5.0, np.float32)
    obj = np.zeros((n, h, w), np.int32)
    gauss = NoiseParams(p_drop=0.0, p_specular=0.0)

    def noise(frame, seed=1):
        return add_depth_noise(depth, obj, [0.0], params=gauss, seed=seed, frame=frame, device=device).reshape(-1) - 5.0

    a, b = noise(0), noise(1)
    off = 1000003  # the old key made frame 1 pixel t equal frame 0 pixel t + 1000003
    assert np.mean(a[off:] == b[: a.size - off]) < 1e-3
    limit = 0.01  # a copy over the old overlap would read 0.19; independent noise ~0.005
    assert max_shift_corr(a, b) < limit
    assert max_shift_corr(a[: h * w], a[3 * h * w:]) < limit  # camera 0 against camera 3
    assert max_shift_corr(noise(7), noise(0, seed=2)) < limit  # another seed
    np.testing.assert_array_equal(noise(0), a)  # deterministic
    big = noise(10**7)
    assert abs(big.std() - 0.025) < 0.001 and max_shift_corr(big, noise(10**7 + 1)) < limit
    # Stages: the textureless draws against the depth noise's first draws (|randn| is large
    # where its first uniform is small) of this frame and of frame + 7: the old textureless
    # offset 7,777,777 made it frame + 7's depth stream shifted by 777,756 (corr 0.20).
    tex = textureless_dropout(depth, np.zeros((n, h, w), np.float32), p_drop=0.5, seed=1, frame=0,
                              device=device).reshape(-1) > 0
    assert abs(tex.mean() - 0.5) < 0.01
    for f in (0, 7):
        assert max_shift_corr(np.abs(noise(f)), tex.astype(float)) < limit


def test_footprint_shares_match_a_box_reference(device):
    from rapid_kernels.noise import footprint_shares

    rng = np.random.default_rng(4)
    n, h, w, oh, ow = 2, 60, 80, 8, 16
    img = np.full((n, h, w), 100.0, np.float32)
    img[:, :, 37:] += rng.uniform(0, 120, (n, h, w - 37)).astype(np.float32)  # textured from column 37
    depth = np.where(rng.random((n, h, w)) < 0.8, 3.0, 0.0).astype(np.float32)
    obj = rng.integers(-3, 3, (n, h, w)).astype(np.int32)  # ids -3..2; -2, -3: moving obstacles
    metallic = np.array([0.1, 0.9, 0.75])
    tex, spec = footprint_shares(depth, obj, metallic, img, (oh, ow), device=device)
    gy, gx = np.gradient(img, axis=(1, 2))
    flat = np.hypot(gx, gy) < 5.0
    shiny = (obj >= 0) & (metallic[np.clip(obj, 0, None)] > 0.7)
    valid = depth > 0
    for c in range(n):
        for y in range(oh):
            for x in range(ow):
                box = (c, slice(y * h // oh, (y + 1) * h // oh), slice(x * w // ow, (x + 1) * w // ow))
                k = max(valid[box].sum(), 1)
                assert tex[c, y, x] == pytest.approx((flat & valid)[box].sum() / k, abs=1e-6)
                assert spec[c, y, x] == pytest.approx((shiny & valid)[box].sum() / k, abs=1e-6)
    assert (tex[:, :, :7] == 1).all() and (tex[:, :, 8:] < 0.3).all() and 0.1 < tex[:, :, 7].mean() < 0.9
    # At the source resolution the footprint is the pixel: the shares are the masks.
    tex1, spec1 = footprint_shares(depth, obj, metallic, img, (h, w), device=device)
    np.testing.assert_array_equal(tex1, (flat & valid).astype(np.float32))
    np.testing.assert_array_equal(spec1, (shiny & valid).astype(np.float32))


def test_noise_model_rates_follow_the_shares(device):
    from rapid_kernels.noise import NoiseParams, apply_noise_model

    n, s = 4, 128
    depth = np.full((n, s, s), 4.0, np.float32)
    share = np.zeros_like(depth)
    share[:, :, s // 2:] = 1.0
    share[:, : s // 2, : s // 2] = 0.5
    p = NoiseParams(p_drop=0.0, p_specular=0.3)
    spec = apply_noise_model(depth, np.zeros_like(depth), share, params=p, p_textureless=0.0, seed=3, frame=1,
                             device=device)
    tex = apply_noise_model(depth, share, np.zeros_like(depth), params=NoiseParams(p_drop=0.0, p_specular=0.0),
                            p_textureless=0.1, seed=3, frame=1, device=device)
    for out, prob in ((spec, 0.3), (tex, 0.1)):
        for sel, k in ((share == 1, 1.0), (share == 0.5, 0.5), (share == 0, 0.0)):
            assert abs((out[sel] == 0).mean() - prob * k) < 0.01, (prob, k)
    valid = spec > 0
    assert abs(spec[valid].std() - 0.024) < 0.0012 and abs(spec[valid].mean() - 4.0) < 0.001
    both = apply_noise_model(depth, share, share, params=NoiseParams(), p_textureless=0.1, seed=3, frame=1,
                             device=device)
    assert abs((both[share == 1] == 0).mean() - (1 - 0.95 * 0.7 * 0.9)) < 0.01
    np.testing.assert_array_equal(both, apply_noise_model(depth, share, share, p_textureless=0.1, seed=3, frame=1,
                                                          device=device))
