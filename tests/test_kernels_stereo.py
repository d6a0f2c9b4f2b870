"""Stereo intensity rendering: texture fixed on the surface, disparity f b / z between eyes."""

import numpy as np
import pytest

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


# ---- material shading (PBR: Lambert x (1 - metallic) + GGX), RGB -------------------------
SUN = np.array([-0.5, 0.35, 0.8])  # towards the sun; lights the wall's camera-facing side


def _two_object_scene(intr, device, *, albedo=(0.6, 0.8), metallic=(0.1, 0.8), **kw):
    """A wall whose face is x = 4 m (normal -x) and a sphere (r 0.5 m) at (2.5, 0.4, 1.5)."""
    return StereoRenderer([BOX, SPHERE], [[4.05, 0.0, 1.5], [2.5, 0.4, 1.5]], [[0, 0, 0, 1.0]] * 2,
                          [[0.05, 3.0, 3.0, 0], [0.5, 0, 0, 0]], [0, 1], list(albedo), [1234, 99], intr,
                          roughness=[0.7, 0.25], metallic=list(metallic), tint=[[0.9, 0.5, 0.2], [0.2, 0.4, 0.9]],
                          device=device, **kw)


def _geometry(intr, cam, depth, obj):
    """World hit points, unit normals (analytic: wall -x, sphere radial) and unit view vectors."""
    x = cam + intr.rays()[..., [2, 0, 1]] * np.array([1.0, -1.0, -1.0]) * depth[..., None]  # optical -> world (yaw 0)
    n = np.where((obj == 0)[..., None], np.array([-1.0, 0.0, 0.0]), x - np.array([2.5, 0.4, 1.5]))
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    v = cam - x
    return x, n, v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("shading", ["pbr", "lambert"])
def test_material_shading_and_rgb_match_numpy_reference(device, shading):
    from rapid_kernels.stereo import shade_reference

    intr = Intrinsics.from_fov(96, 72, 72.0)
    cam = np.array([0.0, 0.0, 1.5])
    q = optical_quat_from_yaw([0.0])
    # The texture factor per pixel: albedo 1, no metal, all-ambient light reads 255 * tex.
    tex = _two_object_scene(intr, device, albedo=(1.0, 1.0), metallic=(0.0, 0.0)).render(
        [cam], q, right=False, ambient=1.0).left[0] / 255.0
    r = _two_object_scene(intr, device, shading=shading)
    fog, haze, ambient = 0.05, 180.0, 0.3
    fr = r.render([cam], q, right=False, rgb=True, sun=SUN, ambient=ambient, fog=fog, haze=haze)
    depth, obj = fr.depth[0], fr.objects[0]
    assert set(np.unique(obj)) == {0, 1}
    _, n, v = _geometry(intr, cam, depth, obj)
    ok = (obj >= 0) & (np.sum(n * v, -1) > 0.1)  # away from grazing silhouettes
    alb, rough, metal = np.array([0.6, 0.8]), np.array([0.7, 0.25]), np.array([0.1, 0.8])
    tint = np.array([[0.9, 0.5, 0.2], [0.2, 0.4, 0.9]])
    o = np.maximum(obj, 0)
    att = np.exp(-fog * depth)
    sun = SUN / np.linalg.norm(SUN)

    def expect(base):
        rad = shade_reference(base, metal[o], rough[o], n, np.broadcast_to(sun, n.shape), v, ambient,
                              pbr=shading == "pbr")
        return 255.0 * np.clip(rad, 0.0, 1.0) * att + haze * (1.0 - att)

    grey = expect(alb[o] * tex)
    np.testing.assert_allclose(fr.left[0][ok], grey[ok], atol=0.3, rtol=2e-3)
    for ch in range(3):
        np.testing.assert_allclose(fr.rgb[0][..., ch][ok], expect(alb[o] * tint[o, ch] * tex)[ok], atol=0.3, rtol=2e-3)
    assert fr.rgb.shape == (1, 72, 96, 3)
    assert np.allclose(fr.rgb[0][obj < 0], haze)
    if shading == "pbr":  # the metal sphere shows a highlight a Lambert render lacks
        lam = _two_object_scene(intr, device, shading="lambert").render([cam], q, right=False, sun=SUN,
                                                                           ambient=ambient, fog=fog, haze=haze)
        assert (fr.left[0] - lam.left[0])[obj == 1].max() > 30.0


def test_eyes_agree_on_a_fronto_parallel_glossy_plane_after_the_disparity_shift(device):
    from rapid_kernels.stereo import shade_reference

    intr = Intrinsics.from_fov(128, 96, 72.0)
    D = 8
    z = intr.fx * 0.075 / D
    r = StereoRenderer([BOX], [[z + 0.05, 0.0, 1.5]], [[0, 0, 0, 1.0]], [[0.05, 20, 20, 0]], [0], [0.6], [1234],
                       intr, roughness=[0.6], metallic=[0.2], device=device)
    fr = r.render([[0.0, 0.0, 1.5]], optical_quat_from_yaw([0.0]), sun=SUN, ambient=0.3)
    left, right = fr.left[0], fr.right[0]
    # The texture and the diffuse term move with the disparity; the specular lobe follows the
    # 7.5 cm change of view direction only (5 deg at this 0.8 m wall): a grey level or two at most.
    diff = np.abs(right[:, : 128 - D] - left[:, D:])
    assert diff.max() < 3.0 and diff.mean() < 0.5
    assert left.std() > 5.0
    # Each eye also matches the reference exactly where its own view vectors are used: the
    # specular part differs between eyes, as it should (view-dependent).
    flat = r.render([[0.0, 0.0, 1.5]], optical_quat_from_yaw([0.0]), sun=SUN, ambient=0.3, right=False)
    assert np.array_equal(flat.left, fr.left)
    base = 0.6 * _two_object_texture_free(r, intr, device)
    sun = SUN / np.linalg.norm(SUN)
    for eye, img, ox in (("left", left, 0.0), ("right", right, 0.075)):
        cam = np.array([0.0, -ox, 1.5])  # optical +x is world -y at yaw 0
        x = cam + intr.rays()[..., [2, 0, 1]] * np.array([1.0, -1.0, -1.0]) * z
        v = cam - x
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
        n = np.broadcast_to([-1.0, 0.0, 0.0], v.shape)
        b = base if eye == "left" else np.roll(base, -D, axis=1)
        want = 255.0 * np.clip(shade_reference(b, 0.2, 0.6, n, np.broadcast_to(sun, v.shape), v, 0.3), 0, 1)
        cols = slice(0, 128 - D) if eye == "right" else slice(None)
        np.testing.assert_allclose(img[:, cols], want[:, cols], atol=0.3, rtol=2e-3)


def _two_object_texture_free(r, intr, device):
    """The left eye's texture factor of renderer r's scene (albedo 1, ambient 1)."""
    d = r.depth
    flat = StereoRenderer(d.kind.numpy(), d.pos.numpy(), d.rot.numpy(), d.params.numpy(), d.obj.numpy(), [1.0],
                          r.tex_seed.numpy(), intr, device=device)
    return flat.render([[0.0, 0.0, 1.5]], optical_quat_from_yaw([0.0]), right=False, ambient=1.0).left[0] / 255.0
