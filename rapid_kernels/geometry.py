"""Exact signed distance of primitive sets, voxel occupancy and point distance queries.

A scene is a set of primitives (``types.BOX``, ``CYLINDER``, ``SPHERE``, ``CONE``), each
with a world position (m), an orientation quaternion (x, y, z, w) and parameters. The
signed distance of one primitive is exact (negative inside); the distance of the union
is the minimum over primitives, exact outside every shape.

The primitives are binned once on the host into a 3-D grid of cells (CSR lists), each cell
listing the primitives whose bounds, grown by the query margin, reach it; a kernel thread
then only looks at its own cell's list.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .shapes import primitive_aabbs
from .types import BOX, CONE, CYLINDER, SPHERE, GridSpec

wp.set_module_options({"enable_backward": False})


@wp.func
def sdf_box(p: wp.vec3, h: wp.vec3) -> float:
    qx = wp.abs(p[0]) - h[0]
    qy = wp.abs(p[1]) - h[1]
    qz = wp.abs(p[2]) - h[2]
    outside = wp.length(wp.vec3(wp.max(qx, 0.0), wp.max(qy, 0.0), wp.max(qz, 0.0)))
    return outside + wp.min(wp.max(qx, wp.max(qy, qz)), 0.0)


@wp.func
def sdf_cylinder(p: wp.vec3, r: float, hh: float) -> float:
    d0 = wp.sqrt(p[0] * p[0] + p[1] * p[1]) - r
    d1 = wp.abs(p[2]) - hh
    return wp.min(wp.max(d0, d1), 0.0) + wp.length(wp.vec2(wp.max(d0, 0.0), wp.max(d1, 0.0)))


@wp.func
def sdf_cone(p: wp.vec3, r0: float, r1: float, hh: float) -> float:
    # Exact capped cone (frustum) along local z: radius r0 at z=-hh, r1 at z=+hh.
    qx = wp.sqrt(p[0] * p[0] + p[1] * p[1])
    qy = p[2]
    rr = r1
    if qy < 0.0:
        rr = r0
    cax = qx - wp.min(qx, rr)
    cay = wp.abs(qy) - hh
    k1x = r1
    k1y = hh
    k2x = r1 - r0
    k2y = 2.0 * hh
    t = wp.clamp(((k1x - qx) * k2x + (k1y - qy) * k2y) / (k2x * k2x + k2y * k2y), 0.0, 1.0)
    cbx = qx - k1x + k2x * t
    cby = qy - k1y + k2y * t
    s = 1.0
    if cbx < 0.0 and cay < 0.0:
        s = -1.0
    return s * wp.sqrt(wp.min(cax * cax + cay * cay, cbx * cbx + cby * cby))


@wp.func
def sdf_primitive(kind: int, pos: wp.vec3, rot: wp.quat, prm: wp.vec4, x: wp.vec3) -> float:
    p = wp.quat_rotate_inv(rot, x - pos)
    if kind == 0:
        return sdf_box(p, wp.vec3(prm[0], prm[1], prm[2]))
    if kind == 1:
        return sdf_cylinder(p, prm[0], prm[1])
    if kind == 2:
        return wp.length(p) - prm[0]
    return sdf_cone(p, prm[0], prm[1], prm[2])


@wp.func
def cell_of(x: wp.vec3, bin_origin: wp.vec3, bin_size: float, bins: wp.vec3i) -> int:
    # Flat cell index of x, or -1 when x lies outside the binned region.
    cx = int(wp.floor((x[0] - bin_origin[0]) / bin_size))
    cy = int(wp.floor((x[1] - bin_origin[1]) / bin_size))
    cz = int(wp.floor((x[2] - bin_origin[2]) / bin_size))
    if cx < 0 or cy < 0 or cz < 0 or cx >= bins[0] or cy >= bins[1] or cz >= bins[2]:
        return -1
    return (cx * bins[1] + cy) * bins[2] + cz


@wp.kernel
def occupancy_kernel(
    # Model:
    prim_kind: wp.array(dtype=wp.int32),
    prim_pos: wp.array(dtype=wp.vec3),
    prim_rot: wp.array(dtype=wp.quat),
    prim_params: wp.array(dtype=wp.vec4),
    cell_start: wp.array(dtype=wp.int32),
    cell_items: wp.array(dtype=wp.int32),
    bin_origin: wp.vec3,
    bin_size: float,
    bins: wp.vec3i,
    grid_origin: wp.vec3,
    resolution: float,
    margin: float,
    # Out:
    occ_out: wp.array3d(dtype=wp.uint8),
):
    i, j, k = wp.tid()
    x = grid_origin + wp.vec3(float(i) + 0.5, float(j) + 0.5, float(k) + 0.5) * resolution
    c = cell_of(x, bin_origin, bin_size, bins)
    hit = wp.uint8(0)
    if c >= 0:
        for n in range(cell_start[c], cell_start[c + 1]):
            p = cell_items[n]
            if sdf_primitive(prim_kind[p], prim_pos[p], prim_rot[p], prim_params[p], x) < margin:
                hit = wp.uint8(1)
                break
    occ_out[i, j, k] = hit


@wp.func
def cell_min_distance(
    prim_kind: wp.array(dtype=wp.int32),
    prim_pos: wp.array(dtype=wp.vec3),
    prim_rot: wp.array(dtype=wp.quat),
    prim_params: wp.array(dtype=wp.vec4),
    prim_obj: wp.array(dtype=wp.int32),
    cell_start: wp.array(dtype=wp.int32),
    cell_items: wp.array(dtype=wp.int32),
    cell_base: int,
    bin_origin: wp.vec3,
    bin_size: float,
    bins: wp.vec3i,
    x: wp.vec3,
    skip: int,
    d_in: float,
) -> float:
    """min(d_in, signed distance (m) from world point x to the primitives listed in x's
    cell), primitives of object ``skip`` ignored. ``cell_base`` offsets into ``cell_start``
    so several binned sets can live in one concatenated CSR (0 for a single set)."""
    d = d_in
    c = cell_of(x, bin_origin, bin_size, bins)
    if c >= 0:
        for n in range(cell_start[cell_base + c], cell_start[cell_base + c + 1]):
            p = cell_items[n]
            if prim_obj[p] != skip:
                d = wp.min(d, sdf_primitive(prim_kind[p], prim_pos[p], prim_rot[p], prim_params[p], x))
    return d


@wp.kernel
def distance_kernel(
    # Model:
    prim_kind: wp.array(dtype=wp.int32),
    prim_pos: wp.array(dtype=wp.vec3),
    prim_rot: wp.array(dtype=wp.quat),
    prim_params: wp.array(dtype=wp.vec4),
    prim_obj: wp.array(dtype=wp.int32),
    cell_start: wp.array(dtype=wp.int32),
    cell_items: wp.array(dtype=wp.int32),
    bin_origin: wp.vec3,
    bin_size: float,
    bins: wp.vec3i,
    cutoff: float,
    # Data in:
    points_in: wp.array(dtype=wp.vec3),
    exclude_in: wp.array(dtype=wp.int32),
    # Out:
    dist_out: wp.array(dtype=float),
):
    t = wp.tid()
    dist_out[t] = cell_min_distance(prim_kind, prim_pos, prim_rot, prim_params, prim_obj, cell_start, cell_items, 0,
                                    bin_origin, bin_size, bins, points_in[t], exclude_in[t], cutoff)


class PrimitiveSet:
    """Primitives resident on one device, ready for occupancy and distance queries.

    kind (N,) int, pos (N, 3) m, quat (N, 4) xyzw, params (N, 4), obj (N,) int object ids.
    """

    def __init__(self, kind, pos, quat, params, obj=None, *, device: str = "cpu"):
        kind = np.ascontiguousarray(kind, dtype=np.int32)
        n = kind.shape[0]
        pos = np.asarray(pos, dtype=np.float64).reshape(n, 3)
        quat = np.asarray(quat, dtype=np.float64).reshape(n, 4)
        params = np.asarray(params, dtype=np.float64).reshape(n, 4)
        obj = np.arange(n) if obj is None else np.asarray(obj).reshape(n)
        if not np.isin(kind, [BOX, CYLINDER, SPHERE, CONE]).all():
            raise ValueError("PrimitiveSet: unknown primitive kind")
        self.device = device
        self.n = n
        self.lo, self.hi = primitive_aabbs(kind, pos, quat, params)
        self.kind = wp.array(kind, dtype=wp.int32, device=device)
        self.pos = wp.array(pos.astype(np.float32), dtype=wp.vec3, device=device)
        self.rot = wp.array(quat.astype(np.float32), dtype=wp.quat, device=device)
        self.params = wp.array(params.astype(np.float32), dtype=wp.vec4, device=device)
        self.obj = wp.array(obj.astype(np.int32), dtype=wp.int32, device=device)
        self._bins: dict = {}

    def _binning(self, lo, hi, margin: float, bin_size: float):
        """CSR cell lists over the box [lo, hi] for primitives grown by ``margin``."""
        key = (tuple(np.round(lo, 6)), tuple(np.round(hi, 6)), round(margin, 6), bin_size)
        if key in self._bins:
            return self._bins[key]
        lo = np.asarray(lo, dtype=np.float64)
        bins = np.maximum(1, np.ceil((np.asarray(hi) - lo) / bin_size).astype(np.int64))
        c0 = np.floor((self.lo - margin - lo) / bin_size).astype(np.int64)
        c1 = np.floor((self.hi + margin - lo) / bin_size).astype(np.int64)
        c0 = np.clip(c0, 0, bins - 1)
        c1 = np.clip(c1, -1, bins - 1)
        span = np.maximum(c1 - c0 + 1, 0)
        # Primitives entirely outside the region have an empty span on some axis.
        outside = ((self.hi + margin) < lo).any(1) | ((self.lo - margin) > np.asarray(hi)).any(1)
        span[outside] = 0
        counts = span.prod(axis=1)
        prim_ids = np.repeat(np.arange(self.n), counts)
        # Enumerate each primitive's cells: offset within its box -> (dx, dy, dz).
        first = np.repeat(np.cumsum(counts) - counts, counts)
        local = np.arange(prim_ids.size) - first
        sp = span[prim_ids]
        dz = local % np.maximum(sp[:, 2], 1)
        dy = (local // np.maximum(sp[:, 2], 1)) % np.maximum(sp[:, 1], 1)
        dx = local // np.maximum(sp[:, 2] * sp[:, 1], 1)
        cell = ((c0[prim_ids, 0] + dx) * bins[1] + (c0[prim_ids, 1] + dy)) * bins[2] + (c0[prim_ids, 2] + dz)
        order = np.lexsort((prim_ids, cell))
        cell_sorted = cell[order]
        ncell = int(bins.prod())
        start = np.zeros(ncell + 1, dtype=np.int32)
        np.cumsum(np.bincount(cell_sorted, minlength=ncell), out=start[1:])
        items = prim_ids[order].astype(np.int32)
        if items.size == 0:
            items = np.zeros(1, dtype=np.int32)
        out = (
            wp.array(start, dtype=wp.int32, device=self.device),
            wp.array(items, dtype=wp.int32, device=self.device),
            wp.vec3(*lo.astype(np.float32)),
            float(bin_size),
            wp.vec3i(*bins.astype(np.int32)),
        )
        self._bins[key] = out
        return out

    def occupancy(self, grid: GridSpec, *, margin: float = 0.0, bin_size: float = 2.0, out=None):
        """Voxel occupancy: 1 where the voxel centre lies within ``margin`` (m) of a shape.

        margin = 0 gives exact point-in-shape at voxel centres; margin > 0 gives the shapes
        grown by ``margin`` (used for clearance masks). Returns a wp.array3d of uint8, shape
        ``grid.shape``, on this set's device (``out`` is reused when given).
        """
        lo = np.asarray(grid.origin, dtype=np.float64)
        hi = lo + np.asarray(grid.shape) * grid.resolution
        start, items, borg, bsize, bins = self._binning(lo, hi, margin, bin_size)
        if out is None:
            out = wp.empty(grid.shape, dtype=wp.uint8, device=self.device)
        elif tuple(out.shape) != tuple(grid.shape) or out.dtype != wp.uint8:
            raise ValueError(f"occupancy: out must be uint8 {grid.shape}, got {out.dtype} {out.shape}")
        wp.launch(
            occupancy_kernel,
            dim=grid.shape,
            inputs=[self.kind, self.pos, self.rot, self.params, start, items, borg, bsize, bins,
                    wp.vec3(*np.asarray(grid.origin, dtype=np.float32)), float(grid.resolution), float(margin)],
            outputs=[out],
            device=self.device,
        )
        return out

    def distance_binning(self, cutoff: float, bin_size: float = 2.0):
        """The cell lists of distance queries exact up to ``cutoff`` (m): (cell_start,
        cell_items) device arrays, bin origin (m, world), bin size (m), bins (3 ints).

        The region is the shapes' bounds grown by the cutoff: a point outside it is farther
        than the cutoff from every shape, so it correctly reads ``cutoff``.
        """
        if self.n:
            lo, hi = self.lo.min(axis=0) - cutoff - 1e-3, self.hi.max(axis=0) + cutoff + 1e-3
        else:
            lo, hi = np.zeros(3), np.ones(3)
        return self._binning(lo, hi, cutoff, bin_size)

    def distance(self, points, *, cutoff: float = 2.0, exclude_obj=None, bin_size: float = 2.0) -> np.ndarray:
        """Signed distance (m) from world points (M, 3) to the union of the primitives.

        Exact where the true distance is below ``cutoff``; ``cutoff`` is returned beyond it.
        exclude_obj: optional (M,) object id per point whose own primitives are ignored
        (-1 for none). Returns (M,) float32 numpy.
        """
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        m = pts.shape[0]
        if m == 0:
            return np.zeros(0, dtype=np.float32)
        excl = np.full(m, -1, np.int32) if exclude_obj is None else np.asarray(exclude_obj, np.int32).reshape(m)
        start, items, borg, bsize, bins = self.distance_binning(cutoff, bin_size)
        out = wp.empty(m, dtype=float, device=self.device)
        wp.launch(
            distance_kernel,
            dim=m,
            inputs=[self.kind, self.pos, self.rot, self.params, self.obj, start, items, borg, bsize, bins,
                    float(cutoff), wp.array(pts, dtype=wp.vec3, device=self.device),
                    wp.array(excl, dtype=wp.int32, device=self.device)],
            outputs=[out],
            device=self.device,
        )
        return out.numpy()
