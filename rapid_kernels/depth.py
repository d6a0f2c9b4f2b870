"""Batched depth rendering against the exact scene primitives (BVH + analytic hits).

One launch renders N cameras: a thread per (camera, pixel) walks a Warp BVH over the
primitives' world bounds and intersects each candidate analytically in its local frame
(box slabs, sphere, capped cone/cylinder quadric + caps), shrinking the search distance
as hits are found. Exact for the shapes, no tessellation error. Moving obstacles (spheres
and axis-aligned boxes at their positions for this frame) are intersected directly, and
each camera can exclude one object id (its own drone's body).

Output is z-depth along the optical axis (m), 0 where there is no return inside
[min_range, max_range]. Camera poses: position (N, 3) m and quaternion (N, 4) xyzw of
the optical frame (x right, y down, z forward) in the world.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .camera import Intrinsics
from .shapes import primitive_aabbs

wp.set_module_options({"enable_backward": False})

_MISS = 1.0e30


@wp.func
def _ray_box(o: wp.vec3, d: wp.vec3, h: wp.vec3, tmin: float) -> float:
    t0 = float(-1.0e30)
    t1 = float(1.0e30)
    for a in range(3):
        if wp.abs(d[a]) < 1.0e-12:
            if o[a] < -h[a] or o[a] > h[a]:
                return _MISS
        else:
            inv = 1.0 / d[a]
            ta = (-h[a] - o[a]) * inv
            tb = (h[a] - o[a]) * inv
            t0 = wp.max(t0, wp.min(ta, tb))
            t1 = wp.min(t1, wp.max(ta, tb))
    if t0 > t1:
        return _MISS
    if t0 > tmin:
        return t0
    if t1 > tmin:
        return t1
    return _MISS


@wp.func
def _ray_sphere(o: wp.vec3, d: wp.vec3, r: float, tmin: float) -> float:
    b = wp.dot(o, d)
    c = wp.dot(o, o) - r * r
    disc = b * b - c
    if disc < 0.0:
        return _MISS
    s = wp.sqrt(disc)
    t0 = -b - s
    t1 = -b + s
    if t0 > tmin:
        return t0
    if t1 > tmin:
        return t1
    return _MISS


@wp.func
def _ray_cone(o: wp.vec3, d: wp.vec3, r0: float, r1: float, hh: float, tmin: float) -> float:
    # Frustum along local z: radius r(z) = a + k z, r(-hh) = r0, r(hh) = r1 (k = 0: cylinder).
    k = (r1 - r0) / (2.0 * hh)
    a = r0 + k * hh
    best = float(_MISS)
    ra = a + k * o[2]
    qa = d[0] * d[0] + d[1] * d[1] - k * k * d[2] * d[2]
    qb = 2.0 * (o[0] * d[0] + o[1] * d[1] - k * ra * d[2])
    qc = o[0] * o[0] + o[1] * o[1] - ra * ra
    if wp.abs(qa) > 1.0e-12:
        disc = qb * qb - 4.0 * qa * qc
        if disc >= 0.0:
            s = wp.sqrt(disc)
            for sign in range(2):
                t = (-qb - s) / (2.0 * qa)
                if sign == 1:
                    t = (-qb + s) / (2.0 * qa)
                z = o[2] + t * d[2]
                if t > tmin and t < best and wp.abs(z) <= hh and a + k * z >= 0.0:
                    best = t
    elif wp.abs(qb) > 1.0e-12:
        t = -qc / qb
        z = o[2] + t * d[2]
        if t > tmin and t < best and wp.abs(z) <= hh and a + k * z >= 0.0:
            best = t
    if wp.abs(d[2]) > 1.0e-12:
        for cap in range(2):
            zc = -hh
            rc = r0
            if cap == 1:
                zc = hh
                rc = r1
            t = (zc - o[2]) / d[2]
            x = o[0] + t * d[0]
            y = o[1] + t * d[1]
            if t > tmin and t < best and x * x + y * y <= rc * rc:
                best = t
    return best


@wp.func
def ray_primitive(kind: int, pos: wp.vec3, rot: wp.quat, prm: wp.vec4, o: wp.vec3, d: wp.vec3, tmin: float) -> float:
    """Nearest hit distance t > tmin along the unit ray o + t d (world), or 1e30."""
    ol = wp.quat_rotate_inv(rot, o - pos)
    dl = wp.quat_rotate_inv(rot, d)
    if kind == 0:
        return _ray_box(ol, dl, wp.vec3(prm[0], prm[1], prm[2]), tmin)
    if kind == 1:
        return _ray_cone(ol, dl, prm[0], prm[0], prm[1], tmin)
    if kind == 2:
        return _ray_sphere(ol, dl, prm[0], tmin)
    return _ray_cone(ol, dl, prm[0], prm[1], prm[2], tmin)


@wp.kernel
def _depth_kernel(
    # Model:
    bvh: wp.uint64,
    prim_kind: wp.array(dtype=wp.int32),
    prim_pos: wp.array(dtype=wp.vec3),
    prim_rot: wp.array(dtype=wp.quat),
    prim_params: wp.array(dtype=wp.vec4),
    prim_obj: wp.array(dtype=wp.int32),
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    min_range: float,
    max_range: float,
    # Data in: pose at the first row and at the last row (rolling shutter; equal: global)
    cam_pos_in: wp.array(dtype=wp.vec3),
    cam_rot_in: wp.array(dtype=wp.quat),
    cam_pos_end_in: wp.array(dtype=wp.vec3),
    cam_rot_end_in: wp.array(dtype=wp.quat),
    exclude_in: wp.array(dtype=wp.int32),
    dyn_kind_in: wp.array(dtype=wp.int32),
    dyn_pos_in: wp.array(dtype=wp.vec3),
    dyn_size_in: wp.array(dtype=wp.vec3),
    n_dyn: int,
    # Out:
    depth_out: wp.array(dtype=float),
    obj_out: wp.array(dtype=wp.int32),
    prim_out: wp.array(dtype=wp.int32),
):
    c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    rc = wp.vec3((float(u) + 0.5 - cx) / fx, (float(v) + 0.5 - cy) / fy, 1.0)
    inv_len = 1.0 / wp.length(rc)
    # Rolling shutter: row v is exposed at fraction v / (H - 1) of the readout; its pose
    # is interpolated between the first-row and last-row poses (lerp, slerp).
    a = float(0.0)
    if height > 1:
        a = float(v) / float(height - 1)
    o = cam_pos_in[c] * (1.0 - a) + cam_pos_end_in[c] * a
    rot = wp.quat_slerp(cam_rot_in[c], cam_rot_end_in[c], a)
    d = wp.quat_rotate(rot, rc * inv_len)
    # Search up to the Euclidean distance of max z-depth on this ray.
    best = max_range / inv_len
    hit_obj = int(-1)
    hit_prim = int(-1)
    skip = exclude_in[c]
    query = wp.bvh_query_ray(bvh, o, d)
    item = int(0)
    while wp.bvh_query_next(query, item, best):
        if prim_obj[item] != skip:
            t = ray_primitive(prim_kind[item], prim_pos[item], prim_rot[item], prim_params[item], o, d, 0.0)
            if t < best:
                best = t
                hit_obj = prim_obj[item]
                hit_prim = item
    for k in range(n_dyn):
        t = float(_MISS)
        if dyn_kind_in[k] == 2:
            t = _ray_sphere(o - dyn_pos_in[k], d, dyn_size_in[k][0], 0.0)
        else:
            t = _ray_box(o - dyn_pos_in[k], d, dyn_size_in[k], 0.0)
        if t < best:
            best = t
            hit_obj = -2 - k  # moving obstacle k
            hit_prim = -1
    z = best * inv_len
    out = c * width * height + pix
    if hit_obj == -1 or z < min_range or z > max_range:
        depth_out[out] = 0.0
        obj_out[out] = -1
        prim_out[out] = -1
    else:
        depth_out[out] = z
        obj_out[out] = hit_obj
        prim_out[out] = hit_prim


class DepthRenderer:
    """Renders z-depth for N cameras against fixed primitives (one BVH, built once)."""

    def __init__(self, kind, pos, quat, params, obj, intr: Intrinsics, *, device: str = "cpu",
                 min_range: float = 0.3, max_range: float = 10.0):
        kind = np.ascontiguousarray(kind, dtype=np.int32)
        n = kind.shape[0]
        if n == 0:
            raise ValueError("DepthRenderer: no primitives")
        pos = np.asarray(pos, np.float64).reshape(n, 3)
        quat = np.asarray(quat, np.float64).reshape(n, 4)
        params = np.asarray(params, np.float64).reshape(n, 4)
        lo, hi = primitive_aabbs(kind, pos, quat, params)
        self.device = device
        self.intr = intr
        self.min_range = float(min_range)
        self.max_range = float(max_range)
        pad = 1e-4  # float32 bounds must still contain the float64 shapes
        self.lowers = wp.array((lo - pad).astype(np.float32), dtype=wp.vec3, device=device)
        self.uppers = wp.array((hi + pad).astype(np.float32), dtype=wp.vec3, device=device)
        self.bvh = wp.Bvh(self.lowers, self.uppers)
        self.kind = wp.array(kind, dtype=wp.int32, device=device)
        self.pos = wp.array(pos.astype(np.float32), dtype=wp.vec3, device=device)
        self.rot = wp.array(quat.astype(np.float32), dtype=wp.quat, device=device)
        self.params = wp.array(params.astype(np.float32), dtype=wp.vec4, device=device)
        self.obj = wp.array(np.asarray(obj, np.int32).reshape(n), dtype=wp.int32, device=device)
        self._empty_dyn = (wp.zeros(1, dtype=wp.int32, device=device), wp.zeros(1, dtype=wp.vec3, device=device),
                           wp.zeros(1, dtype=wp.vec3, device=device))

    @staticmethod
    def for_scene(scene, intr: Intrinsics, **kw) -> "DepthRenderer":
        return DepthRenderer(scene.prim_kind, scene.prim_pos, scene.prim_quat, scene.prim_params, scene.prim_obj,
                             intr, **kw)

    def render(self, cam_pos, cam_quat, *, exclude_obj=None, dyn_kind=None, dyn_pos=None, dyn_size=None,
               cam_pos_end=None, cam_quat_end=None):
        """Depth (N, H, W) m and hit object id (N, H, W) int32 (-1 none, -2-k moving k).

        dyn_kind (K,) 2 sphere (size[0] = radius) or 0 box (size = half extents, axis
        aligned); dyn_pos (K, 3) centres at this frame's time. cam_pos_end / cam_quat_end:
        the pose when the last row is read (rolling shutter, e.g. 30 ms later); rows in
        between interpolate. Default: a global shutter."""
        dev = self.device
        cp = np.asarray(cam_pos, np.float32).reshape(-1, 3)
        n = cp.shape[0]
        cq = np.asarray(cam_quat, np.float32).reshape(n, 4)
        cpe = cp if cam_pos_end is None else np.asarray(cam_pos_end, np.float32).reshape(n, 3)
        cqe = cq if cam_quat_end is None else np.asarray(cam_quat_end, np.float32).reshape(n, 4)
        # The shorter arc: slerp between q and -q' otherwise turns the long way round.
        cqe = np.where((np.sum(cq * cqe, axis=1) < 0)[:, None], -cqe, cqe)
        ex = np.full(n, -1, np.int32) if exclude_obj is None else np.asarray(exclude_obj, np.int32).reshape(n)
        if dyn_kind is not None and len(dyn_kind):
            k = len(dyn_kind)
            dk = wp.array(np.asarray(dyn_kind, np.int32), dtype=wp.int32, device=dev)
            dp = wp.array(np.asarray(dyn_pos, np.float32).reshape(k, 3), dtype=wp.vec3, device=dev)
            ds = wp.array(np.asarray(dyn_size, np.float32).reshape(k, 3), dtype=wp.vec3, device=dev)
        else:
            k = 0
            dk, dp, ds = self._empty_dyn
        i = self.intr
        npix = i.width * i.height
        depth = wp.empty(n * npix, dtype=float, device=dev)
        objs = wp.empty(n * npix, dtype=wp.int32, device=dev)
        prims = wp.empty(n * npix, dtype=wp.int32, device=dev)
        wp.launch(_depth_kernel, dim=(n, npix),
                  inputs=[self.bvh.id, self.kind, self.pos, self.rot, self.params, self.obj, i.fx, i.fy, i.cx, i.cy,
                          i.width, i.height, self.min_range, self.max_range,
                          wp.array(cp, dtype=wp.vec3, device=dev), wp.array(cq, dtype=wp.quat, device=dev),
                          wp.array(cpe, dtype=wp.vec3, device=dev), wp.array(cqe, dtype=wp.quat, device=dev),
                          wp.array(ex, dtype=wp.int32, device=dev), dk, dp, ds, k],
                  outputs=[depth, objs, prims], device=dev)
        self.last_prims = prims  # hit primitive per pixel (-1 none or moving), for shading
        return depth.numpy().reshape(n, i.height, i.width), objs.numpy().reshape(n, i.height, i.width)
