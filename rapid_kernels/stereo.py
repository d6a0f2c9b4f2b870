"""Stereo intensity rendering (spec 3.5.2 step 1): left and right grey images (and the
left RGB image) of the exact scene primitives, for N camera pairs.

Each eye is ray cast with :class:`DepthRenderer` (the right eye sits ``baseline`` metres
along the left optical frame's +x). A hit is shaded from its object's material (eq. 78:
albedo, roughness, metallic; the category tint for RGB):

- base colour ``c = albedo * tex`` (grey) or ``albedo * tex * tint`` (RGB channels), with
  ``tex = 1 - contrast + contrast * perlin`` a Perlin texture evaluated in the
  *primitive's* frame, so both eyes and every frame see the same pattern on the surface;
- ``shading="pbr"`` (default): ``I = ambient * c + (1 - ambient) * n.l * (c (1 - metallic)
  + pi * D G F / (4 n.l n.v))``, a Lambert diffuse term scaled by (1 - metallic) plus a
  GGX (Trowbridge-Reitz) specular lobe: D with alpha = roughness^2, Smith-Schlick G with
  k = (roughness + 1)^2 / 8, Schlick F with F0 = 0.04 (1 - metallic) + c metallic. The sun
  (unit vector ``l`` towards it) has irradiance scaled so that a white Lambert surface
  facing it reads 1; ``ambient`` is the sky's share. The specular lobe depends on the view
  direction ``v``, so the eyes differ slightly on glossy surfaces, as real ones do;
- ``shading="lambert"``: ``I = c (ambient + (1 - ambient) n.l)`` (no specular);
- exponential fog ``I = I exp(-fog z) + haze (1 - exp(-fog z))``.

The normal ``n`` is the gradient of the primitive's exact signed distance. Images are
8-bit-scaled floats in [0, 255] (grey (N, H, W), RGB (N, H, W, 3)); rain streaks
(:mod:`rapid_kernels.rain`) are composited on request; sensor noise is added by the
caller (see ``add_image_noise``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .arrays import flat, is_device, result, shape_of
from .depth import DepthRenderer, Obstacles, Pinhole, PrimScene, RowPoses, pixel_dir, row_fraction, row_pose
from .geometry import sdf_primitive
from .noise import STREAM_IMAGE, stream_key
from .rain import RainParams, add_rain, sample_drops

wp.set_module_options({"enable_backward": False})

SHADING_MODELS = ("pbr", "lambert")


@wp.func
def ggx_terms(n: wp.vec3, l: wp.vec3, v: wp.vec3, roughness: float) -> wp.vec3:
    """(n.l, D G / (4 n.l n.v), (1 - v.h)^5) of the GGX lobe for unit normal n, light l
    and view v (all pointing away from the surface). Roughness is clamped to [0.03, 1]
    (a perfect mirror's D is a delta that a pixel cannot sample)."""
    nl = wp.max(wp.dot(n, l), 0.0)
    nv = wp.max(wp.dot(n, v), 1.0e-4)
    h = wp.normalize(l + v)
    nh = wp.max(wp.dot(n, h), 0.0)
    vh = wp.max(wp.dot(v, h), 0.0)
    r = wp.clamp(roughness, 0.03, 1.0)
    a2 = r * r * r * r  # alpha = roughness^2 (perceptual roughness), D uses alpha^2
    den = nh * nh * (a2 - 1.0) + 1.0
    dist = a2 / (wp.pi * den * den)
    k = (r + 1.0) * (r + 1.0) / 8.0
    geo = (nl / (nl * (1.0 - k) + k)) * (nv / (nv * (1.0 - k) + k))
    spec = dist * geo / (4.0 * wp.max(nl, 1.0e-4) * nv)
    f = 1.0 - vh
    return wp.vec3(nl, spec, f * f * f * f * f)


@wp.func
def shade_channel(c: float, metallic: float, terms: wp.vec3, ambient: float, pbr: int) -> float:
    """Radiance (1 = white Lambert facing the sun) of one colour channel of base colour c."""
    if pbr == 0:
        return c * (ambient + (1.0 - ambient) * terms[0])
    f0 = 0.04 * (1.0 - metallic) + c * metallic
    fres = f0 + (1.0 - f0) * terms[2]
    return ambient * c + (1.0 - ambient) * terms[0] * (c * (1.0 - metallic) + wp.pi * terms[1] * fres)


# The IR dot projector (Oak-D Pro's active stereo): dots on a jittered grid in the
# projector's image plane, one cell every DOT_PITCH (tan units: 4 px of a 640 px, 72 deg
# camera), a dot in DOT_FILL of the cells, a Gaussian of DOT_SIGMA cells. Fixed to the
# projector, so a dot lands on the same surface point in both eyes and SGM can match it.
DOT_PITCH = 4.0 / 440.4
DOT_FILL = 0.5
DOT_SIGMA = 0.2
# The hash's odd multipliers as uint32 constants (literals above 2^31 would be int32).
_M1 = wp.constant(wp.uint32(0x7FEB352D))
_M2 = wp.constant(wp.uint32(0x846CA68B))
_M3 = wp.constant(wp.uint32(0x9E3779B1))
_M4 = wp.constant(wp.uint32(0x632BE5AB))


@wp.func
def _mix32(x: wp.uint32) -> wp.uint32:
    # lowbias32 (Chris Wellons): a full-avalanche 32-bit integer hash.
    x = x ^ (x >> wp.uint32(16))
    x = x * _M1
    x = x ^ (x >> wp.uint32(15))
    x = x * _M2
    return x ^ (x >> wp.uint32(16))


@wp.func
def _cell_hash(i: int, j: int) -> wp.uint32:
    return _mix32(wp.uint32(i) * _M3 + _mix32(wp.uint32(j) + _M4))


@wp.func
def ir_dots(a: float, b: float) -> float:
    """The dot pattern in [0, 1] at projector-plane coordinates (a, b) in cells (tan of
    the ray's angle / DOT_PITCH): the sum over the 2 x 2 nearest cells of their dots."""
    i0 = int(wp.floor(a - 0.5))
    j0 = int(wp.floor(b - 0.5))
    val = float(0.0)
    for dj in range(2):
        for di in range(2):
            h = _cell_hash(i0 + di, j0 + dj)
            if float(h & wp.uint32(0xFF)) < DOT_FILL * 256.0:
                # centre jittered in the cell's middle half: farther cells' dots are < 1e-3 here
                cx = float(i0 + di) + 0.25 + 0.5 * float((h >> wp.uint32(8)) & wp.uint32(0xFFF)) / 4096.0
                cy = float(j0 + dj) + 0.25 + 0.5 * float((h >> wp.uint32(20)) & wp.uint32(0xFFF)) / 4096.0
                r2 = (a - cx) * (a - cx) + (b - cy) * (b - cy)
                val += wp.exp(-0.5 * r2 / (DOT_SIGMA * DOT_SIGMA))
    return wp.min(val, 1.0)


def ir_dots_reference(a, b):
    """numpy reference of ``ir_dots`` (same hash, float64) on arrays a, b (cells)."""
    def mix(x):
        x = x ^ (x >> np.uint32(16))
        x = x * np.uint32(0x7FEB352D)
        x = x ^ (x >> np.uint32(15))
        x = x * np.uint32(0x846CA68B)
        return x ^ (x >> np.uint32(16))

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    i0, j0 = np.floor(a - 0.5).astype(np.int64), np.floor(b - 0.5).astype(np.int64)
    val = np.zeros(np.broadcast(a, b).shape)
    with np.errstate(over="ignore"):
        for dj in range(2):
            for di in range(2):
                i, j = (i0 + di).astype(np.uint32), (j0 + dj).astype(np.uint32)
                h = mix(i * np.uint32(0x9E3779B1) + mix(j + np.uint32(0x632BE5AB)))
                on = (h & np.uint32(0xFF)).astype(np.float64) < DOT_FILL * 256.0
                cx = (i0 + di) + 0.25 + 0.5 * ((h >> np.uint32(8)) & np.uint32(0xFFF)) / 4096.0
                cy = (j0 + dj) + 0.25 + 0.5 * ((h >> np.uint32(20)) & np.uint32(0xFFF)) / 4096.0
                val += np.where(on, np.exp(-0.5 * ((a - cx) ** 2 + (b - cy) ** 2) / DOT_SIGMA**2), 0.0)
    return np.minimum(val, 1.0)


@wp.struct
class Materials:
    """Per-object (static objects) or per-obstacle (moving ones) materials, each (O,):
    albedo, roughness, metallic in [0, 1], RGB tint in [0, 1], Perlin texture seed."""

    albedo: wp.array(dtype=float)
    roughness: wp.array(dtype=float)
    metallic: wp.array(dtype=float)
    tint: wp.array(dtype=wp.vec3)
    seed: wp.array(dtype=wp.int32)


@wp.func
def sdf_normal(kind: int, pos: wp.vec3, rot: wp.quat, prm: wp.vec4, x: wp.vec3) -> wp.vec3:
    """Unit outward normal at x: the gradient of the shape's exact signed distance (central differences)."""
    e = 1.0e-3
    ex = wp.vec3(e, 0.0, 0.0)
    ey = wp.vec3(0.0, e, 0.0)
    ez = wp.vec3(0.0, 0.0, e)
    return wp.normalize(wp.vec3(
        sdf_primitive(kind, pos, rot, prm, x + ex) - sdf_primitive(kind, pos, rot, prm, x - ex),
        sdf_primitive(kind, pos, rot, prm, x + ey) - sdf_primitive(kind, pos, rot, prm, x - ey),
        sdf_primitive(kind, pos, rot, prm, x + ez) - sdf_primitive(kind, pos, rot, prm, x - ez)))


@wp.kernel
def _shade_kernel(
    # Model:
    scene: PrimScene,
    mats: Materials,
    cam: Pinhole,
    tex_scale: float,
    tex_contrast: float,
    sun: wp.vec3,
    ambient: float,
    fog: float,
    haze: float,
    pbr: int,
    want_rgb: int,
    dots: float,
    dots_offset: float,
    # Data in: the poses, obstacles and hits of the eye's last cast (DepthRenderer.render)
    poses: RowPoses,
    obs: Obstacles,
    obs_mats: Materials,
    depth_in: wp.array(dtype=float),
    obj_in: wp.array(dtype=wp.int32),
    prim_in: wp.array(dtype=wp.int32),
    # Out:
    image_out: wp.array(dtype=float),
    rgb_out: wp.array(dtype=wp.vec3),
):
    c, pix = wp.tid()
    t = c * (cam.width * cam.height) + pix
    z = depth_in[t]
    p = prim_in[t]
    h = obj_in[t]
    if z <= 0.0 or (p < 0 and h > -2):
        image_out[t] = haze
        if want_rgb != 0:
            rgb_out[t] = wp.vec3(haze, haze, haze)
        return
    v = pix // cam.width
    u = pix - v * cam.width
    # The hit point from the same row pose (rolling shutter, eye offset) the cast used.
    a = row_fraction(v, cam.height)
    eye, rot = row_pose(poses.pos[c], poses.pos_end[c], poses.rot[c], poses.rot_end[c], a, poses.eye_offset)
    x = eye + wp.quat_rotate(rot, pixel_dir(cam.fx, cam.fy, cam.cx, cam.cy, u, v) * z)
    # The hit shape and its material: a static primitive, or moving obstacle k (hit id
    # -2 - k; axis-aligned, at its centre at this row's time; its own material arrays).
    kind = int(0)
    pp = wp.vec3()
    q = wp.quat_identity()
    prm = wp.vec4()
    alb = float(0.0)
    rough = float(0.0)
    m = float(0.0)
    tn = wp.vec3()
    seed = int(0)
    if p >= 0:
        o = scene.obj[p]
        kind = scene.kind[p]
        pp = scene.pos[p]
        q = scene.rot[p]
        prm = scene.params[p]
        alb = mats.albedo[o]
        rough = mats.roughness[o]
        m = mats.metallic[o]
        tn = mats.tint[o]
        seed = mats.seed[o]
    else:
        k = -2 - h
        kind = obs.kind[k]
        pp = obs.pos[k] * (1.0 - a) + obs.pos_end[k] * a
        sz = obs.size[k]
        prm = wp.vec4(sz[0], sz[1], sz[2], 0.0)
        alb = obs_mats.albedo[k]
        rough = obs_mats.roughness[k]
        m = obs_mats.metallic[k]
        tn = obs_mats.tint[k]
        seed = obs_mats.seed[k]
    # Texture in the shape's own frame: the same surface point, the same value, whatever
    # the eye, the frame or (for moving obstacles) where the obstacle has moved.
    local = wp.quat_rotate_inv(q, x - pp)
    state = wp.rand_init(seed)
    tex = 1.0 - tex_contrast + tex_contrast * wp.noise(state, local / tex_scale)
    nrm = sdf_normal(kind, pp, q, prm, x)
    view = wp.normalize(eye - x)
    terms = ggx_terms(nrm, sun, view, rough)
    base = alb * tex
    att = wp.exp(-fog * z)
    rad = shade_channel(base, m, terms, ambient, pbr)
    if dots > 0.0:
        # The IR dot projector (grey images only: the RGB sensor has an IR-cut filter):
        # irradiance dots / r^2 (relative to the scene's) on a diffuse surface, in the dots
        # of the projector's pattern; it sits dots_offset along the row's optical +x.
        prj, _ = row_pose(poses.pos[c], poses.pos_end[c], poses.rot[c], poses.rot_end[c], a, dots_offset)
        to_p = prj - x
        r2 = wp.max(wp.dot(to_p, to_p), 1.0e-6)
        e = dots * wp.max(wp.dot(nrm, to_p), 0.0) / (r2 * wp.sqrt(r2))
        if 255.0 * alb * e > 0.25:  # else below a quarter grey level: skip the pattern
            d = wp.quat_rotate_inv(rot, x - prj)
            if d[2] > 1.0e-6:
                rad += alb * e * ir_dots(d[0] / (d[2] * DOT_PITCH), d[1] / (d[2] * DOT_PITCH))
    i = 255.0 * wp.clamp(rad, 0.0, 1.0)
    image_out[t] = i * att + haze * (1.0 - att)
    if want_rgb != 0:
        r = 255.0 * wp.clamp(shade_channel(base * tn[0], m, terms, ambient, pbr), 0.0, 1.0)
        g = 255.0 * wp.clamp(shade_channel(base * tn[1], m, terms, ambient, pbr), 0.0, 1.0)
        b = 255.0 * wp.clamp(shade_channel(base * tn[2], m, terms, ambient, pbr), 0.0, 1.0)
        rgb_out[t] = wp.vec3(r, g, b) * att + wp.vec3(haze, haze, haze) * (1.0 - att)


def shade_reference(base, metallic, roughness, normal, light, view, ambient: float, *, pbr: bool = True):
    """numpy (float64) reference of the shading: radiance (1 = white Lambert facing the sun,
    before the 255 scale, clipping and fog) of base colour ``base`` (...,) with per-pixel
    metallic, roughness (...,) and unit vectors normal, light, view (..., 3)."""
    base = np.asarray(base, np.float64)
    n, lt, v = (np.asarray(a, np.float64) for a in (normal, light, view))
    nl = np.maximum(np.sum(n * lt, -1), 0.0)
    if not pbr:
        return base * (ambient + (1.0 - ambient) * nl)
    nv = np.maximum(np.sum(n * v, -1), 1e-4)
    h = lt + v
    h = h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-30)
    nh = np.maximum(np.sum(n * h, -1), 0.0)
    vh = np.maximum(np.sum(v * h, -1), 0.0)
    r = np.clip(roughness, 0.03, 1.0)
    a2 = r ** 4
    dist = a2 / (np.pi * (nh * nh * (a2 - 1.0) + 1.0) ** 2)
    k = (r + 1.0) ** 2 / 8.0
    geo = nl / (nl * (1 - k) + k) * nv / (nv * (1 - k) + k)
    spec = dist * geo / (4.0 * np.maximum(nl, 1e-4) * nv)
    f0 = 0.04 * (1.0 - metallic) + base * metallic
    fres = f0 + (1.0 - f0) * (1.0 - vh) ** 5
    return ambient * base + (1.0 - ambient) * nl * (base * (1.0 - metallic) + np.pi * spec * fres)


@dataclass
class StereoFrame:
    """One rendered frame of N cameras. Images are floats in [0, 255]; depth is the ray-cast
    z-depth (m, 0 = no return) of the eye; objects are hit object ids (-1 none)."""

    left: np.ndarray  # (N, H, W) grey, left eye
    depth: np.ndarray  # (N, H, W) m, left eye
    objects: np.ndarray  # (N, H, W) int32, left eye
    right: np.ndarray | None = None  # (N, H, W) grey, right eye
    right_depth: np.ndarray | None = None  # (N, H, W) m, right eye
    rgb: np.ndarray | None = None  # (N, H, W, 3) RGB, left eye

    def to_host(self) -> "StereoFrame":
        """numpy copies of a frame of Warp arrays (an RGB of vec3 becomes (N, H, W, 3))."""
        def host(a):
            return a if a is None or isinstance(a, np.ndarray) else a.numpy().copy()

        return StereoFrame(host(self.left), host(self.depth), host(self.objects), host(self.right),
                           host(self.right_depth), host(self.rgb))


def _per_object(values, n: int, default, name: str, width: int = 1) -> np.ndarray:
    if values is None:
        values = np.full((n, width) if width > 1 else n, default, np.float64)
    a = np.asarray(values, np.float64)
    want = (n, width) if width > 1 else (n,)
    if a.shape != want:
        raise ValueError(f"StereoRenderer: {name} must have shape {want}, got {a.shape}")
    return a.astype(np.float32)


def _materials(albedo, texture_seed, roughness, metallic, tint, device) -> Materials:
    alb = np.asarray(albedo, np.float64).reshape(-1)
    n = alb.shape[0]
    m = Materials()
    m.albedo = wp.array(_per_object(alb, n, 0.0, "albedo"), dtype=float, device=device)
    m.roughness = wp.array(_per_object(roughness, n, 0.5, "roughness"), dtype=float, device=device)
    m.metallic = wp.array(_per_object(metallic, n, 0.0, "metallic"), dtype=float, device=device)
    m.tint = wp.array(_per_object(tint, n, 1.0, "tint", 3), dtype=wp.vec3, device=device)
    seeds = np.asarray(texture_seed, np.int64).reshape(-1)
    if seeds.shape != (n,):
        raise ValueError(f"StereoRenderer: texture_seed must have shape {(n,)}, got {seeds.shape}")
    m.seed = wp.array((seeds % (2**31 - 1)).astype(np.int32), dtype=wp.int32, device=device)
    return m


# Moving obstacles' default material (ours: the spec gives none): a mid-grey, fairly rough
# dielectric, textured like the static objects so that SGM can match it; seeds distinct
# per obstacle and from the scenes' object seeds' usual range.
OBSTACLE_MATERIAL = dict(albedo=0.55, roughness=0.6, metallic=0.0, tint=(1.0, 1.0, 1.0), texture_seed=7_000_003)


def _obstacle_materials(k: int, material: dict | None, device) -> Materials:
    """Materials of K moving obstacles: each key of ``material`` (albedo, roughness,
    metallic, tint, texture_seed) a scalar (tint a (3,)) for all or a (K,) ((K, 3)) array;
    missing keys take OBSTACLE_MATERIAL (seeds: texture_seed + 7919 k)."""
    material = dict(material or {})
    bad = set(material) - set(OBSTACLE_MATERIAL)
    if bad:
        raise ValueError(f"StereoRenderer: unknown dyn_material keys {sorted(bad)}; allowed {sorted(OBSTACLE_MATERIAL)}")
    d = OBSTACLE_MATERIAL

    def per(key, width=1):
        v = np.asarray(material.get(key, d[key]), np.float64)
        return np.broadcast_to(v, (k, width) if width > 1 else (k,))

    seed = material.get("texture_seed", d["texture_seed"] + 7919 * np.arange(k))
    return _materials(per("albedo"), np.broadcast_to(np.asarray(seed, np.int64), (k,)), per("roughness"),
                      per("metallic"), per("tint", 3), device)


class StereoRenderer:
    """Left/right intensity (and left depth, left RGB) for N camera pairs over fixed primitives.

    Per object (O = max object id + 1): albedo (O,) in [0, 1], texture_seed (O,) int;
    keyword-only roughness (O,) in [0, 1] (default 0.5), metallic (O,) in [0, 1] (default
    0), tint (O, 3) RGB in [0, 1] (default grey 1). baseline m. shading "pbr" | "lambert".
    tex_scale (m) is the Perlin cell size on the surface, tex_contrast the texture's share
    of the base colour.
    """

    def __init__(self, kind, pos, quat, params, obj, albedo, texture_seed, intr, *, roughness=None, metallic=None,
                 tint=None, baseline: float = 0.075, device: str = "cpu", tex_scale: float = 0.08,
                 tex_contrast: float = 0.4, shading: str = "pbr", min_range: float = 0.3, max_range: float = 10.0):
        if shading not in SHADING_MODELS:
            raise ValueError(f"StereoRenderer: shading must be one of {SHADING_MODELS}, got {shading!r}")
        if not 0.0 <= tex_contrast <= 1.0:
            raise ValueError(f"StereoRenderer: tex_contrast must lie in [0, 1], got {tex_contrast}")
        self.depth = DepthRenderer(kind, pos, quat, params, obj, intr, device=device, min_range=min_range,
                                   max_range=max_range)
        self.intr = intr
        self.baseline = float(baseline)
        self.device = device
        self.tex_scale = float(tex_scale)
        self.tex_contrast = float(tex_contrast)
        self.shading = shading
        self.materials = _materials(albedo, texture_seed, roughness, metallic, tint, device)
        self.albedo, self.tex_seed = self.materials.albedo, self.materials.seed
        self.roughness, self.metallic, self.tint = self.materials.roughness, self.materials.metallic, self.materials.tint
        self._no_rgb = wp.zeros(1, dtype=wp.vec3, device=device)
        self._no_obstacle_materials = _obstacle_materials(1, None, device)

    @staticmethod
    def for_scene(scene, intr, **kw) -> "StereoRenderer":
        """From a scene's primitives and materials (roughness, metallic, tint where present)."""
        m = scene.materials
        return StereoRenderer(scene.prim_kind, scene.prim_pos, scene.prim_quat, scene.prim_params, scene.prim_obj,
                              m["albedo"], m["texture_seed"], intr, roughness=m.get("roughness"),
                              metallic=m.get("metallic"), tint=m.get("tint"), **kw)

    def _shade(self, obs_mats: Materials, sun, ambient, fog, haze, rgb: bool, dots: float = 0.0):
        """Shade the hits of the depth renderer's last cast (its poses, obstacles, hits);
        dots: the IR projector's irradiance at 1 m relative to the scene's (m^2; 0 = off)."""
        d = self.depth
        i = self.intr
        n = d.last_poses.pos.shape[0]
        out = wp.empty(n * i.width * i.height, dtype=float, device=self.device)
        rgb_out = wp.empty(n * i.width * i.height, dtype=wp.vec3, device=self.device) if rgb else self._no_rgb
        wp.launch(_shade_kernel, dim=(n, i.width * i.height),
                  inputs=[d.scene_struct(), self.materials, d.pinhole(), self.tex_scale, self.tex_contrast,
                          wp.vec3(*sun), float(ambient), float(fog), float(haze), int(self.shading == "pbr"), int(rgb),
                          float(dots), 0.5 * self.baseline, d.last_poses, d.last_obstacles, obs_mats, d.last_depth, d.last_objs, d.last_prims],
                  outputs=[out, rgb_out], device=self.device)
        return out.reshape((n, i.height, i.width)), (rgb_out.reshape((n, i.height, i.width)) if rgb else None)

    def render(self, cam_pos, cam_quat, *, right: bool = True, rgb: bool = False, sun=(0.3, 0.2, 0.93),
               ambient: float = 0.35, fog: float = 0.0, haze: float = 180.0, exclude_obj=None, rain: float = 0.0,
               rain_params: RainParams | None = None, seed: int = 0, frame: int = 0, dyn_kind=None, dyn_pos=None,
               dyn_size=None, dyn_pos_end=None, dyn_material: dict | None = None, cam_pos_end=None,
               cam_quat_end=None, ir_dots: float = 0.0, on_device: bool = False) -> StereoFrame:
        """Render N cameras: cam_pos (N, 3) m, cam_quat (N, 4) xyzw of the left optical frames
        in the world (at the first row's read-out); sun (3,) world direction towards the sun
        (normalised here); ambient in [0, 1]; fog 1/m; haze grey level. rain in [0, 1]
        composites rain streaks (the same drops in both eyes, see :mod:`rapid_kernels.rain`),
        keyed by (seed, frame).

        Moving obstacles, as for :meth:`DepthRenderer.render`: dyn_kind (K,) 2 sphere / 0
        axis-aligned box, dyn_pos (K, 3) m centres at the first row's time (dyn_pos_end at
        the last row's, default the same), dyn_size (K, 3) m (radius in [0] or half extents);
        hit ids -2 - k. dyn_material: optional dict of albedo, roughness, metallic, tint,
        texture_seed (scalars or (K,) / (K, 3) arrays; defaults OBSTACLE_MATERIAL); the
        texture is fixed in the obstacle's frame, so it moves with it.

        Rolling shutter: cam_pos_end / cam_quat_end (N, 3) / (N, 4) are the left eye's pose
        when the last row is read; row v of *each* eye is cast from the pose interpolated to
        v / (H - 1), the right eye one baseline along that row's own optical +x.

        ir_dots: the IR dot projector (Oak-D Pro's active stereo), half a baseline along
        the left optical +x: its irradiance at 1 m on a surface facing it, relative to the
        scene's illuminance (m^2; e.g. 30 lux m^2 / 5 lux); 0 (default) = off. It adds
        ``albedo * ir_dots * cos / r^2 * pattern`` to the grey images' radiance (the dot
        pattern ``ir_dots`` fixed in the projector's frame), not to RGB (IR-cut filter).

        on_device: the frame's images stay Warp arrays on the renderer's device (shapes as
        below; rgb (N, H, W) of vec3) for a device-side pipeline; else numpy."""
        cp = np.asarray(cam_pos, np.float64).reshape(-1, 3)
        cq = np.asarray(cam_quat, np.float64).reshape(-1, 4)
        sun = np.asarray(sun, np.float64)
        sun = sun / np.linalg.norm(sun)
        k = 0 if dyn_kind is None else len(dyn_kind)
        obs_mats = _obstacle_materials(k, dyn_material, self.device) if k else self._no_obstacle_materials
        cast = dict(exclude_obj=exclude_obj, dyn_kind=dyn_kind, dyn_pos=dyn_pos, dyn_size=dyn_size,
                    dyn_pos_end=dyn_pos_end, cam_pos_end=cam_pos_end, cam_quat_end=cam_quat_end)
        # Device arrays throughout (each render allocates its own): the host sees them only
        # at the end, unless the caller keeps them on the device.
        dl, ol = self.depth.render(cp, cq, on_device=True, **cast)
        left, col = self._shade(obs_mats, sun, ambient, fog, haze, rgb, ir_dots)
        fr = StereoFrame(left=left, depth=dl, objects=ol, rgb=col)
        if right:
            fr.right_depth, _ = self.depth.render(cp, cq, eye_offset=self.baseline, on_device=True, **cast)
            fr.right, _ = self._shade(obs_mats, sun, ambient, fog, haze, False, ir_dots)
        if rain > 0.0:
            # One set of drops for both eyes; each eye projects it from its own position.
            drops = sample_drops(cp.shape[0], rain, self.intr, baseline=self.baseline, params=rain_params, seed=seed,
                                 frame=frame, device=self.device)
            kw = dict(params=rain_params, drops=drops, device=self.device)
            fr.left, fr.rgb = add_rain(fr.left, dl, cq, rain, self.intr, eye_offset=0.0, rgb=fr.rgb, **kw)
            if right:
                fr.right, _ = add_rain(fr.right, fr.right_depth, cq, rain, self.intr, eye_offset=self.baseline, **kw)
        return fr if on_device else fr.to_host()

    def render_left(self, cam_pos, cam_quat, **kw):
        """(left image (N, H, W), depth (N, H, W) m, hit object (N, H, W)) of one eye."""
        fr = self.render(cam_pos, cam_quat, right=False, **kw)
        return fr.left, fr.depth, fr.objects

    def render_pair(self, cam_pos, cam_quat, *, return_objects: bool = False, **kw):
        """(left (N, H, W), right (N, H, W), left depth (N, H, W) m[, left hit objects])."""
        fr = self.render(cam_pos, cam_quat, right=True, **kw)
        return (fr.left, fr.right, fr.depth, fr.objects) if return_objects else (fr.left, fr.right, fr.depth)


@wp.kernel
def _image_noise_kernel(gain: float, read: float, key: int, image_in: wp.array(dtype=float),
                        image_out: wp.array(dtype=float)):
    t = wp.tid()
    x = image_in[t]
    state = wp.rand_init(key, t)  # key: stream (seed, frame, eye), see noise.stream_key
    sigma = wp.sqrt(gain * wp.max(x, 0.0) + read * read)
    image_out[t] = wp.clamp(x + sigma * wp.randn(state), 0.0, 255.0)


def image_noise_params(illuminance_lux: float, *, read: float = 1.0, gain_at_1000_lux: float = 0.05):
    """(gain, read) of the sensor noise model: shot noise variance gain * I (grey levels),
    with the gain (the amplification the camera needs) growing as light falls,
    gain = gain_at_1000_lux * 1000 / lux, capped at 100 lux-equivalents below 1 lux."""
    lux = max(float(illuminance_lux), 1.0)
    return gain_at_1000_lux * 1000.0 / lux, float(read)


def add_image_noise(image, illuminance_lux: float, *, seed: int = 0, frame: int = 0, eye: int = 0,
                    device: str = "cpu", read: float = 1.0, gain_at_1000_lux: float = 0.05):
    """Photon (shot) + read noise on grey images (N, H, W) in [0, 255]:
    I + N(0, gain * I + read^2), gain from ``image_noise_params``. numpy in, numpy out;
    a Warp array in, a Warp array out (rapid_kernels.arrays). eye: 0 left, 1 right, 2 the
    RGB sensor; each (seed, frame, eye) is its own random stream (noise.stream_key)."""
    if eye not in (0, 1, 2):
        raise ValueError(f"add_image_noise: eye must be 0 (left), 1 (right) or 2 (RGB), got {eye}")
    shape = shape_of(image)
    im = flat(image, wp.float32, device, "add_image_noise: image")
    gain, rd = image_noise_params(illuminance_lux, read=read, gain_at_1000_lux=gain_at_1000_lux)
    out = wp.empty(im.size, dtype=float, device=device)
    wp.launch(_image_noise_kernel, dim=im.size,
              inputs=[float(gain), float(rd), stream_key(seed, frame, STREAM_IMAGE + int(eye)), im],
              outputs=[out], device=device)
    return result(out, shape, is_device(image))
