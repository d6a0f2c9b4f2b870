"""Planner queries on batched ESDF grids: trilinear distance and gradient, forward-cone
clearance (spec eq. 31).

Maps are (B, nx, ny, nz) float32 ESDFs (metres) with one world origin per map (the
rolling local maps move); values live at voxel centres ``origin + (i + 0.5) * res``.
Between centres the field is trilinear; the gradient is that interpolant's exact
derivative. Points outside a map (or beyond its outermost centres) read ``outside``.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def _at(esdf: wp.array(dtype=float), b: int, i: int, j: int, k: int, ny: int, nz: int, nxyz: int) -> float:
    return esdf[b * nxyz + (i * ny + j) * nz + k]


@wp.func
def _axis_ok(u: float, n: int) -> bool:
    if n == 1:
        return u >= -0.5 and u <= 0.5
    return u >= 0.0 and u <= float(n - 1)


@wp.func
def trilinear(esdf: wp.array(dtype=float), b: int, origin: wp.vec3, res: float, dims: wp.vec3i,
              p: wp.vec3, outside: float):
    """(distance, gradient) of map b at world point p."""
    nx = dims[0]
    ny = dims[1]
    nz = dims[2]
    u = (p - origin) / res - wp.vec3(0.5, 0.5, 0.5)
    # Inside the lattice of centres, the last centre included; an axis of one voxel is
    # constant across that voxel.
    if not (_axis_ok(u[0], nx) and _axis_ok(u[1], ny) and _axis_ok(u[2], nz)):
        return outside, wp.vec3(0.0, 0.0, 0.0)
    i = wp.clamp(int(wp.floor(u[0])), 0, wp.max(nx - 2, 0))
    j = wp.clamp(int(wp.floor(u[1])), 0, wp.max(ny - 2, 0))
    k = wp.clamp(int(wp.floor(u[2])), 0, wp.max(nz - 2, 0))
    tx = wp.clamp(u[0] - float(i), 0.0, 1.0)
    ty = wp.clamp(u[1] - float(j), 0.0, 1.0)
    tz = wp.clamp(u[2] - float(k), 0.0, 1.0)
    i1 = wp.min(i + 1, nx - 1)
    j1 = wp.min(j + 1, ny - 1)
    k1 = wp.min(k + 1, nz - 1)
    nxyz = nx * ny * nz
    c000 = _at(esdf, b, i, j, k, ny, nz, nxyz)
    c100 = _at(esdf, b, i1, j, k, ny, nz, nxyz)
    c010 = _at(esdf, b, i, j1, k, ny, nz, nxyz)
    c110 = _at(esdf, b, i1, j1, k, ny, nz, nxyz)
    c001 = _at(esdf, b, i, j, k1, ny, nz, nxyz)
    c101 = _at(esdf, b, i1, j, k1, ny, nz, nxyz)
    c011 = _at(esdf, b, i, j1, k1, ny, nz, nxyz)
    c111 = _at(esdf, b, i1, j1, k1, ny, nz, nxyz)
    c00 = c000 + (c100 - c000) * tx
    c10 = c010 + (c110 - c010) * tx
    c01 = c001 + (c101 - c001) * tx
    c11 = c011 + (c111 - c011) * tx
    c0 = c00 + (c10 - c00) * ty
    c1 = c01 + (c11 - c01) * ty
    d = c0 + (c1 - c0) * tz
    # d/dtx, d/dty, d/dtz of the trilinear form, then / res for metres.
    gx = ((c100 - c000) * (1.0 - ty) + (c110 - c010) * ty) * (1.0 - tz) + \
         ((c101 - c001) * (1.0 - ty) + (c111 - c011) * ty) * tz
    gy = (c10 - c00) * (1.0 - tz) + (c11 - c01) * tz
    gz = c1 - c0
    return d, wp.vec3(gx, gy, gz) / res


@wp.kernel
def _query_kernel(
    # Model:
    esdf: wp.array(dtype=float),
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    outside: float,
    # Data in:
    points_in: wp.array(dtype=wp.vec3),
    map_in: wp.array(dtype=wp.int32),
    # Out:
    dist_out: wp.array(dtype=float),
    grad_out: wp.array(dtype=wp.vec3),
):
    t = wp.tid()
    b = map_in[t]
    d, g = trilinear(esdf, b, origins[b], res, dims, points_in[t], outside)
    dist_out[t] = d
    grad_out[t] = g


@wp.kernel
def _cone_kernel(
    # Model:
    esdf: wp.array(dtype=float),
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    # Data in:
    apex_in: wp.array(dtype=wp.vec3),
    dir_in: wp.array(dtype=wp.vec3),
    map_in: wp.array(dtype=wp.int32),
    length: float,
    cos_half: float,
    reach: int,
    # Out:
    dclear_out: wp.array(dtype=float),
):
    # One thread per (cone, column (a, c) of the cone's bounding cube around the apex): the
    # minimum ESDF over the column's voxel centres inside the cone, then one atomic minimum
    # a column, and only where it improves (a thread a voxel with an atomic each serialised
    # every voxel of a cone on one address).
    b, a, c = wp.tid()
    nx = dims[0]
    ny = dims[1]
    nz = dims[2]
    m = map_in[b]
    apex = apex_in[b]
    base = (apex - origins[m]) / res - wp.vec3(0.5, 0.5, 0.5)
    i = int(wp.round(base[0])) + a - reach
    j = int(wp.round(base[1])) + c - reach
    if i < 0 or j < 0 or i >= nx or j >= ny:
        return
    k0 = int(wp.round(base[2])) - reach
    d = dir_in[b]
    nd = wp.length(d)
    best = float(1.0e30)
    found = bool(False)
    col = m * nx * ny * nz + (i * ny + j) * nz
    for e in range(2 * reach + 1):
        k = k0 + e
        if k >= 0 and k < nz:
            x = origins[m] + (wp.vec3(float(i), float(j), float(k)) + wp.vec3(0.5, 0.5, 0.5)) * res
            r = x - apex
            dist = wp.length(r)
            inside = dist <= length
            if inside and nd > 1.0e-6 and dist > 1.0e-6:
                if wp.dot(r, d) < cos_half * dist * nd:
                    inside = False
            if inside:
                v = esdf[col + k]
                if not found or v < best:
                    best = v
                found = True
    if found and best < dclear_out[b]:
        wp.atomic_min(dclear_out, b, best)


class EsdfQuery:
    """Batched queries on ESDF maps of one shape. esdf: wp.array (B, nx, ny, nz) or flat."""

    def __init__(self, shape, resolution: float, *, batch: int = 1, device: str = "cpu"):
        self.shape = tuple(int(s) for s in shape)
        self.res = float(resolution)
        self.batch = int(batch)
        self.device = device
        self.dims = wp.vec3i(*self.shape)

    def _flat(self, esdf):
        if isinstance(esdf, np.ndarray):
            esdf = wp.array(np.ascontiguousarray(esdf, dtype=np.float32).reshape(-1), dtype=float, device=self.device)
        want = self.batch * int(np.prod(self.shape))
        if esdf.size != want:
            raise ValueError(f"EsdfQuery: ESDF has {esdf.size} values, expected {self.batch}x"
                             f"{'x'.join(map(str, self.shape))} = {want}")
        return esdf.reshape((esdf.size,)) if esdf.ndim != 1 else esdf

    def _origins(self, origins):
        o = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
        if o.shape[0] != self.batch:
            raise ValueError(f"EsdfQuery: {o.shape[0]} origins for {self.batch} maps")
        return wp.array(o, dtype=wp.vec3, device=self.device)

    def distance(self, esdf, origins, points, map_index, *, outside: float = 0.0):
        """(distance (M,), gradient (M, 3)) at world points (M, 3) of maps map_index (M,)."""
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        m = pts.shape[0]
        mi = np.broadcast_to(np.asarray(map_index, dtype=np.int32), (m,))
        if m and (mi.min() < 0 or mi.max() >= self.batch):
            raise ValueError(f"EsdfQuery: map_index outside [0, {self.batch})")
        dist = wp.empty(m, dtype=float, device=self.device)
        grad = wp.empty(m, dtype=wp.vec3, device=self.device)
        wp.launch(_query_kernel, dim=m, inputs=[self._flat(esdf), self._origins(origins), self.res, self.dims,
                                               float(outside), wp.array(pts, dtype=wp.vec3, device=self.device),
                                               wp.array(np.ascontiguousarray(mi), dtype=wp.int32, device=self.device)],
                  outputs=[dist, grad], device=self.device)
        return dist.numpy(), grad.numpy()

    def cone_clearance(self, esdf, origins, apex, direction, *, length: float = 5.0, half_angle_deg: float = 30.0,
                       empty: float = 1.0e9, map_index=None, out=None):
        """d_clear of eq. 31: min ESDF over voxel centres in each forward cone.

        apex (C, 3) m, direction (C, 3) (velocity; zero: the whole ball), length m,
        half-angle deg; cone c reads map ``map_index[c]`` (default: map c, one cone per
        map). Cones with no voxel inside read ``empty``. Returns (C,) numpy.
        """
        reach = int(math.ceil(length / self.res)) + 1
        ap = np.asarray(apex, np.float32).reshape(-1, 3)
        c = ap.shape[0]
        mi = np.arange(c, dtype=np.int32) if map_index is None else np.broadcast_to(
            np.asarray(map_index, np.int32), (c,)).copy()
        if c and (mi.min() < 0 or mi.max() >= self.batch):
            raise ValueError(f"EsdfQuery.cone_clearance: map_index outside [0, {self.batch})")
        out = wp.full(c, float(empty), dtype=float, device=self.device) if out is None else out
        out.fill_(float(empty))
        wp.launch(_cone_kernel, dim=(c, 2 * reach + 1, 2 * reach + 1),
                  inputs=[self._flat(esdf), self._origins(origins), self.res, self.dims,
                          wp.array(ap, dtype=wp.vec3, device=self.device),
                          wp.array(np.asarray(direction, np.float32).reshape(-1, 3), dtype=wp.vec3, device=self.device),
                          wp.array(mi, dtype=wp.int32, device=self.device),
                          float(length), float(math.cos(math.radians(half_angle_deg))), reach],
                  outputs=[out], device=self.device)
        return out.numpy()
