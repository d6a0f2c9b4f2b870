"""SGM on stereo pairs rendered from known geometry, against ground truth and OpenCV."""

import cv2
import numpy as np
import pytest

from rapid_app.scenes import generate_scene
from rapid_app.scenes.startgoal import free_camera_poses
from rapid_kernels.camera import Intrinsics
from rapid_kernels.sgm import LAYOUTS, Sgm, SgmParams, disparity_to_depth, sgm_reference
from rapid_kernels.stereo import StereoRenderer

INTR = Intrinsics.from_fov(160, 120, 72.0)


def pairs(family, device, n=3, seed=1):
    sc = generate_scene(family, 2)
    r = StereoRenderer.for_scene(sc, INTR, device=device)
    cams, quat = free_camera_poses(sc, n, seed=seed, device=device)
    L, R, D = r.render_pair(cams, quat)
    gt = np.where(D > 0, INTR.fx * 0.075 / np.maximum(D, 1e-6), -1.0)
    return L, R, gt


@pytest.mark.parametrize("family", ["forest", "warehouse"])
def test_sgm_against_ground_truth_and_opencv(device, family):
    L, R, gt = pairs(family, device)
    disp = Sgm(len(L), 120, 160, device=device).disparity(L, R)
    cv = cv2.StereoSGBM_create(minDisparity=0, numDisparities=64, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
                               disp12MaxDiff=1, uniquenessRatio=0, mode=cv2.STEREO_SGBM_MODE_HH)
    bad_ours = bad_cv = total = 0
    for c in range(len(L)):
        cvd = cv.compute(L[c].astype(np.uint8), R[c].astype(np.uint8)).astype(np.float32) / 16.0
        ok = (gt[c] > 0) & (gt[c] < 63)
        ok[:, :64] = False  # OpenCV leaves the first num_disp columns invalid
        bad_ours += (ok & ((disp[c] < 0) | (np.abs(disp[c] - gt[c]) > 1.0))).sum()
        bad_cv += (ok & ((cvd < 0) | (np.abs(cvd - gt[c]) > 1.0))).sum()
        total += ok.sum()
    rate_ours, rate_cv = bad_ours / total, bad_cv / total
    print(f"{family}: bad-pixel rate (>1 px or invalid) ours {rate_ours:.4f}, OpenCV {rate_cv:.4f}")
    assert total > 10000
    assert rate_ours < 0.05 and rate_ours <= rate_cv + 0.005


def test_disparity_to_depth_median_clip_and_downsample(device):
    fx, b = 100.0, 0.075
    d = np.full((1, 40, 60), 5.0, np.float32)
    d[0, 10, 10] = 30.0  # a speckle: the median removes it
    d[0, 30:, :] = -1.0  # invalid rows
    z = disparity_to_depth(d, fx, b, out_size=None, device=device)[0]
    assert z[10, 10] == pytest.approx(fx * b / 5.0, rel=1e-5)
    assert (z[31:, :] == 0).all() and z[5, 5] == pytest.approx(1.5, rel=1e-5)
    far = disparity_to_depth(np.full((1, 8, 8), 0.2, np.float32), fx, b, out_size=None, device=device)
    assert (far == 0).all()  # 37.5 m: beyond max_range
    # Downsampling a fully valid field equals OpenCV's bilinear resize.
    rng = np.random.default_rng(0)
    field = rng.uniform(1.0, 2.0, (1, 48, 64)).astype(np.float32)
    disp = fx * b / field
    small = disparity_to_depth(disp, fx, b, out_size=16, device=device)[0]
    full = disparity_to_depth(disp, fx, b, out_size=None, device=device)[0]
    ref = cv2.resize(full, (16, 16), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(small, ref, atol=1e-3)


def _check_stages(sgm, ref):
    # Integer stages must be bitwise equal; the subpixel step is one float division on
    # both sides (same operands), so equal to float32 rounding.
    np.testing.assert_array_equal(sgm.cl.numpy()[:len(ref["cost"])], ref["census_left"])
    np.testing.assert_array_equal(sgm.cr.numpy()[:len(ref["cost"])], ref["census_right"])
    vol = sgm.volumes(len(ref["cost"]))
    assert ("cost" in vol) == sgm.cost_volume
    for key in vol:
        np.testing.assert_array_equal(vol[key], ref[key], err_msg=f"{sgm.layout} {key}")
    np.testing.assert_allclose(sgm.dl.numpy(), ref["wta"], rtol=0, atol=1e-5)


@pytest.mark.parametrize("layout,cost_volume", [(lay, cv) for lay in LAYOUTS for cv in (True, False)])
@pytest.mark.parametrize("nd,h,w,uniq,seed", [(8, 12, 20, 0.0, 0), (16, 21, 30, 0.1, 1), (64, 30, 80, 0.0, 2),
                                              (8, 40, 33, 0.0, 3)])
def test_sgm_stages_equal_numpy_reference(device, nd, h, w, uniq, seed, layout, cost_volume):
    """Every stage (census, cost, 8 path volumes, S, WTA + subpixel, LR) against the
    numpy reference on fresh random pairs: a textured image shifted by a few pixels plus noise."""
    rng = np.random.default_rng(seed)
    L = rng.uniform(0, 255, (2, h, w)).astype(np.float32)
    R = np.roll(L, -rng.integers(1, min(nd, 6)), axis=2) + rng.normal(0, 8, L.shape).astype(np.float32)
    params = SgmParams(num_disp=nd, uniqueness=uniq)
    sgm = Sgm(2, h, w, params=params, device=device, layout=layout, cost_volume=cost_volume)
    disp = sgm.disparity(L, R)
    ref = sgm_reference(L, R, params)
    _check_stages(sgm, ref)
    np.testing.assert_allclose(disp, ref["disp"], rtol=0, atol=1e-5)
    assert (disp >= 0).mean() > 0.5  # the check is not vacuous


def test_sgm_rendered_pair_equals_reference_and_chunks_agree(device):
    """A rendered 160x120 pair at the default 64 disparities equals the reference, and
    processing pairs in chunks of 2 gives the same disparities as one batch."""
    L, R, _ = pairs("forest", device, n=3)
    ref = sgm_reference(L[:1], R[:1])
    one = Sgm(1, 120, 160, device=device)
    d1 = one.disparity(L[:1], R[:1])
    _check_stages(one, ref)
    np.testing.assert_allclose(d1, ref["disp"], rtol=0, atol=1e-5)
    full = Sgm(3, 120, 160, device=device).disparity(L, R)
    chunked = Sgm(3, 120, 160, device=device, chunk=2)
    assert chunked.chunk == 2
    np.testing.assert_array_equal(chunked.disparity(L, R), full)
    np.testing.assert_array_equal(full[:1], d1)
    other = "pixel" if one.layout == "planar" else "planar"  # the other layout, chunked: same bits
    np.testing.assert_array_equal(Sgm(3, 120, 160, device=device, chunk=2, layout=other).disparity(L, R), full)
    # the other code generation (unrolled disparity loops on the CPU, rolled on CUDA), and
    # costs on the fly: same bits
    unroll = not str(device).startswith("cuda")
    np.testing.assert_array_equal(Sgm(3, 120, 160, device=device, unroll=unroll, cost_volume=False).disparity(L, R),
                                  full)


@pytest.mark.parametrize("nd,cost_volume", [(10, False), (10, True), (64, False)])
def test_sgm_planar_words_odd_sizes_and_unrolled_steps(device, nd, cost_volume):
    """The planar layout packs 4 disparities a word: nd = 10 leaves a partial last word,
    61 x 83 ends the transposes in partial tiles, and the unrolled step (CUDA's code, here
    on every device) takes the census step per disparity as a compile-time constant (1 and
    H). Every stage equals the reference, for the pair at the chunk's start and the one
    after it (the right census' front padding and the pair offsets)."""
    L, R, _ = pairs("warehouse", device, n=2, seed=3)
    Ls, Rs = np.ascontiguousarray(L[:, 20:81, 30:113]), np.ascontiguousarray(R[:, 20:81, 30:113])
    params = SgmParams(num_disp=nd)
    ref = sgm_reference(Ls, Rs, params)
    for unroll in (True, False):
        sgm = Sgm(2, 61, 83, params=params, device=device, layout="planar", cost_volume=cost_volume, unroll=unroll)
        d = sgm.disparity(Ls, Rs)
        _check_stages(sgm, ref)
        np.testing.assert_allclose(d, ref["disp"], rtol=0, atol=1e-5)
        assert (d >= 0).mean() > 0.3


def test_sgm_rejects_penalties_that_overflow_uint8():
    with pytest.raises(ValueError, match="P2"):
        Sgm(1, 8, 8, params=SgmParams(p2=32 * 3 * 5**2 * 4))


def test_sgm_refuses_a_stored_cost_volume_past_int32_strides():
    # 2048 x 2048 x 64 disparities: 2^28 cells a volume, under the 2^30 of one volume, but
    # the stored-cost pass's 8 path volumes would have a 2^31-byte first stride (Warp keeps
    # int32 strides and truncates). Refused before anything is allocated; on the fly it fits.
    with pytest.raises(ValueError, match="cost_volume=False"):
        Sgm(1, 2048, 2048, params=SgmParams(num_disp=64), cost_volume=True)
    with pytest.raises(ValueError, match="over 2\\^30 cells"):
        Sgm(1, 4096, 4096, params=SgmParams(num_disp=64), cost_volume=False)
