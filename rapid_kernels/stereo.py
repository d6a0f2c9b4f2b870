"""Stereo intensity rendering (spec 3.5.2 step 1): left and right grey images of the
exact scene primitives, for N camera pairs.

Each eye is ray cast with :class:`DepthRenderer` (the right eye sits ``baseline`` metres
along the left optical frame's +x). A hit is shaded from its object's material: albedo
times a Perlin texture fixed in the *primitive's* frame (so both eyes and every frame see
the same pattern on the surface), Lambert shading from the surface normal (the signed
distance gradient) under a sun direction plus ambient light, and exponential fog
``I = I * exp(-fog * z) + haze * (1 - exp(-fog * z))``. Images are 8-bit-scaled floats in
[0, 255]; sensor noise is added by the caller (see ``add_image_noise``).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .depth import DepthRenderer
from .geometry import sdf_primitive
from .shapes import quat_to_matrix

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _shade_kernel(
    # Model:
    prim_kind: wp.array(dtype=wp.int32),
    prim_pos: wp.array(dtype=wp.vec3),
    prim_rot: wp.array(dtype=wp.quat),
    prim_params: wp.array(dtype=wp.vec4),
    prim_obj: wp.array(dtype=wp.int32),
    albedo: wp.array(dtype=float),
    tex_seed: wp.array(dtype=wp.int32),
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    tex_scale: float,
    sun: wp.vec3,
    ambient: float,
    fog: float,
    haze: float,
    # Data in:
    cam_pos_in: wp.array(dtype=wp.vec3),
    cam_rot_in: wp.array(dtype=wp.quat),
    depth_in: wp.array(dtype=float),
    prim_in: wp.array(dtype=wp.int32),
    # Out:
    image_out: wp.array(dtype=float),
):
    c, pix = wp.tid()
    t = c * (depth_in.shape[0] // cam_pos_in.shape[0]) + pix
    z = depth_in[t]
    p = prim_in[t]
    if z <= 0.0 or p < 0:
        image_out[t] = haze
        return
    v = pix // width
    u = pix - v * width
    rc = wp.vec3((float(u) + 0.5 - cx) / fx, (float(v) + 0.5 - cy) / fy, 1.0)
    x = cam_pos_in[c] + wp.quat_rotate(cam_rot_in[c], rc * z)
    # Texture in the primitive's own frame: the same surface point, the same value.
    local = wp.quat_rotate_inv(prim_rot[p], x - prim_pos[p])
    o = prim_obj[p]
    state = wp.rand_init(tex_seed[o])
    tex = 0.6 + 0.4 * wp.noise(state, local / tex_scale)
    # Normal: gradient of the primitive's exact signed distance (central differences).
    e = 1.0e-3
    k = prim_kind[p]
    q = prim_rot[p]
    pp = prim_pos[p]
    prm = prim_params[p]
    nrm = wp.vec3(
        sdf_primitive(k, pp, q, prm, x + wp.vec3(e, 0.0, 0.0)) - sdf_primitive(k, pp, q, prm, x - wp.vec3(e, 0.0, 0.0)),
        sdf_primitive(k, pp, q, prm, x + wp.vec3(0.0, e, 0.0)) - sdf_primitive(k, pp, q, prm, x - wp.vec3(0.0, e, 0.0)),
        sdf_primitive(k, pp, q, prm, x + wp.vec3(0.0, 0.0, e)) - sdf_primitive(k, pp, q, prm, x - wp.vec3(0.0, 0.0, e)))
    nrm = wp.normalize(nrm)
    shade = ambient + (1.0 - ambient) * wp.max(wp.dot(nrm, sun), 0.0)
    i = 255.0 * wp.clamp(albedo[o] * tex * shade, 0.0, 1.0)
    att = wp.exp(-fog * z)
    image_out[t] = i * att + haze * (1.0 - att)


class StereoRenderer:
    """Left/right intensity (and left depth) for N camera pairs over fixed primitives.

    albedo (O,), texture_seed (O,) per object (the scene's materials). baseline m.
    """

    def __init__(self, kind, pos, quat, params, obj, albedo, texture_seed, intr, *, baseline: float = 0.075,
                 device: str = "cpu", tex_scale: float = 0.08, min_range: float = 0.3, max_range: float = 10.0):
        self.depth = DepthRenderer(kind, pos, quat, params, obj, intr, device=device, min_range=min_range,
                                   max_range=max_range)
        self.intr = intr
        self.baseline = float(baseline)
        self.device = device
        self.tex_scale = float(tex_scale)
        self.albedo = wp.array(np.asarray(albedo, np.float32), dtype=float, device=device)
        self.tex_seed = wp.array((np.asarray(texture_seed, np.int64) % (2**31 - 1)).astype(np.int32), dtype=wp.int32,
                                 device=device)

    @staticmethod
    def for_scene(scene, intr, **kw) -> "StereoRenderer":
        m = scene.materials
        return StereoRenderer(scene.prim_kind, scene.prim_pos, scene.prim_quat, scene.prim_params, scene.prim_obj,
                              m["albedo"], m["texture_seed"], intr, **kw)

    def _shade(self, cam_pos, cam_quat, depth, sun, ambient, fog, haze):
        d = self.depth
        i = self.intr
        n = cam_pos.shape[0]
        out = wp.empty(n * i.width * i.height, dtype=float, device=self.device)
        wp.launch(_shade_kernel, dim=(n, i.width * i.height),
                  inputs=[d.kind, d.pos, d.rot, d.params, d.obj, self.albedo, self.tex_seed, i.fx, i.fy, i.cx, i.cy,
                          i.width, self.tex_scale, wp.vec3(*sun), float(ambient), float(fog), float(haze),
                          wp.array(cam_pos.astype(np.float32), dtype=wp.vec3, device=self.device),
                          wp.array(cam_quat.astype(np.float32), dtype=wp.quat, device=self.device),
                          wp.array(depth.reshape(-1).astype(np.float32), dtype=float, device=self.device),
                          d.last_prims],
                  outputs=[out], device=self.device)
        return out.numpy().reshape(n, i.height, i.width)

    def render_left(self, cam_pos, cam_quat, *, sun=(0.3, 0.2, 0.93), ambient: float = 0.35, fog: float = 0.0,
                    haze: float = 180.0, exclude_obj=None):
        """(left image (N, H, W), depth (N, H, W) m, hit object (N, H, W)) of one eye."""
        cp = np.asarray(cam_pos, np.float64).reshape(-1, 3)
        cq = np.asarray(cam_quat, np.float64).reshape(-1, 4)
        sun = np.asarray(sun, np.float64)
        sun = sun / np.linalg.norm(sun)
        dl, ol = self.depth.render(cp, cq, exclude_obj=exclude_obj)
        return self._shade(cp, cq, dl, sun, ambient, fog, haze), dl, ol

    def render_pair(self, cam_pos, cam_quat, *, sun=(0.3, 0.2, 0.93), ambient: float = 0.35, fog: float = 0.0,
                    haze: float = 180.0, exclude_obj=None, return_objects: bool = False):
        """(left (N, H, W), right (N, H, W), left depth (N, H, W) m[, left hit objects])."""
        cp = np.asarray(cam_pos, np.float64).reshape(-1, 3)
        cq = np.asarray(cam_quat, np.float64).reshape(-1, 4)
        sun = np.asarray(sun, np.float64)
        sun = sun / np.linalg.norm(sun)
        right_pos = cp + quat_to_matrix(cq)[:, :, 0] * self.baseline  # +x of the optical frame
        dl, ol = self.depth.render(cp, cq, exclude_obj=exclude_obj)
        left = self._shade(cp, cq, dl, sun, ambient, fog, haze)
        dr, _ = self.depth.render(right_pos, cq, exclude_obj=exclude_obj)
        right = self._shade(right_pos, cq, dr, sun, ambient, fog, haze)
        return (left, right, dl, ol) if return_objects else (left, right, dl)


@wp.kernel
def _image_noise_kernel(gain: float, read: float, seed: int, frame: int, image_in: wp.array(dtype=float),
                        image_out: wp.array(dtype=float)):
    t = wp.tid()
    x = image_in[t]
    state = wp.rand_init(seed, frame * 1000003 + t + 424242)
    sigma = wp.sqrt(gain * wp.max(x, 0.0) + read * read)
    image_out[t] = wp.clamp(x + sigma * wp.randn(state), 0.0, 255.0)


def image_noise_params(illuminance_lux: float, *, read: float = 1.0, gain_at_1000_lux: float = 0.05):
    """(gain, read) of the sensor noise model: shot noise variance gain * I (grey levels),
    with the gain (the amplification the camera needs) growing as light falls,
    gain = gain_at_1000_lux * 1000 / lux, capped at 100 lux-equivalents below 1 lux."""
    lux = max(float(illuminance_lux), 1.0)
    return gain_at_1000_lux * 1000.0 / lux, float(read)


def add_image_noise(image, illuminance_lux: float, *, seed: int = 0, frame: int = 0, device: str = "cpu",
                    read: float = 1.0, gain_at_1000_lux: float = 0.05) -> np.ndarray:
    """Photon (shot) + read noise on grey images (N, H, W) in [0, 255]:
    I + N(0, gain * I + read^2), gain from ``image_noise_params``."""
    im = np.ascontiguousarray(image, np.float32)
    gain, rd = image_noise_params(illuminance_lux, read=read, gain_at_1000_lux=gain_at_1000_lux)
    out = wp.empty(im.size, dtype=float, device=device)
    wp.launch(_image_noise_kernel, dim=im.size, inputs=[float(gain), float(rd), int(seed), int(frame),
                                                         wp.array(im.reshape(-1), dtype=float, device=device)],
              outputs=[out], device=device)
    return out.numpy().reshape(im.shape)
