"""Rain streaks on rendered intensity images (spec 3.4 / Table 2 weather: rain intensity).

Model (ours; the spec names rain but gives no model). A falling drop seen during the
exposure draws a short straight streak: the segment its projection sweeps while it
falls. Drops are sampled per (seed, frame, camera) in 3-D, in the left optical frame,
with depth ``z`` volume-uniform in ``[z_near, z_far]`` (density grows as z^2, as in a
frustum) and image position uniform over the left image widened by the drop's disparity
and streak length (so drops entering from the top or seen only by the right eye exist).
Each drop falls with the world velocity ``fall`` (m/s, default 7 m/s straight down, the
terminal speed of a ~2 mm drop) for ``exposure`` seconds; its streak is the projection of
that segment into each eye. The *same* drops are drawn in both eyes: the right eye (at
``eye_offset = baseline`` along the optical +x) sees each streak shifted by its own
disparity f b / z, which is what a real stereo pair sees (near drops are far apart in
the two images and so do not match: SGM sees them as noise). A streak is hidden where the
eye's ray-cast scene depth is nearer than the drop.

The number of drops is ``round(intensity * drops)`` (``drops`` at intensity 1; about 100
visible drops per m^3 in heavy rain over the ~14 m^3 of a 72 deg camera's frustum between
0.3 and 3 m). Each drop is bright (probability ``p_bright``: drops refract a wide cone of
the brighter sky, Garg & Nayar 2004) or dark, with opacity ``alpha * U(0.5, 1)``. A pixel
under several streaks takes the most opaque one (an integer atomic max, so the result is
order independent and bitwise deterministic on every device); the composite is
``I' = I (1 - a) + a * level``. The physical opacity of a streak is about drop diameter /
(speed * exposure), a few percent: ``alpha`` is larger by default (ours) so that rain is
a visible perturbation; set it lower for faint rain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from .arrays import flat, is_device, shape_of
from .camera import Intrinsics

wp.set_module_options({"enable_backward": False})

_ALPHA_BITS = 20  # opacity quantisation of the atomic-max key (1e-6 resolution)
_ALPHA_SCALE = wp.constant(float(1 << _ALPHA_BITS))


@dataclass(frozen=True)
class RainParams:
    """Streak model parameters. drops: drops at intensity 1; z_near/z_far m; fall (3,) world
    velocity m/s; exposure s; alpha max opacity in [0, 1]; p_bright share of bright
    drops; bright/dark grey levels in [0, 255]."""

    drops: int = 1500
    z_near: float = 0.3
    z_far: float = 3.0
    fall: tuple = (0.0, 0.0, -7.0)
    exposure: float = 0.008
    alpha: float = 0.35
    p_bright: float = 0.8
    bright: float = 235.0
    dark: float = 30.0

    def __post_init__(self):
        if self.drops < 0 or not 0.0 < self.z_near < self.z_far or self.exposure <= 0.0:
            raise ValueError(f"RainParams: need drops >= 0, 0 < z_near < z_far, exposure > 0; got {self}")
        if not (0.0 <= self.alpha <= 1.0 and 0.0 <= self.p_bright <= 1.0):
            raise ValueError(f"RainParams: alpha and p_bright must lie in [0, 1]; got {self}")


@wp.kernel
def _rain_drops_kernel(
    # Model:
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    baseline: float,
    max_drops: int,
    z_near: float,
    z_far: float,
    speed: float,
    exposure: float,
    alpha: float,
    p_bright: float,
    seed: int,
    # Out:
    drops_out: wp.array2d(dtype=wp.vec4),
):
    c, d = wp.tid()
    # One stream per (seed, camera, drop): drop d is the same whatever the intensity (more
    # rain adds drops, it does not move them) and the same for both eyes.
    state = wp.rand_init(seed, c * max_drops + d)
    r_z = wp.randf(state)
    r_u = wp.randf(state)
    r_v = wp.randf(state)
    r_a = wp.randf(state)
    r_b = wp.randf(state)
    zn3 = z_near * z_near * z_near
    z = wp.pow(zn3 + r_z * (z_far * z_far * z_far - zn3), 1.0 / 3.0)  # volume-uniform depth
    streak = fx * speed * exposure / z  # upper bound of the streak length (px)
    disp = fx * baseline / z
    u0 = -disp - streak + r_u * (float(width) + disp + 2.0 * streak)
    v0 = -streak + r_v * (float(height) + 2.0 * streak)
    a = alpha * (0.5 + 0.5 * r_a)
    if r_b >= p_bright:
        a = -a  # dark drop
    drops_out[c, d] = wp.vec4((u0 - cx) / fx * z, (v0 - cy) / fy * z, z, a)


@wp.kernel
def _rain_splat_kernel(
    # Model:
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    eye_offset: float,
    n_samples: int,
    z_near: float,
    fall: wp.vec3,
    exposure: float,
    # Data in:
    drops_in: wp.array2d(dtype=wp.vec4),
    cam_rot_in: wp.array(dtype=wp.quat),
    depth_in: wp.array(dtype=float),
    # Out:
    key_out: wp.array(dtype=wp.int32),
):
    c, d, s = wp.tid()
    dr = drops_in[c, d]
    vel = wp.quat_rotate_inv(cam_rot_in[c], fall)  # optical-frame velocity (camera motion ignored)
    frac = (float(s) + 0.5) / float(n_samples)
    p = wp.vec3(dr[0], dr[1], dr[2]) + vel * (exposure * frac) - wp.vec3(eye_offset, 0.0, 0.0)
    if p[2] < 0.5 * z_near:
        return
    u = fx * p[0] / p[2] + cx
    v = fy * p[1] / p[2] + cy
    if u < 0.0 or v < 0.0 or u >= float(width) or v >= float(height):
        return
    t = c * width * height + int(v) * width + int(u)
    zs = depth_in[t]
    if zs > 0.0 and zs < p[2]:
        return  # the scene surface is in front of the drop
    bright = int(0)
    if dr[3] > 0.0:
        bright = 1
    key = int(wp.abs(dr[3]) * _ALPHA_SCALE) * 2 + bright
    if key > 1:
        wp.atomic_max(key_out, t, key)


@wp.func
def _decode(key: int, bright: float, dark: float) -> wp.vec2:
    """(opacity, level) of an atomic-max key."""
    level = dark
    if key % 2 == 1:
        level = bright
    return wp.vec2(float(key // 2) / _ALPHA_SCALE, level)


@wp.kernel
def _rain_composite_kernel(
    # Model:
    bright: float,
    dark: float,
    want_rgb: int,
    # Data in:
    key_in: wp.array(dtype=wp.int32),
    # Out (in place):
    image_io: wp.array(dtype=float),
    rgb_io: wp.array(dtype=wp.vec3),
):
    t = wp.tid()
    key = key_in[t]
    if key <= 1:
        return
    al = _decode(key, bright, dark)
    image_io[t] = image_io[t] * (1.0 - al[0]) + al[0] * al[1]
    if want_rgb != 0:
        rgb_io[t] = rgb_io[t] * (1.0 - al[0]) + wp.vec3(al[1], al[1], al[1]) * al[0]


def rain_seed(seed: int, frame: int) -> int:
    """The Warp RNG seed of (episode seed, frame): a 31-bit mix, so frames differ."""
    h = (int(seed) * 0x9E3779B1 + int(frame) * 0x85EBCA77 + 0x165667B1) & 0xFFFFFFFF
    h ^= h >> 15
    h = (h * 0x2C1B3C6D) & 0xFFFFFFFF
    return int(h ^ (h >> 13)) & 0x7FFFFFFF


def streak_samples(intr: Intrinsics, params: RainParams) -> int:
    """Samples per streak: one per pixel of the longest streak (a drop at z_near)."""
    longest = intr.fx * float(np.linalg.norm(params.fall)) * params.exposure / params.z_near
    return int(min(max(math.ceil(longest) + 1, 2), 512))


def sample_drops(n: int, intensity: float, intr: Intrinsics, *, baseline: float = 0.075,
                 params: RainParams | None = None, seed: int = 0, frame: int = 0, device: str = "cpu"):
    """The drops of one frame for N cameras: a Warp array (N, D) of vec4 (x, y, z m in the
    left optical frame at the start of the exposure, signed opacity: > 0 bright, < 0 dark),
    D = round(intensity * params.drops). Drawn once and shared by both eyes."""
    params = params or RainParams()
    if not 0.0 <= intensity <= 1.0:
        raise ValueError(f"sample_drops: intensity must lie in [0, 1], got {intensity}")
    nd = int(round(intensity * params.drops))
    drops = wp.zeros((int(n), nd), dtype=wp.vec4, device=device)
    if nd > 0 and n > 0:
        wp.launch(_rain_drops_kernel, dim=(int(n), nd),
                  inputs=[intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height, float(baseline),
                          int(params.drops), float(params.z_near), float(params.z_far),
                          float(np.linalg.norm(params.fall)), float(params.exposure), float(params.alpha),
                          float(params.p_bright), rain_seed(seed, frame)],
                  outputs=[drops], device=device)
    return drops


def rain_keys_reference(drops, depth, cam_quat, intr: Intrinsics, *, eye_offset: float = 0.0,
                        params: RainParams | None = None) -> np.ndarray:
    """numpy reference of the splat: (N, H, W) int keys (2 * quantised opacity + bright)."""
    from .shapes import quat_to_matrix

    params = params or RainParams()
    drops = np.asarray(drops, np.float64)
    n = drops.shape[0]
    keys = np.zeros((n, intr.height, intr.width), np.int64)
    ns = streak_samples(intr, params)
    frac = (np.arange(ns) + 0.5) / ns
    R = quat_to_matrix(np.asarray(cam_quat, np.float64).reshape(n, 4))
    for c in range(n):
        vel = R[c].T @ np.asarray(params.fall, np.float64)
        for dr in drops[c]:
            p = dr[None, :3] + vel[None] * (params.exposure * frac[:, None]) - np.array([eye_offset, 0.0, 0.0])
            p = p[p[:, 2] >= 0.5 * params.z_near]
            u = intr.fx * p[:, 0] / p[:, 2] + intr.cx
            v = intr.fy * p[:, 1] / p[:, 2] + intr.cy
            ok = (u >= 0) & (v >= 0) & (u < intr.width) & (v < intr.height)
            iu, iv, zs = u[ok].astype(int), v[ok].astype(int), p[ok, 2]
            scene = depth[c, iv, iu]
            vis = ~((scene > 0) & (scene < zs))
            key = int(abs(dr[3]) * float(1 << _ALPHA_BITS)) * 2 + int(dr[3] > 0)
            if key > 1:
                np.maximum.at(keys[c], (iv[vis], iu[vis]), key)
    return keys


def rain_keys(drops, depth, cam_quat, intr: Intrinsics, *, eye_offset: float = 0.0,
              params: RainParams | None = None, device: str = "cpu"):
    """Splat the drops into one eye: Warp int32 keys (N * H * W,), 0 = no streak."""
    params = params or RainParams()
    if not isinstance(drops, wp.array):
        drops = wp.array(np.asarray(drops, np.float32), dtype=wp.vec4, device=device)
    n, nd = drops.shape
    keys = wp.zeros(n * intr.height * intr.width, dtype=wp.int32, device=device)
    if nd == 0 or n == 0:
        return keys
    cq = np.asarray(cam_quat, np.float32).reshape(n, 4)
    dz = flat(depth, wp.float32, device, "rain_keys: depth")
    if dz.size != keys.shape[0]:
        raise ValueError(f"rain_keys: depth must be (N, {intr.height}, {intr.width}) with N = {n}")
    ns = streak_samples(intr, params)
    wp.launch(_rain_splat_kernel, dim=(n, nd, ns),
              inputs=[intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height, float(eye_offset), ns,
                      float(params.z_near), wp.vec3(*params.fall), float(params.exposure), drops,
                      wp.array(cq, dtype=wp.quat, device=device), dz],
              outputs=[keys], device=device)
    return keys


def add_rain(image, depth, cam_quat, intensity: float, intr: Intrinsics, *, eye_offset: float = 0.0,
             baseline: float = 0.075, rgb=None, drops=None, params: RainParams | None = None, seed: int = 0,
             frame: int = 0, device: str = "cpu"):
    """Composite rain streaks on grey images (N, H, W) in [0, 255] (and optionally the same
    eye's RGB images (N, H, W, 3)). depth (N, H, W) m is the eye's ray-cast z-depth (0 = no
    return) for occlusion; cam_quat (N, 4) xyzw the left optical frames' orientations in the
    world; intensity in [0, 1]; eye_offset m along the left optical +x (0 left, baseline
    right). drops: from ``sample_drops`` (pass the same drops to both eyes); drawn from
    (seed, frame) when None. Returns new arrays (image, rgb or None); intensity 0 returns
    copies unchanged. Warp arrays in (image, depth; rgb as vec3 (N, H, W)), Warp arrays
    out (rapid_kernels.arrays)."""
    params = params or RainParams()
    if not 0.0 <= intensity <= 1.0:
        raise ValueError(f"add_rain: intensity must lie in [0, 1], got {intensity}")
    on_dev = is_device(image)
    shape = shape_of(image)
    if len(shape) != 3 or shape[1:] != (intr.height, intr.width):
        raise ValueError(f"add_rain: image must be (N, {intr.height}, {intr.width}), got {shape}")
    n = shape[0]
    if rgb is not None and shape_of(rgb) != (shape if is_device(rgb) else shape + (3,)):  # Warp: vec3 (N, H, W)
        raise ValueError(f"add_rain: rgb must be {shape + (3,)}, got {shape_of(rgb)}")
    if shape_of(depth) != shape:
        raise ValueError(f"add_rain: depth must be {shape}, got {shape_of(depth)}")
    # Fresh arrays: the composite writes in place.
    img_w = wp.clone(flat(image, wp.float32, device, "add_rain: image")) if on_dev else \
        wp.array(np.ascontiguousarray(image, np.float32).reshape(-1), dtype=float, device=device)
    rgb_w = None
    if rgb is not None:
        rgb_w = wp.clone(rgb.reshape((rgb.size,))) if is_device(rgb) else \
            wp.array(np.ascontiguousarray(rgb, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)

    def out():
        col = None
        if rgb_w is not None:
            col = rgb_w.reshape(shape) if on_dev else rgb_w.numpy().reshape(shape + (3,)).copy()
        return (img_w.reshape(shape) if on_dev else img_w.numpy().reshape(shape).copy()), col

    if intensity == 0.0 or params.drops == 0:
        return out()
    if drops is None:
        drops = sample_drops(n, intensity, intr, baseline=baseline, params=params, seed=seed, frame=frame,
                             device=device)
    keys = rain_keys(drops, depth, cam_quat, intr, eye_offset=eye_offset, params=params, device=device)
    wp.launch(_rain_composite_kernel, dim=img_w.size,
              inputs=[float(params.bright), float(params.dark), int(rgb_w is not None), keys],
              outputs=[img_w, rgb_w if rgb_w is not None else wp.zeros(1, dtype=wp.vec3, device=device)],
              device=device)
    return out()
