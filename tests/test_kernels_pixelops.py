"""The register-only 3x3 medians (SGM's depth conversion and median, edge fattening) and the
tabled motion-blur weights against the kernels they replaced, copied here verbatim as the
reference: outputs must be bitwise equal (float32 bit patterns: -0 and NaN count), on
random stacks with invalid pixels, zeros of both signs, duplicates, infinities, image
borders, tiny images and every validity pattern of a 3x3 window."""

import itertools

import numpy as np
import pytest
import warp as wp

from rapid_kernels import imageops, noise
from rapid_kernels.sgm import disparity_to_depth, median_disparity

# ---- the reference: the kernels as they were ------------------------------------------------
vec9 = wp.types.vector(length=9, dtype=float)


@wp.func
def sort_prefix(vals: vec9, n: int) -> vec9:
    """The first n entries of vals in ascending order (insertion sort; n <= 9)."""
    out = vals
    for i in range(1, n):
        x = out[i]
        j = i - 1
        while j >= 0 and out[j] > x:
            out[j + 1] = out[j]
            j -= 1
        out[j + 1] = x
    return out


@wp.func
def _median_valid(disp: wp.array(dtype=float), base: int, u: int, v: int, width: int, height: int) -> float:
    # 3x3 median over the valid disparities of the window (needs 5 of 9; else the pixel
    # keeps its own value); invalid pixels stay invalid.
    vals = vec9()
    n = int(0)
    for dv in range(-1, 2):
        for du in range(-1, 2):
            vv = v + dv
            uu = u + du
            if vv >= 0 and vv < height and uu >= 0 and uu < width:
                x = disp[base + vv * width + uu]
                if x >= 0.0:
                    vals[n] = x
                    n += 1
    d = disp[base + v * width + u]
    if d >= 0.0 and n >= 5:
        vals = sort_prefix(vals, n)
        if n % 2 == 1:
            d = vals[n // 2]
        else:
            d = 0.5 * (vals[n // 2 - 1] + vals[n // 2])
    return d


@wp.kernel
def _median(disp: wp.array(dtype=float), width: int, height: int, out: wp.array(dtype=float)):
    c, pix = wp.tid()
    v = pix // width
    base = c * width * height
    out[base + pix] = _median_valid(disp, base, pix - v * width, v, width, height)


@wp.kernel
def _to_depth(disp: wp.array(dtype=float), width: int, height: int, fb: float, zmin: float, zmax: float,
              depth_out: wp.array(dtype=float)):
    # The 3x3 median (_median_valid), then z = f b / (d + 1e-6), clipped to [zmin, zmax]
    # (else 0).
    c, pix = wp.tid()
    v = pix // width
    base = c * width * height
    d = _median_valid(disp, base, pix - v * width, v, width, height)
    z = float(0.0)
    if d > 0.0:
        z = fb / (d + 1.0e-6)
        if z < zmin or z > zmax:
            z = 0.0
    depth_out[base + pix] = z


@wp.kernel
def _edge_fatten_kernel(
    width: int,
    height: int,
    jump: float,
    depth_in: wp.array(dtype=float),
    depth_out: wp.array(dtype=float),
):
    # Where the valid depths of a pixel's 3x3 window differ by more than ``jump`` (m), the
    # pixel takes the window's median (edges replicated): SGM's edge fattening (10.2.2).
    c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    base = c * width * height
    vals = vec9()
    lo = float(1.0e30)
    hi = float(-1.0e30)
    n = int(0)
    for dv in range(-1, 2):
        for du in range(-1, 2):
            vv = wp.clamp(v + dv, 0, height - 1)
            uu = wp.clamp(u + du, 0, width - 1)
            z = depth_in[base + vv * width + uu]
            vals[n] = z
            n += 1
            if z > 0.0:
                lo = wp.min(lo, z)
                hi = wp.max(hi, z)
    out = depth_in[base + pix]
    if hi - lo > jump:
        out = sort_prefix(vals, 9)[4]  # the median of the nine
    depth_out[base + pix] = out


@wp.kernel
def _blur_pass(
    width: int,
    height: int,
    horizontal: int,
    sigma_in: wp.array(dtype=float),
    num_in: wp.array(dtype=float),
    den_in: wp.array(dtype=float),
    num_out: wp.array(dtype=float),
    den_out: wp.array(dtype=float),
):
    # One separable Gaussian pass (edges replicated) of a normalised convolution: numerator
    # (valid depth) and denominator (validity) are blurred alike, so holes stay holes.
    c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    base = c * width * height
    sigma = sigma_in[c]
    if sigma <= 0.0:
        num_out[base + pix] = num_in[base + pix]
        den_out[base + pix] = den_in[base + pix]
        return
    r = int(3.0 * sigma + 0.5)
    sn = float(0.0)
    sd = float(0.0)
    sw = float(0.0)
    for k in range(-r, r + 1):
        w = wp.exp(-0.5 * float(k * k) / (sigma * sigma))
        uu = u
        vv = v
        if horizontal != 0:
            uu = wp.clamp(u + k, 0, width - 1)
        else:
            vv = wp.clamp(v + k, 0, height - 1)
        q = base + vv * width + uu
        sn += w * num_in[q]
        sd += w * den_in[q]
        sw += w
    num_out[base + pix] = sn / sw
    den_out[base + pix] = sd / sw


@wp.kernel
def _blur_init(depth_in: wp.array(dtype=float), num_out: wp.array(dtype=float), den_out: wp.array(dtype=float)):
    t = wp.tid()
    z = depth_in[t]
    valid = float(0.0)
    if z > 0.0:
        valid = 1.0
    num_out[t] = z * valid
    den_out[t] = valid


@wp.kernel
def _blur_finish(depth_in: wp.array(dtype=float), num_in: wp.array(dtype=float), den_in: wp.array(dtype=float),
                 depth_out: wp.array(dtype=float)):
    t = wp.tid()
    z = float(0.0)
    if depth_in[t] > 0.0 and den_in[t] > 1.0e-6:
        z = num_in[t] / den_in[t]
    depth_out[t] = z


# ---- the reference wrappers -------------------------------------------------------------------
def ref_median(d, device="cpu"):
    n, h, w = d.shape
    src = wp.array(d.reshape(-1), dtype=float, device=device)
    out = wp.empty_like(src)
    wp.launch(_median, dim=(n, h * w), inputs=[src, w, h], outputs=[out], device=device)
    return out.numpy().reshape(d.shape)


def ref_to_depth(d, fb, zmin, zmax, device="cpu"):
    n, h, w = d.shape
    src = wp.array(d.reshape(-1), dtype=float, device=device)
    out = wp.empty_like(src)
    wp.launch(_to_depth, dim=(n, h * w), inputs=[src, w, h, fb, zmin, zmax], outputs=[out], device=device)
    return out.numpy().reshape(d.shape)


def ref_edge_fatten(d, jump, device="cpu"):
    n, h, w = d.shape
    src = wp.array(d.reshape(-1), dtype=float, device=device)
    out = wp.empty_like(src)
    wp.launch(_edge_fatten_kernel, dim=(n, h * w), inputs=[w, h, float(jump), src], outputs=[out], device=device)
    return out.numpy().reshape(d.shape)


def ref_motion_blur(d, speed, px_per_mps, device="cpu"):
    n, h, w = d.shape
    z = wp.array(d.reshape(-1), dtype=float, device=device)
    sig = wp.array((px_per_mps * np.abs(np.asarray(speed, np.float32).reshape(n))).astype(np.float32), dtype=float,
                   device=device)
    num, den = wp.empty_like(z), wp.empty_like(z)
    wp.launch(_blur_init, dim=z.size, inputs=[z], outputs=[num, den], device=device)
    tn, td = wp.empty_like(num), wp.empty_like(den)
    wp.launch(_blur_pass, dim=(n, h * w), inputs=[w, h, 1, sig, num, den], outputs=[tn, td], device=device)
    wp.launch(_blur_pass, dim=(n, h * w), inputs=[w, h, 0, sig, tn, td], outputs=[num, den], device=device)
    out = wp.empty_like(z)
    wp.launch(_blur_finish, dim=n * h * w, inputs=[z, num, den], outputs=[out], device=device)
    return out.numpy().reshape(d.shape)


def assert_bitwise(got, want):
    got, want = np.asarray(got, np.float32), np.asarray(want, np.float32)
    assert got.shape == want.shape
    bad = got.view(np.uint32) != want.view(np.uint32)
    assert not bad.any(), f"{bad.sum()} of {bad.size} differ, first at {np.argwhere(bad)[0]}: " \
                          f"{got[bad][:4]} vs {want[bad][:4]}"


# ---- inputs --------------------------------------------------------------------------------
TINY = 1.0e-45  # the smallest float32 denormal
# Few distinct values, so that windows repeat them; zeros of both signs; infinity and values
# whose sum overflows (0.5 * (a + b) of the even count).
DUPES = np.array([0.0, -0.0, 0.0, -0.0, TINY, 0.5, 1.0, 1.0, 2.25, 7.0, 3.0e38, np.inf], np.float32)
INVALID = np.array([-1.0, -0.5, -TINY, -np.inf, np.nan], np.float32)
SHAPES = [(1, 1), (1, 2), (2, 1), (2, 3), (3, 1), (1, 5), (5, 1), (3, 3), (4, 4), (5, 7), (17, 23), (48, 64)]


def random_stack(rng, shape, p_invalid, p_dupe=0.4, invalid=INVALID):
    """(N, H, W) float32: invalid values with probability p_invalid, else one of DUPES with
    p_dupe, else uniform in (0, 64)."""
    n = int(np.prod(shape))
    x = rng.uniform(0.0, 64.0, n).astype(np.float32)
    dupe = rng.random(n) < p_dupe
    x[dupe] = rng.choice(DUPES, dupe.sum())
    bad = rng.random(n) < p_invalid
    x[bad] = rng.choice(invalid, bad.sum())
    return x.reshape(shape)


def every_window_mask(rng, reps=4):
    """3x3 images, one per validity pattern of the window (2^9) and repetition: the
    centre pixel sees all nine, its neighbours the image border too."""
    bits = (np.arange(512)[:, None] >> np.arange(9)) & 1
    d = random_stack(rng, (reps, 512, 9), 0.0)
    d = np.where(np.tile(bits, (reps, 1, 1)) == 1, d, rng.choice(INVALID, d.shape))
    return d.reshape(reps * 512, 3, 3).astype(np.float32)


def valid_counts(d):
    """The number of valid (>= 0, inside) values of each pixel's 3x3 window."""
    ok = np.pad(d >= 0, ((0, 0), (1, 1), (1, 1)))
    h, w = d.shape[1:]
    return sum(ok[:, 1 + dv:1 + dv + h, 1 + du:1 + du + w] for dv in (-1, 0, 1) for du in (-1, 0, 1))


def disparity_cases(seed):
    rng = np.random.default_rng(seed)
    yield every_window_mask(rng)
    for (h, w), p in itertools.product(SHAPES, (0.0, 0.2, 0.5, 0.8)):
        yield random_stack(rng, (3, h, w), p)


# ---- tests ---------------------------------------------------------------------------------
@wp.kernel
def _median9_of(vals: wp.array2d(dtype=float), out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = imageops.median9(vals[i, 0], vals[i, 1], vals[i, 2], vals[i, 3], vals[i, 4], vals[i, 5], vals[i, 6],
                           vals[i, 7], vals[i, 8])


def test_median9_network_selects_the_median():
    """The exchange network is a median selector: right on all 2^9 0-1 inputs (the 0-1
    principle then covers every input) and on every permutation of nine distinct values."""
    bits = ((np.arange(512)[:, None] >> np.arange(9)) & 1).astype(np.float32)
    perms = np.array(list(itertools.permutations(range(9))), np.float32)
    vals = np.concatenate([bits, perms])
    out = wp.empty(len(vals), dtype=float)
    wp.launch(_median9_of, dim=len(vals), inputs=[wp.array(vals, dtype=float)], outputs=[out])
    np.testing.assert_array_equal(out.numpy(), np.median(vals, axis=1))


def test_inputs_cover_every_valid_count():
    """The disparity cases hold valid pixels with every count 1..9 of valid values in
    their window (their own included)."""
    counts = np.zeros(10, int)
    for d in disparity_cases(0):
        counts += np.bincount(valid_counts(d)[d >= 0], minlength=10)
    assert (counts[1:] > 200).all(), counts


@pytest.mark.parametrize("seed", [0, 1])
def test_median_and_depth_are_bitwise_the_sorting_kernels(device, seed):
    for d in disparity_cases(seed):
        assert_bitwise(median_disparity(d, device=device), ref_median(d, device))
        for zmin, zmax in ((0.3, 10.0), (0.0, 1.0e38)):
            z = disparity_to_depth(d, 100.0, 0.075, min_range=zmin, max_range=zmax, out_size=None, device=device)
            assert_bitwise(z, ref_to_depth(d, float(100.0 * 0.075), zmin, zmax, device))


def test_median_keeps_the_sign_of_zero_the_sort_picked(device):
    """Windows of valid zeros of both signs: the stable sort picks one by scan order; the
    median must give that one, not the other zero."""
    rng = np.random.default_rng(2)
    d = every_window_mask(rng)
    zeros = rng.random(d.shape) < 0.6
    d[zeros & (d >= 0)] = rng.choice(np.array([0.0, -0.0], np.float32), (zeros & (d >= 0)).sum())
    want = ref_median(d, device)
    assert (np.signbit(want) & (want == 0)).sum() > 100 and ((~np.signbit(want)) & (want == 0)).sum() > 100
    assert_bitwise(median_disparity(d, device=device), want)


# Depth never holds NaN (the ray cast keeps a hit only where t < best; disparity_to_depth
# writes 0 or f b / (d + eps)), so the fattening inputs leave NaN out.
DEPTH_INVALID = np.array([-1.0, -0.5, -TINY, -np.inf], np.float32)


@pytest.mark.parametrize("jump", [2.0, 0.0, -1.0, -3.0e30])
def test_edge_fatten_is_bitwise_the_sorting_kernel(device, jump):
    """jump -3e30 fattens every pixel (even windows with no positive depth)."""
    rng = np.random.default_rng(3)
    cases = [every_window_mask(rng)] + [random_stack(rng, (3, h, w), p, 0.6, DEPTH_INVALID)
                                        for (h, w), p in itertools.product(SHAPES, (0.0, 0.3, 0.7))]
    zeros = rng.random(cases[0].shape) < 0.5
    cases[0][zeros] = rng.choice(np.array([0.0, -0.0], np.float32), zeros.sum())
    for d in cases:
        d = np.where(np.isnan(d), np.float32(0.0), d)
        assert_bitwise(noise.edge_fatten(d, jump=jump, device=device), ref_edge_fatten(d, jump, device))


def test_motion_blur_is_bitwise_the_per_tap_exp_kernel(device):
    """Speeds from hovering to a sigma wider than the image (taps clamped at the border),
    negative speeds (|v|) and a denormal sigma (its weights are NaN, in both)."""
    rng = np.random.default_rng(5)
    speed = np.array([0.0, 1.0e-3, 0.5, 3.3, 10.0, -7.0, 40.0, 1.0e-44], np.float32)
    for (h, w), p in itertools.product(SHAPES, (0.0, 0.3)):
        d = random_stack(rng, (len(speed), h, w), p, 0.3)
        for px in (0.3, 1.0):
            assert_bitwise(noise.motion_blur(d, speed, px_per_mps=px, device=device),
                           ref_motion_blur(d, speed, px, device))
