"""Batched depth rendering against the exact scene primitives (BVH + analytic hits).

One launch renders N cameras: a thread per (camera, pixel) walks a Warp BVH over the
primitives' world bounds and intersects each candidate analytically in its local frame
(box slabs, sphere, capped cone/cylinder quadric + caps), shrinking the search distance
as hits are found. Exact for the shapes, no tessellation error. Moving obstacles (spheres
and axis-aligned boxes) are intersected directly (no BVH refit), and each camera can
exclude one object id (its own drone's body).

Rolling shutter: row v is read at fraction a = v / (H - 1) of the read-out; its ray
starts from the pose lerped/slerped to a between the first-row and last-row poses, and
moving obstacles sit at their centres lerped to a (exact for constant velocities). An
eye offset (the right eye of a stereo pair) is applied along each row's own optical +x.
The ray and pose helpers (``pixel_dir``, ``row_fraction``, ``row_pose``, ``cast_ray``)
and the structs (``PrimScene``, ``Pinhole``, ``RowPoses``, ``Obstacles``) are shared
with the stereo shading kernel, so both reconstruct the same rays.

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
    # Robust form (Haines et al., Ray Tracing Gems ch. 7): the discriminant from the
    # ray's closest approach f = o - b d, r^2 - |f|^2, instead of b^2 - c, which cancels
    # catastrophically for grazing rays from far away (float32: 1e-4 m errors at 9 m);
    # the near root as c / q (q the far one) avoids the second cancellation.
    b = wp.dot(o, d)
    f = o - b * d
    disc = r * r - wp.dot(f, f)
    if disc < 0.0:
        return _MISS
    s = wp.sqrt(disc)
    c = wp.dot(o, o) - r * r
    q = -b + s
    if b > 0.0:
        q = -b - s
    t0 = q
    t1 = q
    if q != 0.0:
        t0 = c / q
    if t0 > t1:
        tt = t0
        t0 = t1
        t1 = tt
    if t0 > tmin:
        return t0
    if t1 > tmin:
        return t1
    return _MISS


@wp.func
def _ray_cone(o: wp.vec3, d: wp.vec3, r0: float, r1: float, hh: float, tmin: float) -> float:
    # Frustum along local z: radius r(z) = a + k z, r(-hh) = r0, r(hh) = r1 (k = 0: cylinder).
    # The quadratic's coefficients and roots in float64: in float32 the discriminant of a
    # grazing ray from metres away loses ~1e-4 m to cancellation.
    k = (r1 - r0) / (2.0 * hh)
    a = r0 + k * hh
    best = float(_MISS)
    ox = wp.float64(o[0])
    oy = wp.float64(o[1])
    dx = wp.float64(d[0])
    dy = wp.float64(d[1])
    dz = wp.float64(d[2])
    kd = wp.float64(k)
    ra = wp.float64(a) + kd * wp.float64(o[2])
    qa = dx * dx + dy * dy - kd * kd * dz * dz
    qb = wp.float64(2.0) * (ox * dx + oy * dy - kd * ra * dz)
    qc = ox * ox + oy * oy - ra * ra
    if wp.abs(qa) > wp.float64(1.0e-12):
        disc = qb * qb - wp.float64(4.0) * qa * qc
        if disc >= wp.float64(0.0):
            s = wp.sqrt(disc)
            for sign in range(2):
                t64 = (-qb - s) / (wp.float64(2.0) * qa)
                if sign == 1:
                    t64 = (-qb + s) / (wp.float64(2.0) * qa)
                t = float(t64)
                z = o[2] + t * d[2]
                if t > tmin and t < best and wp.abs(z) <= hh and a + k * z >= 0.0:
                    best = t
    elif wp.abs(qb) > wp.float64(1.0e-12):
        t = float(-qc / qb)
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


@wp.struct
class PrimScene:
    """The fixed primitives on the device: BVH over their world bounds, kind, pose
    (position m, rotation xyzw), parameters (see ``types``) and object id, each (P,)."""

    bvh: wp.uint64
    kind: wp.array(dtype=wp.int32)
    pos: wp.array(dtype=wp.vec3)
    rot: wp.array(dtype=wp.quat)
    params: wp.array(dtype=wp.vec4)
    obj: wp.array(dtype=wp.int32)


@wp.struct
class Pinhole:
    """Intrinsics (px) and image size of every camera of a launch."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


@wp.struct
class RowPoses:
    """Per-camera optical-frame poses (N,) at the first and at the last row's read-out
    (rolling shutter; equal arrays: a global shutter), and the eye's offset (m) along the
    optical +x at every row (0: the left eye, the baseline: the right eye)."""

    pos: wp.array(dtype=wp.vec3)
    rot: wp.array(dtype=wp.quat)
    pos_end: wp.array(dtype=wp.vec3)
    rot_end: wp.array(dtype=wp.quat)
    eye_offset: float


@wp.struct
class Obstacles:
    """K moving obstacles: kind (2 sphere, size[0] = radius; else an axis-aligned box,
    size = half extents, m), centres (m, world) at the first and at the last row's time."""

    kind: wp.array(dtype=wp.int32)
    pos: wp.array(dtype=wp.vec3)
    pos_end: wp.array(dtype=wp.vec3)
    size: wp.array(dtype=wp.vec3)
    count: int


@wp.func
def pixel_dir(fx: float, fy: float, cx: float, cy: float, u: int, v: int) -> wp.vec3:
    """Optical-frame direction (z = 1) through the centre of pixel (u, v)."""
    return wp.vec3((float(u) + 0.5 - cx) / fx, (float(v) + 0.5 - cy) / fy, 1.0)


@wp.func
def row_fraction(v: int, height: int) -> float:
    """Share of the read-out elapsed when row v is exposed: 0 at the first row, 1 at the last."""
    if height > 1:
        return float(v) / float(height - 1)
    return 0.0


@wp.func
def row_pose(p0: wp.vec3, p1: wp.vec3, q0: wp.quat, q1: wp.quat, a: float, eye_offset: float):
    """(origin, rotation) of an eye at read-out fraction a: position lerp and rotation slerp
    between the first-row and last-row poses, then the eye's offset along that row's own
    optical +x (so the right eye stays one baseline from the left one at every row)."""
    rot = wp.quat_slerp(q0, q1, a)
    return p0 * (1.0 - a) + p1 * a + wp.quat_rotate(rot, wp.vec3(eye_offset, 0.0, 0.0)), rot


@wp.func
def ray_obstacle(kind: int, centre: wp.vec3, size: wp.vec3, o: wp.vec3, d: wp.vec3) -> float:
    """Nearest hit t > 0 of the unit ray o + t d on a moving obstacle (sphere or axis-aligned box), or 1e30."""
    if kind == 2:
        return _ray_sphere(o - centre, d, size[0], 0.0)
    return _ray_box(o - centre, d, size, 0.0)


@wp.func
def cast_ray(bvh: wp.uint64, prim_kind: wp.array(dtype=wp.int32), prim_pos: wp.array(dtype=wp.vec3),
             prim_rot: wp.array(dtype=wp.quat), prim_params: wp.array(dtype=wp.vec4),
             prim_obj: wp.array(dtype=wp.int32), skip: int, dyn_kind: wp.array(dtype=wp.int32),
             dyn_pos: wp.array(dtype=wp.vec3), dyn_pos_end: wp.array(dtype=wp.vec3),
             dyn_size: wp.array(dtype=wp.vec3), n_dyn: int, o: wp.vec3, d: wp.vec3, best_in: float, a: float):
    """(t, object, primitive) of the nearest hit closer than best_in along the unit ray
    o + t d: primitives through the BVH (object ``skip`` excluded), then moving obstacle k
    at its centre lerped to read-out fraction a (object -2 - k, primitive -1). No hit:
    (best_in, -1, -1)."""
    best = best_in
    hit_obj = int(-1)
    hit_prim = int(-1)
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
        t = ray_obstacle(dyn_kind[k], dyn_pos[k] * (1.0 - a) + dyn_pos_end[k] * a, dyn_size[k], o, d)
        if t < best:
            best = t
            hit_obj = -2 - k  # moving obstacle k
            hit_prim = -1
    return best, hit_obj, hit_prim


@wp.func
def store_hit(depth_out: wp.array(dtype=float), obj_out: wp.array(dtype=wp.int32), prim_out: wp.array(dtype=wp.int32),
              out: int, z: float, hit_obj: int, hit_prim: int, min_range: float, max_range: float):
    # Outside [min_range, max_range] reads as no return (0 m, object and primitive -1).
    if hit_obj == -1 or z < min_range or z > max_range:
        depth_out[out] = 0.0
        obj_out[out] = -1
        prim_out[out] = -1
    else:
        depth_out[out] = z
        obj_out[out] = hit_obj
        prim_out[out] = hit_prim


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
    # The flat-argument launch of the left eye with obstacles fixed over the read-out, kept
    # for the benchmark's preallocated launch (rapid_app.bench); render uses _cast_kernel.
    c, pix = wp.tid()
    v = pix // width
    u = pix - v * width
    rc = pixel_dir(fx, fy, cx, cy, u, v)
    inv_len = 1.0 / wp.length(rc)
    a = row_fraction(v, height)
    o, rot = row_pose(cam_pos_in[c], cam_pos_end_in[c], cam_rot_in[c], cam_rot_end_in[c], a, 0.0)
    # Search up to the Euclidean distance of max z-depth on this ray.
    t, hit_obj, hit_prim = cast_ray(bvh, prim_kind, prim_pos, prim_rot, prim_params, prim_obj, exclude_in[c],
                                    dyn_kind_in, dyn_pos_in, dyn_pos_in, dyn_size_in, n_dyn, o,
                                    wp.quat_rotate(rot, rc * inv_len), max_range / inv_len, a)
    store_hit(depth_out, obj_out, prim_out, c * width * height + pix, t * inv_len, hit_obj, hit_prim, min_range,
              max_range)


@wp.kernel
def _cast_kernel(
    # Model:
    scene: PrimScene,
    cam: Pinhole,
    min_range: float,
    max_range: float,
    # Data in:
    poses: RowPoses,
    exclude_in: wp.array(dtype=wp.int32),
    obs: Obstacles,
    # Out:
    depth_out: wp.array(dtype=float),
    obj_out: wp.array(dtype=wp.int32),
    prim_out: wp.array(dtype=wp.int32),
):
    # One eye of N cameras, each row cast from its own pose against the scene and the
    # obstacles at that row's time.
    c, pix = wp.tid()
    v = pix // cam.width
    u = pix - v * cam.width
    rc = pixel_dir(cam.fx, cam.fy, cam.cx, cam.cy, u, v)
    inv_len = 1.0 / wp.length(rc)
    a = row_fraction(v, cam.height)
    o, rot = row_pose(poses.pos[c], poses.pos_end[c], poses.rot[c], poses.rot_end[c], a, poses.eye_offset)
    t, hit_obj, hit_prim = cast_ray(scene.bvh, scene.kind, scene.pos, scene.rot, scene.params, scene.obj,
                                    exclude_in[c], obs.kind, obs.pos, obs.pos_end, obs.size, obs.count, o,
                                    wp.quat_rotate(rot, rc * inv_len), max_range / inv_len, a)
    store_hit(depth_out, obj_out, prim_out, c * cam.width * cam.height + pix, t * inv_len, hit_obj, hit_prim,
              min_range, max_range)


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

    def scene_struct(self) -> PrimScene:
        """The primitives as the kernels' PrimScene (the BVH by id: keep this renderer alive)."""
        s = PrimScene()
        s.bvh, s.kind, s.pos, s.rot, s.params, s.obj = self.bvh.id, self.kind, self.pos, self.rot, self.params, self.obj
        return s

    def pinhole(self) -> Pinhole:
        i = self.intr
        p = Pinhole()
        p.fx, p.fy, p.cx, p.cy, p.width, p.height = float(i.fx), float(i.fy), float(i.cx), float(i.cy), i.width, i.height
        return p

    def poses(self, cam_pos, cam_quat, cam_pos_end=None, cam_quat_end=None, *, eye_offset: float = 0.0) -> RowPoses:
        """RowPoses on the device from host poses (N, 3) m and (N, 4) xyzw (end: default = start)."""
        dev = self.device
        cp = np.asarray(cam_pos, np.float32).reshape(-1, 3)
        n = cp.shape[0]
        cq = np.asarray(cam_quat, np.float32).reshape(n, 4)
        cpe = cp if cam_pos_end is None else np.asarray(cam_pos_end, np.float32).reshape(n, 3)
        cqe = cq if cam_quat_end is None else np.asarray(cam_quat_end, np.float32).reshape(n, 4)
        # The shorter arc: slerp between q and -q' otherwise turns the long way round.
        cqe = np.where((np.sum(cq * cqe, axis=1) < 0)[:, None], -cqe, cqe)
        r = RowPoses()
        r.pos, r.rot = wp.array(cp, dtype=wp.vec3, device=dev), wp.array(cq, dtype=wp.quat, device=dev)
        r.pos_end, r.rot_end = wp.array(cpe, dtype=wp.vec3, device=dev), wp.array(cqe, dtype=wp.quat, device=dev)
        r.eye_offset = float(eye_offset)
        return r

    def obstacles(self, dyn_kind=None, dyn_pos=None, dyn_size=None, dyn_pos_end=None) -> Obstacles:
        """Obstacles on the device: kind (K,) 2 sphere / 0 box, centres (K, 3) m at the first
        and last row (end: default = start, obstacles still over the read-out), size (K, 3) m."""
        dev = self.device
        o = Obstacles()
        if dyn_kind is None or not len(dyn_kind):
            o.kind, o.pos, o.size = self._empty_dyn
            o.pos_end, o.count = o.pos, 0
            return o
        k = len(dyn_kind)
        dp = np.asarray(dyn_pos, np.float32).reshape(k, 3)
        dpe = dp if dyn_pos_end is None else np.asarray(dyn_pos_end, np.float32).reshape(k, 3)
        o.kind = wp.array(np.asarray(dyn_kind, np.int32).reshape(k), dtype=wp.int32, device=dev)
        o.pos, o.pos_end = wp.array(dp, dtype=wp.vec3, device=dev), wp.array(dpe, dtype=wp.vec3, device=dev)
        o.size = wp.array(np.asarray(dyn_size, np.float32).reshape(k, 3), dtype=wp.vec3, device=dev)
        o.count = k
        return o

    def render(self, cam_pos, cam_quat, *, exclude_obj=None, dyn_kind=None, dyn_pos=None, dyn_size=None,
               dyn_pos_end=None, cam_pos_end=None, cam_quat_end=None, eye_offset: float = 0.0,
               on_device: bool = False):
        """Depth (N, H, W) m and hit object id (N, H, W) int32 (-1 none, -2-k moving k):
        numpy arrays, or with ``on_device`` this call's Warp arrays (fresh per call).

        cam_pos (N, 3) m, cam_quat (N, 4) xyzw: the optical frame (x right, y down, z
        forward) in the world when the first row is read. dyn_kind (K,) 2 sphere (size[0] =
        radius) or 0 box (size = half extents, axis aligned); dyn_pos (K, 3) centres at the
        first row's time, dyn_pos_end (K, 3) at the last row's (default: dyn_pos).
        cam_pos_end / cam_quat_end: the pose when the last row is read (rolling shutter,
        e.g. 30 ms later); rows in between interpolate (default: a global shutter).
        eye_offset (m): cast from that far along each row's own optical +x (the right eye
        of a stereo pair). The device arrays of the last call stay in ``last_depth``,
        ``last_objs``, ``last_prims`` (hit primitive, -1 none or moving), ``last_poses``
        and ``last_obstacles``, for shading."""
        dev = self.device
        poses = self.poses(cam_pos, cam_quat, cam_pos_end, cam_quat_end, eye_offset=eye_offset)
        n = poses.pos.shape[0]
        ex = np.full(n, -1, np.int32) if exclude_obj is None else np.asarray(exclude_obj, np.int32).reshape(n)
        obs = self.obstacles(dyn_kind, dyn_pos, dyn_size, dyn_pos_end)
        i = self.intr
        npix = i.width * i.height
        depth = wp.empty(n * npix, dtype=float, device=dev)
        objs = wp.empty(n * npix, dtype=wp.int32, device=dev)
        prims = wp.empty(n * npix, dtype=wp.int32, device=dev)
        wp.launch(_cast_kernel, dim=(n, npix),
                  inputs=[self.scene_struct(), self.pinhole(), self.min_range, self.max_range, poses,
                          wp.array(ex, dtype=wp.int32, device=dev), obs],
                  outputs=[depth, objs, prims], device=dev)
        self.last_depth, self.last_objs, self.last_prims = depth, objs, prims
        self.last_poses, self.last_obstacles = poses, obs
        if on_device:
            return depth.reshape((n, i.height, i.width)), objs.reshape((n, i.height, i.width))
        return depth.numpy().reshape(n, i.height, i.width), objs.numpy().reshape(n, i.height, i.width)
