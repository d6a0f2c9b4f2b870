"""Depth noise and dropout of spec 10.2.2 (the ``analytic`` depth mode), batched.

Per pixel with a return z (m): z' = z + N(0, sigma(z)), sigma = sigma0 + k_d z (eq. 77),
sigma0 raised to ``sigma0_low_light`` when the scene's illuminance is below
``low_light_lux``; the pixel drops out (reads 0) with probability ``p_drop`` (5 %), and
with ``p_specular`` (30 %) more where the hit surface's metallic exceeds
``specular_metallic`` (0.7), and with 10 % more where the image gradient is below 5 grey
levels per pixel (textureless). Results outside [min_range, max_range] read 0.

Two ways to apply it: per pixel of the frame the masks come from (``add_depth_noise``,
``textureless_dropout``), or on a downsampled frame (``footprint_shares`` carries the
full-resolution textureless and specular masks to the output grid, ``apply_noise_model``
draws the noise and all dropouts there): the depth camera does the latter, so that the
64x64 frame the dataset stores carries the model rather than a 4-pixel average of it.

Random numbers come from Warp's counter-based generator, ``wp.rand_init(key, t)`` with
t the flat pixel index of the batch (camera-major) and ``key = stream_key(seed, frame,
stage)`` a hash of the rest: each (seed, frame, stage) is its own stream, so no frame,
camera, eye or stage repeats another's numbers shifted, a frame is reproducible and
independent of thread order, and nothing overflows int32 (frames below 2^28, batches
below 2^31 pixels: 1024 VGA cameras are 3.1e8).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .arrays import flat, images, is_device, result, shape_of
from .imageops import median9, unkey

wp.set_module_options({"enable_backward": False})

# ---- random streams ------------------------------------------------------------------------
# Stage ids of stream_key: every random stage of the sensor models draws from its own
# stream. The image sensor noise of eye e (0 left, 1 right, 2 the RGB sensor) is
# STREAM_IMAGE + e (rapid_kernels.stereo.add_image_noise).
STREAM_DEPTH_NOISE = 0  # add_depth_noise: eq. 77 Gaussian, random and specular dropout
STREAM_TEXTURELESS = 1  # textureless_dropout
STREAM_IMAGE = 2  # 2, 3, 4: left, right, RGB image noise
STREAM_IMU = 5  # rapid_kernels.imu: white noise and bias walk
STREAM_NOISE_MODEL = 6  # apply_noise_model: the whole 10.2.2 model on one grid
STREAMS = 16  # stage ids lie below this

_M32 = 0xFFFFFFFF
_M64 = 0xFFFFFFFFFFFFFFFF


def _fmix32(h: int) -> int:
    # MurmurHash3's finaliser: a bijection of uint32 whose every output bit depends on
    # every input bit, so neighbouring inputs give unrelated outputs.
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & _M32
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & _M32
    return h ^ (h >> 16)


def _splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _M64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _M64
    return x ^ (x >> 31)


def stream_key(seed: int, frame: int, stage: int) -> int:
    """The int32 ``seed`` argument of ``wp.rand_init(key, t)`` for stream (seed, frame,
    stage); a kernel then takes its thread's flat index t as the offset.

    key = fmix32(fmix32(frame * STREAMS + stage) ^ h(seed)), h a splitmix64 hash of the
    seed folded to 32 bits. For one seed it is injective in (frame, stage) for frames in
    [0, 2^28) (both fmix32 are bijections), so no two frames or stages share a key; a key
    differs from its neighbours' in about half its bits, and Warp hashes the offset too
    (state = pcg(key + pcg(t))), so streams are not shifts of each other. Computed on the
    host in Python integers, so nothing overflows (the old ``frame * 1000003 + t`` passed
    int32 at frame 2148, and repeated itself shifted once a batch passed 1,000,003 pixels).
    """
    if not 0 <= int(stage) < STREAMS:
        raise ValueError(f"stream_key: stage must lie in [0, {STREAMS}), got {stage}")
    s = _splitmix64(int(seed) & _M64)
    k = _fmix32(_fmix32((int(frame) * STREAMS + int(stage)) & _M32) ^ ((s >> 32) ^ (s & _M32)))
    return k - (1 << 32) if k >= 1 << 31 else k  # Warp's int is signed 32-bit


@dataclass(frozen=True)
class NoiseParams:
    sigma0: float = 0.02
    k_d: float = 0.001
    sigma0_low_light: float = 0.05
    low_light_lux: float = 100.0
    p_drop: float = 0.05
    p_specular: float = 0.30
    specular_metallic: float = 0.7
    min_range: float = 0.3
    max_range: float = 10.0


def _sigma0(p: NoiseParams, illuminance_lux: float) -> float:
    """eq. 77's sigma0 (m): raised to sigma0_low_light below low_light_lux (10.2.2)."""
    return float(p.sigma0_low_light if illuminance_lux < p.low_light_lux else p.sigma0)


@wp.kernel
def _specular_kernel(specular_metallic: float, obj_in: wp.array(dtype=wp.int32),
                     metallic_in: wp.array(dtype=float), share_out: wp.array(dtype=float)):
    # A pixel's specular mask at full resolution: its hit object is metallic enough.
    t = wp.tid()
    o = obj_in[t]
    share_out[t] = 0.0
    if o >= 0:
        if metallic_in[o] > specular_metallic:
            share_out[t] = 1.0


def add_depth_noise(depth, obj, metallic, *, params: NoiseParams | None = None, illuminance_lux: float = 1e4,
                    seed: int = 0, frame: int = 0, device: str = "cpu"):
    """Noisy depth (same shape as ``depth``), m. obj: hit object id per pixel (-1 none),
    metallic: per-object metallic (O,) from the scene's materials. depth and obj are numpy
    (returns numpy) or Warp arrays on ``device`` (returns a Warp array; rapid_kernels.arrays)."""
    p = params or NoiseParams()
    shape = shape_of(depth)
    d = flat(depth, wp.float32, device, "add_depth_noise: depth")
    o = flat(obj, wp.int32, device, "add_depth_noise: obj")
    if o.size != d.size:
        raise ValueError(f"add_depth_noise: obj {shape_of(obj)} does not match depth {shape}")
    met = np.asarray(metallic, np.float32).reshape(-1)
    if met.size == 0:
        met = np.zeros(1, np.float32)
    # The whole-model kernel with each pixel's own specular mask and no textureless term
    # (p_textureless 0: the mask passed there is never read as a probability).
    spec = wp.empty(d.size, dtype=float, device=device)
    wp.launch(_specular_kernel, dim=d.size, inputs=[p.specular_metallic, o, wp.array(met, dtype=float, device=device)],
              outputs=[spec], device=device)
    out = wp.empty(d.size, dtype=float, device=device)
    wp.launch(_model_kernel, dim=d.size,
              inputs=[_sigma0(p, illuminance_lux), p.k_d, p.p_drop, p.p_specular, 0.0, p.min_range, p.max_range,
                      stream_key(seed, frame, STREAM_DEPTH_NOISE), d, spec, spec],
              outputs=[out], device=device)
    return result(out, shape, is_device(depth))


# 3x3 medians: the register networks of rapid_kernels.imageops (median9, valid_keys, unkey).
@wp.func
def _zero_key(z: float, i: int) -> float:
    # Window value i where the median of all nine is a zero: the zeros keyed i - 9 in scan
    # order between the negatives and the positives, as the stable sort kept them.
    return wp.where(z < 0.0, -wp.inf, wp.where(z == 0.0, float(i - 9), wp.inf))


@wp.func
def _positive_span(z: float, lo: float, hi: float):
    if z > 0.0:
        return wp.min(lo, z), wp.max(hi, z)
    return lo, hi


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
    # Depth never holds NaN (the ray cast keeps a hit only where t < best).
    c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    base = c * width * height
    ul = wp.max(u - 1, 0)
    ur = wp.min(u + 1, width - 1)
    t = base + wp.max(v - 1, 0) * width
    m = base + v * width
    b = base + wp.min(v + 1, height - 1) * width
    z0, z1, z2 = depth_in[t + ul], depth_in[t + u], depth_in[t + ur]
    z3, z4, z5 = depth_in[m + ul], depth_in[m + u], depth_in[m + ur]
    z6, z7, z8 = depth_in[b + ul], depth_in[b + u], depth_in[b + ur]
    lo, hi = _positive_span(z0, 1.0e30, -1.0e30)
    lo, hi = _positive_span(z1, lo, hi)
    lo, hi = _positive_span(z2, lo, hi)
    lo, hi = _positive_span(z3, lo, hi)
    lo, hi = _positive_span(z4, lo, hi)
    lo, hi = _positive_span(z5, lo, hi)
    lo, hi = _positive_span(z6, lo, hi)
    lo, hi = _positive_span(z7, lo, hi)
    lo, hi = _positive_span(z8, lo, hi)
    out = z4
    if hi - lo > jump:
        out = median9(z0, z1, z2, z3, z4, z5, z6, z7, z8)
        if out == 0.0:  # which zero: the network may swap -0 and +0
            out = unkey(depth_in, base, u, v, width, height,
                        median9(_zero_key(z0, 0), _zero_key(z1, 1), _zero_key(z2, 2), _zero_key(z3, 3),
                                _zero_key(z4, 4), _zero_key(z5, 5), _zero_key(z6, 6), _zero_key(z7, 7),
                                _zero_key(z8, 8)))
    depth_out[base + pix] = out


@wp.kernel
def _blur_taps(sigma_in: wp.array(dtype=float), rmax: int, taps_out: wp.array2d(dtype=float),
               sum_out: wp.array(dtype=float)):
    # Per camera, the Gaussian weights of taps 0..r (w(-k) = w(k)) and their sum over -r..r
    # in the pass's order: the pass evaluated an exp per tap of every pixel; it reads these,
    # the same float32 expression, so the blur is bitwise what it was.
    c = wp.tid()
    sigma = sigma_in[c]
    if sigma <= 0.0:
        return  # the pass copies
    r = wp.clamp(int(3.0 * sigma + 0.5), 0, rmax)
    sw = float(0.0)
    for k in range(-r, r + 1):
        w = wp.exp(-0.5 * float(k * k) / (sigma * sigma))
        if k >= 0:
            taps_out[c, k] = w
        sw += w
    sum_out[c] = sw


@wp.func
def _blur_in(first: int, depth: wp.array(dtype=float), num: wp.array(dtype=float), den: wp.array(dtype=float),
             q: int):
    # A pass's (numerator, denominator) input at q: the first pass makes them from the
    # depth itself (valid depth, validity), the second reads the first's.
    if first != 0:
        z = depth[q]
        valid = float(0.0)
        if z > 0.0:
            valid = 1.0
        return z * valid, valid
    return num[q], den[q]


@wp.kernel
def _blur_pass(
    width: int,
    height: int,
    horizontal: int,
    sigma_in: wp.array(dtype=float),
    taps_in: wp.array2d(dtype=float),
    sum_in: wp.array(dtype=float),
    depth_in: wp.array(dtype=float),
    num_in: wp.array(dtype=float),
    den_in: wp.array(dtype=float),
    num_out: wp.array(dtype=float),
    den_out: wp.array(dtype=float),
    depth_out: wp.array(dtype=float),
):
    # One separable Gaussian pass (edges replicated) of a normalised convolution: numerator
    # (valid depth) and denominator (validity) are blurred alike, so holes stay holes.
    # Weights from _blur_taps. The horizontal pass (first) reads the depth; the vertical
    # (last) writes the blurred depth, num / den where the input depth was valid: one
    # launch and two image stacks fewer than separate init and finish kernels.
    c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    base = c * width * height
    t = base + pix
    sigma = sigma_in[c]
    n = float(0.0)
    d = float(0.0)
    if sigma <= 0.0:
        n, d = _blur_in(horizontal, depth_in, num_in, den_in, t)
    else:
        r = wp.clamp(int(3.0 * sigma + 0.5), 0, taps_in.shape[1] - 1)
        sn = float(0.0)
        sd = float(0.0)
        for k in range(-r, r + 1):
            w = taps_in[c, wp.abs(k)]
            uu = u
            vv = v
            if horizontal != 0:
                uu = wp.clamp(u + k, 0, width - 1)
            else:
                vv = wp.clamp(v + k, 0, height - 1)
            x, y = _blur_in(horizontal, depth_in, num_in, den_in, base + vv * width + uu)
            sn += w * x
            sd += w * y
        sw = sum_in[c]
        n = sn / sw
        d = sd / sw
    if horizontal != 0:
        num_out[t] = n
        den_out[t] = d
    else:
        z = float(0.0)
        if depth_in[t] > 0.0 and d > 1.0e-6:
            z = n / d
        depth_out[t] = z


def edge_fatten(depth, *, jump: float = 2.0, device: str = "cpu"):
    """3x3 median where valid depths in the window jump by more than ``jump`` m; (N, H, W),
    numpy or Warp (rapid_kernels.arrays)."""
    src, (n, h, w) = images(depth, "edge_fatten: depth", device)
    out = wp.empty_like(src)
    wp.launch(_edge_fatten_kernel, dim=(n, h * w), inputs=[w, h, float(jump), src], outputs=[out], device=device)
    return result(out, (n, h, w), is_device(depth))


def motion_blur(depth, speed, *, px_per_mps: float = 0.3, device: str = "cpu"):
    """Gaussian blur of width sigma = px_per_mps * |v| pixels per camera (10.2.2: kernel
    width proportional to speed), as a normalised convolution over valid pixels.
    depth (N, H, W) m (numpy or Warp, rapid_kernels.arrays), speed (N,) m/s (host)."""
    z, (n, h, w) = images(depth, "motion_blur: depth", device)
    sigma = (px_per_mps * np.abs(np.asarray(speed, np.float32).reshape(n))).astype(np.float32)
    sig = wp.array(sigma, dtype=float, device=device)
    # The widest camera's radius, one more for a fused multiply-add on the device; the
    # kernels clamp to the table (a non-finite sigma).
    finite = sigma[np.isfinite(sigma)]
    rmax = int(np.float32(3.0) * finite.max(initial=np.float32(0.0)) + np.float32(0.5)) + 1
    taps = wp.empty((n, rmax + 1), dtype=float, device=device)
    wsum = wp.empty(n, dtype=float, device=device)
    wp.launch(_blur_taps, dim=n, inputs=[sig, rmax], outputs=[taps, wsum], device=device)
    num, den, out = wp.empty_like(z), wp.empty_like(z), wp.empty_like(z)
    wp.launch(_blur_pass, dim=(n, h * w), inputs=[w, h, 1, sig, taps, wsum, z, z, z], outputs=[num, den, z],
              device=device)  # (the unused slots get z: the first pass writes no depth)
    wp.launch(_blur_pass, dim=(n, h * w), inputs=[w, h, 0, sig, taps, wsum, z, num, den], outputs=[num, den, out],
              device=device)
    return result(out, (n, h, w), is_device(depth))


@wp.func
def _gradient(image: wp.array(dtype=float), base: int, u: int, v: int, width: int, height: int) -> float:
    # |grad I| in grey levels per pixel: central differences, one-sided at the border.
    ul = wp.max(u - 1, 0)
    ur = wp.min(u + 1, width - 1)
    vu = wp.max(v - 1, 0)
    vd = wp.min(v + 1, height - 1)
    gx = (image[base + v * width + ur] - image[base + v * width + ul]) / float(wp.max(ur - ul, 1))
    gy = (image[base + vd * width + u] - image[base + vu * width + u]) / float(wp.max(vd - vu, 1))
    return wp.sqrt(gx * gx + gy * gy)


@wp.kernel
def _textureless_kernel(
    width: int,
    height: int,
    grad_min: float,
    p_drop: float,
    key: int,
    image_in: wp.array(dtype=float),
    depth_in: wp.array(dtype=float),
    depth_out: wp.array(dtype=float),
):
    # Stereo matching fails on flat intensity: where the central-difference gradient of
    # the (left) image is below grad_min (grey levels per pixel), drop with p_drop.
    c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    base = c * width * height
    z = depth_in[base + pix]
    if z > 0.0 and _gradient(image_in, base, u, v, width, height) < grad_min:
        state = wp.rand_init(key, base + pix)
        if wp.randf(state) < p_drop:
            z = 0.0
    depth_out[base + pix] = z


def textureless_dropout(depth, image, *, grad_min: float = 5.0, p_drop: float = 0.10, seed: int = 0,
                        frame: int = 0, device: str = "cpu"):
    """Spec 10.2.2: 10 % dropout where |grad I| < 5. depth, image (N, H, W), same size,
    numpy or Warp (rapid_kernels.arrays; the result follows ``depth``)."""
    d, (n, h, w) = images(depth, "textureless_dropout: depth", device)
    im, ishape = images(image, "textureless_dropout: image", device)
    if ishape != (n, h, w):
        raise ValueError(f"textureless_dropout: depth {(n, h, w)} and image {ishape} differ")
    out = wp.empty(d.size, dtype=float, device=device)
    wp.launch(_textureless_kernel, dim=(n, h * w),
              inputs=[w, h, float(grad_min), float(p_drop), stream_key(seed, frame, STREAM_TEXTURELESS), im, d],
              outputs=[out], device=device)
    return result(out, (n, h, w), is_device(depth))


# ---- the model on a downsampled grid -------------------------------------------------------
@wp.kernel
def _footprint_kernel(
    width: int,
    height: int,
    out_w: int,
    out_h: int,
    grad_min: float,
    specular_metallic: float,
    # Data in (full resolution):
    depth_in: wp.array(dtype=float),
    obj_in: wp.array(dtype=wp.int32),
    metallic_in: wp.array(dtype=float),
    image_in: wp.array(dtype=float),
    # Out (output grid):
    textureless_out: wp.array(dtype=float),
    specular_out: wp.array(dtype=float),
):
    # Output pixel (x, y) covers the source box [x W / w, (x + 1) W / w) x [y H / h, ...)
    # (at least one pixel), centred where the bilinear downsample samples it.
    c, pix = wp.tid()
    y = pix // out_w
    x = pix - y * out_w
    u0 = x * width // out_w
    u1 = wp.min(wp.max((x + 1) * width // out_w, u0 + 1), width)
    v0 = y * height // out_h
    v1 = wp.min(wp.max((y + 1) * height // out_h, v0 + 1), height)
    base = c * width * height
    n_valid = int(0)
    n_flat = int(0)
    n_spec = int(0)
    for v in range(v0, v1):
        for u in range(u0, u1):
            q = base + v * width + u
            if depth_in[q] > 0.0:
                n_valid += 1
                if _gradient(image_in, base, u, v, width, height) < grad_min:
                    n_flat += 1
                o = obj_in[q]
                if o >= 0 and metallic_in[o] > specular_metallic:
                    n_spec += 1
    t = c * out_w * out_h + pix
    textureless_out[t] = float(n_flat) / float(wp.max(n_valid, 1))
    specular_out[t] = float(n_spec) / float(wp.max(n_valid, 1))


def footprint_shares(depth, obj, metallic, image, out_shape, *, grad_min: float = 5.0,
                     specular_metallic: float = 0.7, device: str = "cpu"):
    """The textureless and specular masks of 10.2.2, computed at full resolution and
    carried to an output grid: for each output pixel, the share of the pixels with a
    return (depth > 0) in its source footprint (the box of source pixels it covers,
    centred where ``downsample_depth`` samples) whose left-image gradient is below
    ``grad_min`` grey levels per pixel (textureless), or whose hit object's metallic
    exceeds ``specular_metallic`` (specular); 0 where the footprint has no return.

    A share rather than the mask at the pixel's centre: the expected count of dropped
    output pixels over any region is then the dropout probability times the masked area,
    wherever mask edges fall on the output grid, and one noisy gradient pixel cannot
    decide a 10 x 7.5 pixel footprint. At out_shape == (H, W) the footprint is the pixel
    itself and the shares are the 0/1 masks.

    depth (N, H, W) m, obj (N, H, W) hit object ids (-1 none, < -1 moving obstacles, never
    specular), metallic (O,) per object, image (N, H, W) grey levels; out_shape (h, w).
    Returns (textureless, specular), each (N, h, w) in [0, 1], numpy or Warp following
    ``depth`` (rapid_kernels.arrays)."""
    d, (n, h, w) = images(depth, "footprint_shares: depth", device)
    im, ishape = images(image, "footprint_shares: image", device)
    o = flat(obj, wp.int32, device, "footprint_shares: obj")
    if ishape != (n, h, w) or o.size != d.size:
        raise ValueError(f"footprint_shares: depth {(n, h, w)}, image {ishape} and obj {shape_of(obj)} differ")
    oh, ow = (int(s) for s in out_shape)
    met = np.asarray(metallic, np.float32).reshape(-1)
    if met.size == 0:
        met = np.zeros(1, np.float32)
    tex = wp.empty(n * oh * ow, dtype=float, device=device)
    spec = wp.empty(n * oh * ow, dtype=float, device=device)
    wp.launch(_footprint_kernel, dim=(n, oh * ow),
              inputs=[w, h, ow, oh, float(grad_min), float(specular_metallic), d, o,
                      wp.array(met, dtype=float, device=device), im],
              outputs=[tex, spec], device=device)
    on_device = is_device(depth)
    return result(tex, (n, oh, ow), on_device), result(spec, (n, oh, ow), on_device)


@wp.kernel
def _model_kernel(
    sigma0: float,
    k_d: float,
    p_drop: float,
    p_specular: float,
    p_textureless: float,
    min_range: float,
    max_range: float,
    key: int,
    # Data in:
    depth_in: wp.array(dtype=float),
    textureless_in: wp.array(dtype=float),
    specular_in: wp.array(dtype=float),
    # Out:
    depth_out: wp.array(dtype=float),
):
    t = wp.tid()
    z = depth_in[t]
    if z <= 0.0:
        depth_out[t] = 0.0
        return
    state = wp.rand_init(key, t)
    zn = z + (sigma0 + k_d * z) * wp.randn(state)
    # Three draws, always taken: each dropout is independent of the others and of the masks.
    drop = wp.randf(state) < p_drop
    if wp.randf(state) < p_specular * specular_in[t]:
        drop = True
    if wp.randf(state) < p_textureless * textureless_in[t]:
        drop = True
    if drop or zn < min_range or zn > max_range:
        zn = 0.0
    depth_out[t] = zn


def apply_noise_model(depth, textureless, specular, *, params: NoiseParams | None = None,
                      p_textureless: float = 0.10, illuminance_lux: float = 1e4, seed: int = 0, frame: int = 0,
                      device: str = "cpu"):
    """The whole 10.2.2 model on one grid (the depth camera's output frame): per pixel with
    a return z (m), z + N(0, sigma0 + k_d z) (eq. 77; params.sigma0 = k_d = 0 for none),
    then dropout with p_drop, with p_specular * specular and with p_textureless *
    textureless (independent draws; the shares from ``footprint_shares``), then the range
    clip. depth, textureless, specular (N, h, w) (m, shares in [0, 1]), numpy or Warp; the
    result follows ``depth``. Stream (seed, frame, STREAM_NOISE_MODEL), offset the flat
    pixel index."""
    p = params or NoiseParams()
    d, shape = images(depth, "apply_noise_model: depth", device)
    tx, tshape = images(textureless, "apply_noise_model: textureless", device)
    sp, sshape = images(specular, "apply_noise_model: specular", device)
    if tshape != shape or sshape != shape:
        raise ValueError(f"apply_noise_model: depth {shape}, textureless {tshape} and specular {sshape} differ")
    out = wp.empty(d.size, dtype=float, device=device)
    wp.launch(_model_kernel, dim=d.size,
              inputs=[_sigma0(p, illuminance_lux), p.k_d, p.p_drop, p.p_specular, float(p_textureless), p.min_range,
                      p.max_range, stream_key(seed, frame, STREAM_NOISE_MODEL), d, tx, sp],
              outputs=[out], device=device)
    return result(out, shape, is_device(depth))
