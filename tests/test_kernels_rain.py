"""Rain streaks: off at intensity 0, more streaks with more rain, deterministic per seed,
the same drops in both eyes (shifted by their own disparity), hidden behind surfaces."""

import numpy as np
import pytest

from rapid_kernels.camera import Intrinsics
from rapid_kernels.rain import RainParams, add_rain, rain_keys, rain_keys_reference, sample_drops
from rapid_kernels.shapes import optical_quat_from_yaw
from rapid_kernels.stereo import StereoRenderer
from rapid_kernels.types import BOX

INTR = Intrinsics.from_fov(160, 120, 72.0)
Q = optical_quat_from_yaw([0.0, 1.0])


def _wall(device):
    return StereoRenderer([BOX], [[6.05, 0.0, 1.5]], [[0, 0, 0, 1.0]], [[0.05, 20, 20, 0]], [0], [0.5], [3], INTR,
                          device=device)


def test_no_rain_leaves_the_images_unchanged(device):
    r = _wall(device)
    cams = [[0.0, 0.0, 1.5], [0.0, 0.0, 1.5]]
    q = optical_quat_from_yaw([0.0, 0.0])
    a = r.render(cams, q, rgb=True)
    b = r.render(cams, q, rgb=True, rain=0.0, seed=5, frame=3)
    for x, y in ((a.left, b.left), (a.right, b.right), (a.rgb, b.rgb)):
        assert np.array_equal(x, y)
    img, col = add_rain(a.left, a.depth, q, 0.0, INTR, rgb=a.rgb, device=device)
    assert np.array_equal(img, a.left) and np.array_equal(col, a.rgb)
    img, _ = add_rain(a.left, a.depth, q, 0.7, INTR, params=RainParams(drops=0), device=device)
    assert np.array_equal(img, a.left)


def test_streak_share_grows_with_intensity_and_is_deterministic(device):
    img = np.full((2, 120, 160), 100.0, np.float32)
    depth = np.zeros_like(img)  # sky: nothing hides the drops
    shares, prev = [], None
    for rain in (0.1, 0.3, 0.6, 1.0):
        out, _ = add_rain(img, depth, Q, rain, INTR, seed=11, frame=4, device=device)
        streaked = out != 100.0
        shares.append(streaked.mean())
        if prev is not None:  # more rain adds drops, it does not move the earlier ones
            assert streaked[prev].all()
        prev = streaked
        again, _ = add_rain(img, depth, Q, rain, INTR, seed=11, frame=4, device=device)
        assert np.array_equal(out, again)
    print("streak pixel share at rain 0.1, 0.3, 0.6, 1.0:", np.round(shares, 4))
    assert all(a < b for a, b in zip(shares, shares[1:])) and 0.0 < shares[0] and shares[-1] < 0.5
    other, _ = add_rain(img, depth, Q, 0.6, INTR, seed=12, frame=4, device=device)
    later, _ = add_rain(img, depth, Q, 0.6, INTR, seed=11, frame=5, device=device)
    base, _ = add_rain(img, depth, Q, 0.6, INTR, seed=11, frame=4, device=device)
    assert not np.array_equal(other, base) and not np.array_equal(later, base)
    # Bright and dark streaks both occur, most are bright.
    assert (base > 100.0).sum() > (base < 100.0).sum() > 0


@pytest.mark.parametrize("eye_offset", [0.0, 0.075])
def test_streaks_match_the_numpy_reference(device, eye_offset):
    depth = np.zeros((2, 120, 160), np.float32)
    depth[:, :, :60] = 1.0  # a near surface on the left third hides the drops behind it
    drops = sample_drops(2, 0.5, INTR, seed=2, frame=1, device=device)
    dn = drops.numpy().copy()
    assert dn.shape == (2, 750, 4) and (dn[..., 2] >= 0.3).all() and (dn[..., 2] <= 3.0).all()
    keys = rain_keys(drops, depth, Q, INTR, eye_offset=eye_offset, device=device).numpy().reshape(2, 120, 160)
    ref = rain_keys_reference(dn, depth, Q, INTR, eye_offset=eye_offset)
    assert (ref > 0).mean() > 0.02
    assert (keys == ref).mean() > 0.999  # float32 vs float64 at pixel borders
    # Behind the near surface only drops nearer than 1 m show.
    near = rain_keys_reference(dn[:, dn[0, :, 2] < 1.0][:1], depth[:1], Q[:1], INTR, eye_offset=eye_offset)
    assert np.array_equal((ref[0, :, :60] > 0), (near[0, :, :60] > 0))


def test_each_eye_sees_the_same_drop_shifted_by_its_disparity(device):
    z = 1.1
    drop = np.array([[[0.0, -0.2, z, 0.3]]], np.float32)  # one bright drop near the image centre
    p = RainParams()
    depth = np.zeros((1, 120, 160), np.float32)
    q = optical_quat_from_yaw([0.0])
    kl = rain_keys(drop, depth, q, INTR, eye_offset=0.0, params=p, device=device).numpy().reshape(120, 160)
    kr = rain_keys(drop, depth, q, INTR, eye_offset=0.075, params=p, device=device).numpy().reshape(120, 160)
    vl, ul = np.nonzero(kl)
    vr, ur = np.nonzero(kr)
    assert len(ul) > 3  # a streak, not a dot
    np.testing.assert_array_equal(np.unique(vl), np.unique(vr))  # the same rows (it falls straight down)
    shift = INTR.fx * 0.075 / z
    assert abs(np.mean(ul) - np.mean(ur) - shift) <= 1.0
