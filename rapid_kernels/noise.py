"""Depth noise and dropout of spec 10.2.2 (the ``analytic`` depth mode), batched.

Per pixel with a return z (m): z' = z + N(0, sigma(z)), sigma = sigma0 + k_d z (eq. 77),
sigma0 raised to ``sigma0_low_light`` when the scene's illuminance is below
``low_light_lux``; the pixel drops out (reads 0) with probability ``p_drop`` (5 %), and
with ``p_specular`` (30 %) more where the hit surface's metallic exceeds
``specular_metallic`` (0.7). Results outside [min_range, max_range] read 0. Random numbers
come from Warp's counter-based generator keyed by (seed, frame, camera, pixel), so a
frame is reproducible and independent of thread order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .arrays import flat, images, is_device, result, shape_of
from .imageops import sort_prefix, vec9

wp.set_module_options({"enable_backward": False})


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


@wp.kernel
def _noise_kernel(
    sigma0: float,
    k_d: float,
    p_drop: float,
    p_specular: float,
    specular_metallic: float,
    min_range: float,
    max_range: float,
    seed: int,
    frame: int,
    npix: int,
    # Data in:
    depth_in: wp.array(dtype=float),
    obj_in: wp.array(dtype=wp.int32),
    metallic_in: wp.array(dtype=float),
    # Out:
    depth_out: wp.array(dtype=float),
):
    t = wp.tid()
    z = depth_in[t]
    if z <= 0.0:
        depth_out[t] = 0.0
        return
    state = wp.rand_init(seed, frame * 1000003 + t)
    zn = z + (sigma0 + k_d * z) * wp.randn(state)
    drop = wp.randf(state) < p_drop
    o = obj_in[t]
    if o >= 0 and metallic_in[o] > specular_metallic:
        if wp.randf(state) < p_specular:
            drop = True
    if drop or zn < min_range or zn > max_range:
        zn = 0.0
    depth_out[t] = zn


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
    sigma0 = p.sigma0_low_light if illuminance_lux < p.low_light_lux else p.sigma0
    out = wp.empty(d.size, dtype=float, device=device)
    wp.launch(_noise_kernel, dim=d.size,
              inputs=[float(sigma0), p.k_d, p.p_drop, p.p_specular, p.specular_metallic, p.min_range, p.max_range,
                      int(seed), int(frame), int(shape[-1] * shape[-2]) if len(shape) >= 2 else d.size,
                      d, o, wp.array(met, dtype=float, device=device)],
              outputs=[out], device=device)
    return result(out, shape, is_device(depth))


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
def _blur_finish(depth_in: wp.array(dtype=float), num_in: wp.array(dtype=float), den_in: wp.array(dtype=float),
                 depth_out: wp.array(dtype=float)):
    t = wp.tid()
    z = float(0.0)
    if depth_in[t] > 0.0 and den_in[t] > 1.0e-6:
        z = num_in[t] / den_in[t]
    depth_out[t] = z


def edge_fatten(depth, *, jump: float = 2.0, device: str = "cpu"):
    """3x3 median where valid depths in the window jump by more than ``jump`` m; (N, H, W),
    numpy or Warp (rapid_kernels.arrays)."""
    src, (n, h, w) = images(depth, "edge_fatten: depth", device)
    out = wp.empty_like(src)
    wp.launch(_edge_fatten_kernel, dim=(n, h * w), inputs=[w, h, float(jump), src], outputs=[out], device=device)
    return result(out, (n, h, w), is_device(depth))


@wp.kernel
def _blur_init(depth_in: wp.array(dtype=float), num_out: wp.array(dtype=float), den_out: wp.array(dtype=float)):
    t = wp.tid()
    z = depth_in[t]
    valid = float(0.0)
    if z > 0.0:
        valid = 1.0
    num_out[t] = z * valid
    den_out[t] = valid


def motion_blur(depth, speed, *, px_per_mps: float = 0.3, device: str = "cpu"):
    """Gaussian blur of width sigma = px_per_mps * |v| pixels per camera (10.2.2: kernel
    width proportional to speed), as a normalised convolution over valid pixels.
    depth (N, H, W) m (numpy or Warp, rapid_kernels.arrays), speed (N,) m/s (host)."""
    z, (n, h, w) = images(depth, "motion_blur: depth", device)
    sig = wp.array((px_per_mps * np.abs(np.asarray(speed, np.float32).reshape(n))).astype(np.float32), dtype=float,
                   device=device)
    num, den = wp.empty_like(z), wp.empty_like(z)
    wp.launch(_blur_init, dim=z.size, inputs=[z], outputs=[num, den], device=device)
    tn, td = wp.empty_like(num), wp.empty_like(den)
    wp.launch(_blur_pass, dim=(n, h * w), inputs=[w, h, 1, sig, num, den], outputs=[tn, td], device=device)
    wp.launch(_blur_pass, dim=(n, h * w), inputs=[w, h, 0, sig, tn, td], outputs=[num, den], device=device)
    out = wp.empty_like(z)
    wp.launch(_blur_finish, dim=n * h * w, inputs=[z, num, den], outputs=[out], device=device)
    return result(out, (n, h, w), is_device(depth))


@wp.kernel
def _textureless_kernel(
    width: int,
    height: int,
    grad_min: float,
    p_drop: float,
    seed: int,
    frame: int,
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
    ul = wp.max(u - 1, 0)
    ur = wp.min(u + 1, width - 1)
    vu = wp.max(v - 1, 0)
    vd = wp.min(v + 1, height - 1)
    gx = (image_in[base + v * width + ur] - image_in[base + v * width + ul]) / float(wp.max(ur - ul, 1))
    gy = (image_in[base + vd * width + u] - image_in[base + vu * width + u]) / float(wp.max(vd - vu, 1))
    z = depth_in[base + pix]
    if z > 0.0 and wp.sqrt(gx * gx + gy * gy) < grad_min:
        state = wp.rand_init(seed, frame * 1000003 + base + pix + 7777777)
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
              inputs=[w, h, float(grad_min), float(p_drop), int(seed), int(frame), im, d], outputs=[out],
              device=device)
    return result(out, (n, h, w), is_device(depth))
