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


def test_image_noise_streams_of_eyes_and_frames_are_independent(device):
    """4 VGA cameras (1.23 M pixels): the old key frame * 1000003 + t, with the camera
    passing frames 2k and 2k + 1 for the eyes, made camera c's right-eye noise camera c +
    3's left-eye noise. Now left, right and RGB (eye 0, 1, 2) and consecutive frames are
    uncorrelated at every shift, and (seed, frame, eye) repeats exactly."""
    from rapid_kernels.stereo import add_image_noise

    n, h, w = 4, 480, 640
    img = np.full((n, h, w), 100.0, np.float32)

    def noise(frame, eye, seed=3):
        return add_image_noise(img, 1e4, seed=seed, frame=frame, eye=eye, device=device).reshape(-1) - 100.0

    def max_shift_corr(a, b):  # as in test_kernels_depth: ~0.005 for independent noise
        a = (a - a.mean()) / a.std()
        b = (b - b.mean()) / b.std()
        m = 1 << (2 * a.size - 1).bit_length()
        return np.abs(np.fft.irfft(np.fft.rfft(a, m) * np.conj(np.fft.rfft(b, m)), m)).max() / a.size

    left, right = noise(5, 0), noise(5, 1)
    off = 1000003
    assert np.mean(right[: left.size - off] == left[off:]) < 1e-3
    for a, b in ((left, right), (left, noise(5, 2)), (left, noise(6, 0)), (right, noise(6, 0)),
                 (left, noise(5, 0, seed=4))):
        assert max_shift_corr(a, b) < 0.01
    np.testing.assert_array_equal(noise(5, 0), left)
    with pytest.raises(ValueError, match="eye"):
        add_image_noise(img[:1, :4, :4], 1e4, eye=3, device=device)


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


# ---- moving obstacles and the rolling shutter ---------------------------------------------
def test_moving_sphere_in_both_eyes_at_its_depth_and_texture_moves_with_it(device):
    from sensor_cases import CAM_Z, sphere_depth

    intr = Intrinsics.from_fov(128, 96, 72.0)
    b = 0.075
    wall = StereoRenderer([BOX], [[8.05, 0.0, CAM_Z]], [[0, 0, 0, 1.0]], [[0.05, 20, 20, 0]], [0], [0.6], [1234],
                          intr, device=device)
    cam = np.array([0.0, 0.0, CAM_Z])
    q = optical_quat_from_yaw([0.0])
    for centre in ([2.0, 0.0, CAM_Z], [2.4, 0.3, CAM_Z - 0.1]):  # the obstacle at two times
        fr = wall.render([cam], q, dyn_kind=[SPHERE], dyn_pos=[centre], dyn_size=[[0.4] * 3], ambient=1.0)
        for eye, depth, ox in (("left", fr.depth[0], 0.0), ("right", fr.right_depth[0], b)):
            ref = sphere_depth(intr, cam + np.array([0.0, -ox, 0.0]), centre, 0.4)  # optical +x is world -y
            on = ref > 0
            np.testing.assert_allclose(depth[on], ref[on], atol=1e-4, err_msg=eye)  # rim pixels included
            assert np.allclose(depth[~on], 8.0, atol=0.05)  # the wall behind, where the sphere is not
        assert (fr.objects[0] == -2).sum() == (sphere_depth(intr, cam, centre, 0.4) > 0).sum()
        sph = fr.objects[0] == -2
        assert fr.left[0][sph].std() > 5.0  # textured: SGM has something to match
        # Disparity: the sphere's silhouette shifts by about f b / z between the eyes.
        rsph = fr.right_depth[0] < 7.0
        shift = np.argwhere(sph)[:, 1].mean() - np.argwhere(rsph)[:, 1].mean()
        zc = np.linalg.norm(np.array(centre) - cam)
        assert abs(shift - intr.fx * b / zc) < 0.15 * intr.fx * b / zc
    # The texture is fixed in the obstacle's frame: move camera and obstacle by the same step
    # and the sphere's pixels do not change (the wall's texture stays put, so skip it).
    d = np.array([0.3, -0.2, 0.1])
    a = wall.render([cam], q, right=False, dyn_kind=[SPHERE], dyn_pos=[[2.0, 0, CAM_Z]], dyn_size=[[0.4] * 3])
    c = wall.render([cam + d], q, right=False, dyn_kind=[SPHERE], dyn_pos=[np.array([2.0, 0, CAM_Z]) + d],
                    dyn_size=[[0.4] * 3])
    sph = (a.objects[0] == -2) & (c.objects[0] == -2)
    assert sph.sum() > 500
    np.testing.assert_allclose(c.left[0][sph], a.left[0][sph], atol=0.05)
    # A box obstacle and its material: albedo scales the image, moving obstacle = hit id -2 - k.
    fb = wall.render([cam], q, right=False, dyn_kind=[SPHERE, BOX], dyn_pos=[[2.0, 0.8, CAM_Z], [3.0, -0.8, CAM_Z]],
                     dyn_size=[[0.3] * 3, [0.2, 0.3, 0.4]], dyn_material=dict(albedo=[0.3, 0.9]), ambient=1.0)
    box = fb.objects[0] == -3
    assert box.any() and (fb.objects[0] == -2).any()
    np.testing.assert_allclose(fb.depth[0][box].min(), 2.8 * np.ones(1), atol=1e-4)  # its face at x = 2.8
    assert fb.left[0][box].mean() > 2.0 * fb.left[0][fb.objects[0] == -2].mean()
    with pytest.raises(ValueError, match="dyn_material"):
        wall.render([cam], q, dyn_kind=[SPHERE], dyn_pos=[[2, 0, CAM_Z]], dyn_size=[[0.3] * 3],
                    dyn_material=dict(colour=1.0))


def test_rolling_shutter_edge_rows_shift_linearly_in_both_eyes(device):
    from sensor_cases import CAM_Z, edge_scene, near_columns

    intr = Intrinsics.from_fov(160, 120, 72.0)
    b, D = 0.075, 8
    z_near = intr.fx * b / D  # a whole-pixel disparity on the near wall
    kind, pos, quat, params, obj = edge_scene(z_near, 3.0)
    r = StereoRenderer(kind, pos, quat, params, obj, [0.7, 0.5], [1234, 4321], intr, device=device)
    q = optical_quat_from_yaw([0.0])
    p0 = np.array([0.0, 0.0, CAM_Z])
    s = 0.2  # metres along optical +x (world -y) during the read-out: f s / z_near = 21 px
    p1 = p0 + np.array([0.0, -s, 0.0])
    fr = r.render([p0], q, cam_pos_end=[p1], cam_quat_end=q, ambient=1.0)
    rows = np.arange(intr.height)
    cam_x = s * rows / (intr.height - 1)
    for depth, ox in ((fr.depth[0], 0.0), (fr.right_depth[0], b)):
        got = (np.abs(depth - z_near) < 1e-3).sum(axis=1)  # pixels on the near wall's face
        want = near_columns(intr, z_near, cam_x + ox)
        assert np.abs(got - want).max() <= 1 and (got != want).mean() < 0.05
        slope = np.polyfit(rows, got, 1)[0]
        assert abs(slope - (-intr.fx * s / z_near / (intr.height - 1))) < 0.02 * abs(slope)
    # Both eyes were read at the same row times: on the near wall, each right row is its left
    # row shifted by exactly the disparity D, whatever the rolling-shutter displacement.
    nl = near_columns(intr, z_near, cam_x + b)  # columns where both eyes see the near wall
    for v in range(0, intr.height, 7):
        m = nl[v] - 2
        np.testing.assert_allclose(fr.right[0][v, :m], fr.left[0][v, D:D + m], atol=0.5)
    # A global shutter keeps the edge straight.
    g = r.render([p0], q, ambient=1.0)
    assert len(set(((g.depth[0] > 0) & (g.depth[0] < 2.0)).sum(axis=1))) == 1


def test_rolling_shutter_right_eye_rows_follow_the_rotated_baseline(device):
    from scipy.spatial.transform import Rotation, Slerp

    from rapid_kernels.shapes import quat_to_matrix
    from sensor_cases import CAM_Z, edge_scene

    intr = Intrinsics.from_fov(48, 36, 72.0)
    r = StereoRenderer(*edge_scene(1.2, 3.0), [0.7, 0.5], [1234, 4321], intr, device=device)
    p0, p1 = np.array([0.0, 0.1, CAM_Z]), np.array([0.1, -0.2, CAM_Z + 0.05])
    q0, q1 = optical_quat_from_yaw([0.1])[0], optical_quat_from_yaw([-0.3])[0]  # a fast yaw over the read-out
    fr = r.render([p0], [q0], cam_pos_end=[p1], cam_quat_end=[q1])
    slerp = Slerp([0, 1], Rotation.from_quat([q0, q1]))
    for row in (0, 9, 20, 35):
        a = row / 35
        qa = slerp([a]).as_quat()
        pa = p0 * (1 - a) + p1 * a
        st = r.render([pa], qa)  # a global-shutter pair from this row's pose
        np.testing.assert_allclose(fr.depth[0, row], st.depth[0, row], atol=2e-4)
        np.testing.assert_allclose(fr.right_depth[0, row], st.right_depth[0, row], atol=2e-4)
        np.testing.assert_allclose(fr.right[0, row], st.right[0, row], atol=0.5)
        # The right eye sits one baseline along this row's own optical x.
        right = r.depth.render([pa + quat_to_matrix(qa)[:, :, 0] * 0.075], qa)[0]
        np.testing.assert_allclose(fr.right_depth[0, row], right[0, row], atol=2e-4)


@pytest.mark.parametrize("shape", [(3, 48, 64), (2, 1, 5), (1, 480, 640)])
def test_positive_share_counts_like_numpy(device, shape):
    import warp as wp

    from rapid_kernels.imageops import positive_counts

    rng = np.random.default_rng(sum(shape))
    img = np.where(rng.random(shape) < 0.37, rng.uniform(0.1, 9.0, shape), 0.0).astype(np.float32)
    img[0, 0, 0] = -1.0  # negative: not a return
    counts, per = positive_counts(wp.array(img, dtype=float, device=device), device)
    got = counts.numpy().astype(np.float64) / per
    np.testing.assert_allclose(got, (img > 0).reshape(shape[0], -1).mean(axis=1), rtol=0, atol=1e-12)


# ---- the IR dot projector (active stereo) ---------------------------------------------------
def test_ir_dot_pattern_matches_numpy_reference(device):
    import warp as wp

    from rapid_kernels.stereo import DOT_FILL, ir_dots, ir_dots_reference

    @wp.kernel
    def pattern(a: wp.array(dtype=float), b: wp.array(dtype=float), out: wp.array(dtype=float)):
        t = wp.tid()
        out[t] = ir_dots(a[t], b[t])

    rng = np.random.default_rng(0)
    a, b = (rng.uniform(-300, 300, 200000).astype(np.float32) for _ in range(2))
    out = wp.zeros(a.size, dtype=float, device=device)
    wp.launch(pattern, dim=a.size, inputs=[wp.array(a, device=device), wp.array(b, device=device)], outputs=[out],
              device=device)
    ref = ir_dots_reference(a.astype(np.float64), b.astype(np.float64))
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-5)
    # Dots in about DOT_FILL of the cells: the pattern's mean is fill * 2 pi sigma^2 (0.126).
    assert abs(ref.mean() - DOT_FILL * 2 * np.pi * 0.2**2) < 0.01 and 0.05 < (ref > 0.5).mean() < 0.15


def test_ir_dots_light_the_surface_as_the_projector_sees_it_in_both_eyes(device):
    """A texture-free wall in ambient light: each grey pixel gains albedo * g cos / r^2 *
    pattern, the pattern read at the pixel's surface point from the projector half a
    baseline right of the left eye; the right eye sees the same dots one disparity over;
    RGB (IR-cut filter) and a projector of 0 see none."""
    from rapid_kernels.stereo import DOT_PITCH, ir_dots_reference

    intr = Intrinsics.from_fov(256, 192, 72.0)
    D = 6
    z = intr.fx * 0.075 / D
    r = StereoRenderer([BOX], [[z + 0.05, 0.0, 1.5]], [[0, 0, 0, 1.0]], [[0.05, 20, 20, 0]], [0], [0.5], [3],
                       intr, tex_contrast=0.0, shading="lambert", device=device)
    q = optical_quat_from_yaw([0.0])
    g = 3.0  # relative irradiance at 1 m (m^2): dots of up to 80 grey levels at this 2.2 m wall
    fr = r.render([[0.0, 0.0, 1.5]], q, rgb=True, ambient=1.0, ir_dots=g)
    off = r.render([[0.0, 0.0, 1.5]], q, rgb=True, ambient=1.0)
    np.testing.assert_allclose(off.left[0], 127.5, atol=1e-3)
    np.testing.assert_array_equal(fr.rgb, off.rgb)
    # Reference: surface points of the left pixels (optical +x = world -y, +y = world -z).
    cam = np.array([0.0, 0.0, 1.5])
    x = cam + intr.rays()[..., [2, 0, 1]] * np.array([1.0, -1.0, -1.0]) * z
    prj = cam + np.array([0.0, -0.0375, 0.0])
    d = x - prj
    r2 = np.sum(d * d, -1)
    cos = d[..., 0] / np.sqrt(r2)  # the wall's normal is -x, towards the projector
    opt = np.stack([-d[..., 1], -d[..., 2], d[..., 0]], -1)
    pat = ir_dots_reference(opt[..., 0] / (opt[..., 2] * DOT_PITCH), opt[..., 1] / (opt[..., 2] * DOT_PITCH))
    want = 255.0 * np.clip(0.5 + 0.5 * g * cos / r2 * pat, 0, 1)
    np.testing.assert_allclose(fr.left[0], want, atol=0.05)
    assert fr.left[0].std() > 10.0
    np.testing.assert_allclose(fr.right[0][:, : 256 - D], fr.left[0][:, D:], atol=0.05)
