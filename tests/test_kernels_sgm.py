"""SGM on stereo pairs rendered from known geometry, against ground truth and OpenCV."""

import warnings

import cv2
import numpy as np
import pytest

from rapid_app.scenes import generate_scene
from rapid_app.scenes.startgoal import free_camera_poses
from rapid_kernels.camera import Intrinsics
import warp as wp

from rapid_kernels import sgm as sgm_module
from rapid_kernels.sgm import (AD_LEVEL_MAX, CENSUS_MAX, COSTS, LAYOUTS, Sgm, SgmParams, ad_levels, ad_words,
                               disparity_to_depth, median_disparity, sgm_reference)
from rapid_kernels.stereo import StereoRenderer, add_image_noise

INTR = Intrinsics.from_fov(160, 120, 72.0)
VGA = Intrinsics.from_fov(640, 480, 72.0)


def pairs(family, device, n=3, seed=1, intr=INTR):
    sc = generate_scene(family, 2)
    r = StereoRenderer.for_scene(sc, intr, device=device)
    cams, quat = free_camera_poses(sc, n, seed=seed, device=device)
    L, R, D = r.render_pair(cams, quat)
    gt = np.where(D > 0, intr.fx * 0.075 / np.maximum(D, 1e-6), -1.0)
    return L, R, gt


def bad_pixel_rate(disp, gt):
    """Share of the pixels with ground truth in 0-63 px, columns >= 64 (OpenCV leaves the
    first num_disp columns invalid), that are invalid or over 1 px off: invalid pixels
    count as bad for both matchers."""
    ok = (gt > 0) & (gt < 63)
    ok[..., :64] = False
    return (ok & ((disp < 0) | (np.abs(disp - gt) > 1.0))).sum() / ok.sum(), ok.sum()


def opencv_disparity(L, R):
    """cv2.StereoSGBM with the spec's P1, P2, 5x5 block, 64 disparities, 8 paths (HH), 1 px
    LR check (disp12MaxDiff), no uniqueness test; on the images rounded to uint8 (our
    SGM takes the float images). Its compute() ends with a 3x3 median (medianBlur)."""
    cv = cv2.StereoSGBM_create(minDisparity=0, numDisparities=64, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
                               disp12MaxDiff=1, uniquenessRatio=0, mode=cv2.STEREO_SGBM_MODE_HH)
    def u8(a):
        return np.clip(np.rint(a), 0, 255).astype(np.uint8)

    return np.stack([cv.compute(u8(L[c]), u8(R[c])).astype(np.float32) / 16.0 for c in range(len(L))])


def noisy_rows(L, R, family, device):
    """(name, left, right) of the accuracy rows: noise-free, and with the camera's image
    noise (add_image_noise, as DepthCamera applies it, distinct streams for the two eyes)
    at the scene's own light and at 50 lux."""
    lux = float(generate_scene(family, 2).appearance["illuminance_lux"])
    out = [("noise-free", L, R)]
    for name, light in (("own light", lux), ("50 lux", 50.0)):
        out.append((name, add_image_noise(L, light, seed=0, frame=0, device=device),
                    add_image_noise(R, light, seed=0, frame=1, device=device)))
    return out


@pytest.mark.parametrize("family", ["forest", "warehouse"])
@pytest.mark.parametrize("cost", COSTS)
def test_sgm_against_ground_truth_and_opencv_on_noisy_vga(device, family, cost):
    """640x480 pairs rendered from the scene, noise-free and with the camera's image noise
    at the scene's own light and at 50 lux (noisy_rows): our bad-pixel rate, after the
    spec's 3x3 median (median_disparity; OpenCV's output has its own), is no worse than
    OpenCV StereoSGBM's with the same P1, P2, block and range, with either matching cost.
    No tolerance: on these pairs ours is 0.3-9.6 points better with the census, 0.26-10.7
    with ad_census (docs/sensors.md); the noise is seeded, so the rates are deterministic
    for a given noise stream."""
    L, R, gt = pairs(family, device, n=2, intr=VGA)
    sgm = Sgm(len(L), 480, 640, params=SgmParams(cost=cost), device=device)
    rates = {}
    for name, left, right in noisy_rows(L, R, family, device):
        raw = sgm.disparity(left, right)
        ours = median_disparity(raw, device=device)
        (rate_ours, total), (rate_cv, _) = bad_pixel_rate(ours, gt), bad_pixel_rate(opencv_disparity(left, right), gt)
        rates[name] = (rate_ours, rate_cv)
        print(f"{cost} {family} {name}: bad-pixel rate (>1 px or invalid) ours {rate_ours:.4f} (before the median "
              f"{bad_pixel_rate(raw, gt)[0]:.4f}), OpenCV {rate_cv:.4f}")
        assert total > 100000
        assert rate_ours <= rate_cv, name
    assert rates["noise-free"][0] < 0.05


# Small-image rows where ours is still worse than OpenCV (measured on the CPU, 2026-12-21;
# ad_census re-measured with its integer AD term of quantised box sums; docs/sensors.md
# "SGM at small images"), each with the most it may lose (bad-pixel points, about 1.5x
# what it loses now); every other row must be no worse than OpenCV. The extra bad pixels
# lie within 3 px of depth edges (the census' 11 x 11 support).
SMALL_WORSE = {
    ("census", 320, "forest", "noise-free"): 0.15,  # 0.34 vs 0.25 %
    ("census", 320, "forest", "own light"): 0.15,  # 0.41 vs 0.30
    ("census", 160, "warehouse", "noise-free"): 0.6,  # 2.76 vs 2.37
    ("census", 160, "warehouse", "own light"): 0.6,  # 3.06 vs 2.66
    ("census", 160, "warehouse", "50 lux"): 1.1,  # 4.65 vs 3.91
    ("ad_census", 320, "forest", "noise-free"): 0.1,  # 0.310 vs 0.248
    ("ad_census", 320, "forest", "own light"): 0.08,  # 0.350 vs 0.299
    ("ad_census", 160, "warehouse", "50 lux"): 0.02,  # 3.917 vs 3.905 (the float AD term had 3.78)
}


@pytest.mark.parametrize("family", ["forest", "warehouse"])
@pytest.mark.parametrize("width,height", [(320, 240), (160, 120)])
def test_sgm_costs_against_opencv_at_small_images(device, width, height, family):
    """The noisy rows (noisy_rows) of 3 pairs at 320x240 and 160x120 with both matching
    costs: ad_census (census + the AD term on the quantised box sums) is no worse than the
    census on every row, and each cost is no worse than OpenCV StereoSGBM except on the
    rows SMALL_WORSE lists, where it may lose at most that many points (ad_census: 3 of
    the 12 rows, the census: 5)."""
    intr = Intrinsics.from_fov(width, height, 72.0)
    L, R, gt = pairs(family, device, n=3, intr=intr)
    sgms = {c: Sgm(len(L), height, width, params=SgmParams(cost=c), device=device) for c in COSTS}
    for name, left, right in noisy_rows(L, R, family, device):
        rate_cv, total = bad_pixel_rate(opencv_disparity(left, right), gt)
        assert total > 2000
        rates = {c: bad_pixel_rate(median_disparity(s.disparity(left, right), device=device), gt)[0]
                 for c, s in sgms.items()}
        print(f"{width}x{height} {family} {name}: bad-pixel rate census {100 * rates['census']:.3f} %, "
              f"ad_census {100 * rates['ad_census']:.3f} %, OpenCV {100 * rate_cv:.3f} %")
        for c, rate in rates.items():
            slack = SMALL_WORSE.get((c, width, family, name), 0.0)
            assert rate <= rate_cv + slack / 100, (c, name)
        assert rates["ad_census"] <= rates["census"] + 1e-4, name  # (160x120 forest noise-free: 2 bad pixels each)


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


def test_median_disparity_is_the_depth_median(device):
    """median_disparity: each valid pixel takes the median of the valid disparities of its
    3x3 window where at least 5 of 9 are valid (even counts: the mean of the middle two),
    else keeps its value; invalid pixels stay invalid. disparity_to_depth's depth is f b
    over the same median."""
    rng = np.random.default_rng(4)
    d = rng.uniform(1.0, 30.0, (2, 23, 31)).astype(np.float32)
    d[rng.random(d.shape) < 0.3] = -1.0
    med = median_disparity(d, device=device)
    pad = np.pad(np.where(d >= 0, d, np.nan), ((0, 0), (1, 1), (1, 1)), constant_values=np.nan)
    win = np.stack([pad[:, 1 + dv:24 + dv, 1 + du:32 + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # windows with no valid value
        ref = np.where((d >= 0) & (np.isfinite(win).sum(0) >= 5), np.nanmedian(win, 0), d)
    np.testing.assert_allclose(med, ref, rtol=1e-6)
    assert ((med < 0) == (d < 0)).all() and (med != d).mean() > 0.3
    fb = 100.0 * 0.075
    z = disparity_to_depth(d, 100.0, 0.075, min_range=0.0, max_range=1e9, out_size=None, device=device)
    np.testing.assert_allclose(z, np.where(med > 0, fb / (med + 1e-6), 0.0), rtol=1e-6)


def _check_stages(sgm, ref):
    # Integer stages must be bitwise equal; the subpixel step is one float division on
    # both sides (same operands), so equal to float32 rounding.
    np.testing.assert_array_equal(sgm.cl.numpy()[:len(ref["cost"])], ref["census_left"])
    np.testing.assert_array_equal(sgm.cr.numpy()[:len(ref["cost"])], ref["census_right"])
    if "q_left" in ref:  # ad_census: both eyes' q words (byte i: the level of pixel u - i)
        for q, key in ((sgm.ql, "q_left"), (sgm.qr, "q_right")):
            np.testing.assert_array_equal(q.numpy()[:len(ref["cost"])], ad_words(ref[key]), err_msg=key)
    vol = sgm.volumes(len(ref["cost"]))
    assert ("cost" in vol) == sgm.cost_volume
    for key in vol:
        np.testing.assert_array_equal(vol[key], ref[key], err_msg=f"{sgm.layout} {key}")
    np.testing.assert_allclose(sgm.dl.numpy(), ref["wta"], rtol=0, atol=1e-5)


@pytest.mark.parametrize("layout,cost_volume", [(lay, cv) for lay in LAYOUTS for cv in (True, False)])
@pytest.mark.parametrize("nd,h,w,uniq,seed", [(8, 12, 20, 0.0, 0), (16, 21, 30, 0.1, 1), (64, 30, 80, 0.0, 2),
                                              (8, 40, 33, 0.0, 3)])
@pytest.mark.parametrize("cost", COSTS)
def test_sgm_stages_equal_numpy_reference(device, nd, h, w, uniq, seed, layout, cost_volume, cost):
    """Every stage (census, cost, 8 path volumes, S, WTA + subpixel, LR) against the
    numpy reference on fresh random pairs: a textured image shifted by a few pixels plus
    noise; with either matching cost."""
    rng = np.random.default_rng(seed)
    L = rng.uniform(0, 255, (2, h, w)).astype(np.float32)
    R = np.roll(L, -rng.integers(1, min(nd, 6)), axis=2) + rng.normal(0, 8, L.shape).astype(np.float32)
    params = SgmParams(num_disp=nd, uniqueness=uniq, cost=cost)
    sgm = Sgm(2, h, w, params=params, device=device, layout=layout, cost_volume=cost_volume)
    disp = sgm.disparity(L, R)
    ref = sgm_reference(L, R, params)
    _check_stages(sgm, ref)
    np.testing.assert_allclose(disp, ref["disp"], rtol=0, atol=1e-5)
    assert (disp >= 0).mean() > 0.5  # the check is not vacuous
    if nd == 64:  # and the LR check's second candidate (u - floor / ceil, not the rounded one) decides some pixels
        wta, u = ref["wta"], np.arange(w)
        q = np.clip(u - np.floor(wta + 0.5).astype(int), 0, w - 1)
        first = np.abs(np.take_along_axis(ref["disp_right"], q, -1) - wta) <= 1
        assert ((disp >= 0) & ~first).sum() > 0


@pytest.mark.parametrize("cost", COSTS)
def test_sgm_rendered_pair_equals_reference_and_chunks_agree(device, cost):
    """A rendered 160x120 pair at the default 64 disparities equals the reference, and
    processing pairs in chunks of 2 gives the same disparities as one batch; with either
    matching cost."""
    L, R, _ = pairs("forest", device, n=3)
    params = SgmParams(cost=cost)
    ref = sgm_reference(L[:1], R[:1], params)
    one = Sgm(1, 120, 160, params=params, device=device)
    d1 = one.disparity(L[:1], R[:1])
    _check_stages(one, ref)
    np.testing.assert_allclose(d1, ref["disp"], rtol=0, atol=1e-5)
    full = Sgm(3, 120, 160, params=params, device=device).disparity(L, R)
    chunked = Sgm(3, 120, 160, params=params, device=device, chunk=2)
    assert chunked.chunk == 2
    np.testing.assert_array_equal(chunked.disparity(L, R), full)
    np.testing.assert_array_equal(full[:1], d1)
    other = "pixel" if one.layout == "planar" else "planar"  # the other layout, chunked: same bits
    np.testing.assert_array_equal(Sgm(3, 120, 160, params=params, device=device, chunk=2, layout=other)
                                  .disparity(L, R), full)
    # the other code generation (unrolled disparity loops on the CPU, rolled on CUDA), and
    # costs on the fly: same bits
    unroll = not str(device).startswith("cuda")
    np.testing.assert_array_equal(Sgm(3, 120, 160, params=params, device=device, unroll=unroll, cost_volume=False)
                                  .disparity(L, R), full)
    if cost == "ad_census":  # the AD term changed the result (it is not silently the census)
        census = sgm_reference(L[:1], R[:1])
        assert (ref["cost"] > census["cost"]).mean() > 0.3 and (ref["disp"] != census["disp"]).any()


@pytest.mark.parametrize("nd,cost_volume", [(10, False), (10, True), (64, False)])
@pytest.mark.parametrize("cost", COSTS)
def test_sgm_planar_words_odd_sizes_and_unrolled_steps(device, nd, cost_volume, cost):
    """The planar layout packs 4 disparities a word: nd = 10 leaves a partial last word,
    61 x 83 ends the transposes in partial tiles, and the unrolled step (CUDA's code, here
    on every device) takes the census step per disparity as a compile-time constant (1 and
    H). Every stage equals the reference, for the pair at the chunk's start and the one
    after it (the right census' and, with ad_census, the right q words' front padding and
    the pair offsets)."""
    L, R, _ = pairs("warehouse", device, n=2, seed=3)
    Ls, Rs = np.ascontiguousarray(L[:, 20:81, 30:113]), np.ascontiguousarray(R[:, 20:81, 30:113])
    params = SgmParams(num_disp=nd, cost=cost)
    ref = sgm_reference(Ls, Rs, params)
    for unroll in (True, False):
        sgm = Sgm(2, 61, 83, params=params, device=device, layout="planar", cost_volume=cost_volume, unroll=unroll)
        d = sgm.disparity(Ls, Rs)
        _check_stages(sgm, ref)
        np.testing.assert_allclose(d, ref["disp"], rtol=0, atol=1e-5)
        assert (d >= 0).mean() > 0.3


def test_ad_levels_kernel_equals_reference_at_the_rounding_edges(device):
    """ad_census' q levels: the kernels' (_ad_q_words, which packs 4 a word) equal
    ad_levels, floor(box / unit) of a correctly rounded float32 division, at every
    multiple of the unit and the floats next to it (where a division by multiplying with
    1 / unit, or a fast division, would round differently: checked to happen), and
    clamped to 0..AD_LEVEL_MAX for negative, huge, infinite and NaN box sums."""
    for unit in (27.0, 10.0, 3.7):
        m = np.arange(0, 300, dtype=np.float32) * np.float32(unit)
        box = np.concatenate([m, np.nextafter(m, np.float32(-np.inf)), np.nextafter(m, np.float32(np.inf)),
                              np.float32([-1e-30, -5, -1e30, 1e30, np.inf, -np.inf, np.nan, 2295.0, 254.9])])
        box = box.astype(np.float32)
        q = ad_levels(box, unit)
        assert q.dtype == np.uint8 and q[-9:-2].tolist() == [0, 0, 0, AD_LEVEL_MAX, AD_LEVEL_MAX, 0, 0]
        if unit == 27.0:
            assert q[-2] == 85  # the largest 3x3 box sum of 0-255 images: 9 * 255 / 27 = 85
            with np.errstate(invalid="ignore", over="ignore"):  # the differing roundings occur here
                assert (np.floor(box * (np.float32(1) / np.float32(unit))) != np.floor(box / np.float32(unit))).any()
        bx = wp.array(box, dtype=float, device=device)
        words = [wp.empty(box.size, dtype=wp.uint32, device=device) for _ in range(2)]
        wp.launch(sgm_module._ad_q_words, dim=(2, box.size), inputs=[bx, bx, box.size, float(unit)],
                  outputs=words, device=device)
        for w in words:  # one row of box.size pixels
            np.testing.assert_array_equal(w.numpy(), ad_words(q[None])[0])


@pytest.mark.parametrize("layout,cost_volume", [(lay, cv) for lay in LAYOUTS for cv in (True, False)])
def test_sgm_ad_census_on_out_of_range_images_equals_reference(device, layout, cost_volume):
    """ad_census on images beyond 0-255 (the camera's image noise is not clipped: here
    -300..600, so q levels clamp at 0 and run past 85), with a cap that the AD term
    reaches (16) and a small one (5): every stage equals the reference, in both code
    generations (rolled, unrolled) of the layout, nd = 10 (a partial planar word, the q
    words' last load serves 2 disparities), two pairs (the pair offsets of the q words and
    their front padding)."""
    rng = np.random.default_rng(7)
    L = rng.uniform(-300, 600, (2, 23, 37)).astype(np.float32)
    R = (np.roll(L, -3, axis=2) + rng.normal(0, 20, L.shape)).astype(np.float32)
    for cap in (16, 5):
        params = SgmParams(num_disp=10, cost="ad_census", ad_cap=cap)
        ref = sgm_reference(L, R, params)
        assert ref["q_left"].min() == 0 and ref["q_left"].max() > 85
        cost = ref["cost"].astype(int)
        ad = cost - sgm_reference(L, R, SgmParams(num_disp=10))["cost"].astype(int)
        assert ad.max() == cap and (ad == 0).any() and (ad > 0).mean() > 0.3 and cost.max() <= CENSUS_MAX + cap
        for unroll in (False, True):
            sgm = Sgm(2, 23, 37, params=params, device=device, layout=layout, cost_volume=cost_volume, unroll=unroll)
            d = sgm.disparity(L, R)
            _check_stages(sgm, ref)
            np.testing.assert_allclose(d, ref["disp"], rtol=0, atol=1e-5)
            assert (d >= 0).mean() > 0.3


def test_sgm_rejects_penalties_that_overflow_uint8():
    with pytest.raises(ValueError, match="P2"):
        Sgm(1, 8, 8, params=SgmParams(p2=32 * 3 * 5**2 * 4))
    # the bound counts the largest cost: 32 for the census, 32 + ad_cap for ad_census
    # (P2 = 100 by default: a cap of 123 reaches 255, 124 passes it)
    Sgm(1, 8, 8, params=SgmParams(num_disp=4, cost="ad_census", ad_cap=123))
    with pytest.raises(ValueError, match=r"P2=100 .*<= 99 .*156 for cost='ad_census'"):
        Sgm(1, 8, 8, params=SgmParams(num_disp=4, cost="ad_census", ad_cap=124))
    with pytest.raises(ValueError, match="P2"):
        sgm_reference(np.zeros((1, 8, 8)), np.zeros((1, 8, 8)), SgmParams(num_disp=4, cost="ad_census", ad_cap=124))


@pytest.mark.parametrize("kw, words", [({"cost": "adcensus"}, ["cost='adcensus'", "census", "ad_census"]),
                                       ({"cost": "AD_census"}, ["cost='AD_census'"]),
                                       ({"cost": "ad_census", "ad_unit": 0.0}, ["ad_unit=0.0", "> 0"]),
                                       ({"cost": "ad_census", "ad_cap": 2.5}, ["ad_cap=2.5", "integer"]),
                                       ({"cost": "ad_census", "ad_cap": -1}, ["ad_cap=-1", ">= 0"])])
def test_sgm_params_reject_a_bad_cost(kw, words):
    with pytest.raises(ValueError) as e:
        SgmParams(**kw)
    for w in words:
        assert w in str(e.value)


def test_sgm_refuses_a_stored_cost_volume_past_int32_strides():
    # 2048 x 2048 x 64 disparities: 2^28 cells a volume, under the 2^30 of one volume, but
    # the stored-cost pass's 8 path volumes would have a 2^31-byte first stride (Warp keeps
    # int32 strides and truncates). Refused before anything is allocated; on the fly it fits.
    with pytest.raises(ValueError, match="cost_volume=False"):
        Sgm(1, 2048, 2048, params=SgmParams(num_disp=64), cost_volume=True)
    with pytest.raises(ValueError, match="over 2\\^30 cells"):
        Sgm(1, 4096, 4096, params=SgmParams(num_disp=64), cost_volume=False)
