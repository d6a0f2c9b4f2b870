"""Stereo intensity rendering: texture fixed on the surface, disparity f b / z between eyes."""

import numpy as np

from rapid_kernels.camera import Intrinsics
from rapid_kernels.shapes import optical_quat_from_yaw
from rapid_kernels.stereo import StereoRenderer
from rapid_kernels.types import BOX, SPHERE


def test_right_eye_sees_the_left_image_shifted_by_the_disparity(device):
    intr = Intrinsics.from_fov(128, 96, 72.0)
    D = 8  # pixels: choose the wall distance so that f b / z is a whole number
    z = intr.fx * 0.075 / D
    # A fronto-parallel textured wall facing the camera (looking along +x).
    r = StereoRenderer([BOX], [[z + 0.05, 0.0, 1.5]], [[0, 0, 0, 1.0]], [[0.05, 20, 20, 0]], [0], [0.6], [1234],
                       intr, device=device)
    left, right, depth = r.render_pair([[0.0, 0.0, 1.5]], optical_quat_from_yaw([0.0]), ambient=1.0)
    np.testing.assert_allclose(depth[0], z, atol=1e-4)
    assert left[0].std() > 5.0  # textured, not flat
    # A surface point at left column u appears at right column u - D.
    np.testing.assert_allclose(right[0][:, : 128 - D], left[0][:, D:], atol=0.5)
    assert np.abs(right[0] - left[0]).mean() > 1.0


def test_texture_follows_the_object_and_fog_attenuates(device):
    intr = Intrinsics.from_fov(64, 48, 72.0)
    q = optical_quat_from_yaw([0.0])
    def render(x, fog):
        r = StereoRenderer([SPHERE], [[x, 0.0, 1.5]], [[0, 0, 0, 1.0]], [[0.8, 0, 0, 0]], [0], [0.7], [99], intr,
                           device=device)
        return r.render_pair([[0.0, 0.0, 1.5]], q, fog=fog, haze=180.0)
    a, _, da = render(3.0, 0.0)
    b, _, db = render(3.0, 0.3)
    hit = da[0] > 0
    att = np.exp(-0.3 * da[0][hit])
    np.testing.assert_allclose(b[0][hit], a[0][hit] * att + 180.0 * (1 - att), atol=0.05)
    # Move camera and sphere together: the image does not change (texture is on the object).
    r = StereoRenderer([SPHERE], [[4.0, 0.0, 1.5]], [[0, 0, 0, 1.0]], [[0.8, 0, 0, 0]], [0], [0.7], [99], intr,
                       device=device)
    c, _, _ = r.render_pair([[1.0, 0.0, 1.5]], q, haze=180.0)
    np.testing.assert_allclose(c[0], a[0], atol=0.05)
    assert (~hit).any() and np.allclose(a[0][~hit], 180.0)


def test_image_noise_grows_as_light_falls(device):
    from rapid_kernels.stereo import add_image_noise, image_noise_params
    img = np.full((1, 200, 200), 100.0, np.float32)
    for lux in (10000.0, 1000.0, 20.0):
        gain, read = image_noise_params(lux)
        out = add_image_noise(img, lux, seed=2, device=device)
        want = np.sqrt(gain * 100.0 + read * read)
        assert abs(out.std() - want) < 0.05 * want and abs(out.mean() - 100.0) < 0.1 * want
    assert image_noise_params(20.0)[0] > image_noise_params(1000.0)[0] > image_noise_params(10000.0)[0]
