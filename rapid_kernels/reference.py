"""Numpy references for the kernels in this package (tests compare against these).

They use other algorithms than the kernels on purpose: occupancy stamps each primitive
over its bounding box with closed-form point-in-shape inequalities, in float64.
"""

from __future__ import annotations

import numpy as np

from .shapes import primitive_aabbs, quat_to_matrix
from .types import BOX, CONE, CYLINDER, SPHERE, GridSpec


def _seg_dist(px, py, ax, ay, bx, by):
    """Distance from 2-D points (px, py) to the segment a-b (float64 arrays)."""
    vx, vy = bx - ax, by - ay
    ll = vx * vx + vy * vy
    t = np.clip(((px - ax) * vx + (py - ay) * vy) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
    return np.hypot(px - ax - t * vx, py - ay - t * vy)


def inside_primitive(kind: int, params, p_local: np.ndarray, pad: float = 0.0) -> np.ndarray:
    """Point-in-shape for local points (M, 3) of one primitive grown by ``pad`` (m).

    pad = 0 is the exact closed set; pad > 0 the Minkowski grown shape; pad < 0 a
    shrunken band for boxes, cylinders and spheres (used to mark ambiguous points).
    """
    x, y, z = p_local[:, 0], p_local[:, 1], p_local[:, 2]
    if kind == BOX:
        h = np.asarray(params[:3], dtype=np.float64)
        if pad <= 0:
            return (np.abs(x) <= h[0] + pad) & (np.abs(y) <= h[1] + pad) & (np.abs(z) <= h[2] + pad)
        q = np.maximum(np.abs(p_local) - h, 0.0)
        return np.linalg.norm(q, axis=1) <= pad
    if kind == SPHERE:
        return x * x + y * y + z * z <= (params[0] + pad) ** 2
    rho = np.hypot(x, y)
    if kind == CYLINDER:
        r, hh = params[0], params[1]
        if pad <= 0:
            return (rho <= r + pad) & (np.abs(z) <= hh + pad)
        dr = np.maximum(rho - r, 0.0)
        dz = np.maximum(np.abs(z) - hh, 0.0)
        return np.hypot(dr, dz) <= pad
    if kind == CONE:
        r0, r1, hh = params[0], params[1], params[2]
        # Inside the trapezoid (rho, z): |z| <= hh and rho <= linear radius at z.
        rz = r0 + (r1 - r0) * (z + hh) / (2 * hh)
        inside = (np.abs(z) <= hh) & (rho <= rz)
        if pad == 0:
            return inside
        # Distance to the trapezoid's boundary in the (rho, z) half plane.
        d = np.minimum.reduce([
            _seg_dist(rho, z, 0.0, -hh, r0, -hh),
            _seg_dist(rho, z, r0, -hh, r1, hh),
            _seg_dist(rho, z, r1, hh, 0.0, hh),
        ])
        return (inside & (d >= -pad)) if pad < 0 else (inside | (d <= pad))
    raise ValueError(f"unknown primitive kind {kind}")


def occupancy_reference(kind, pos, quat, params, grid: GridSpec, pad: float = 0.0) -> np.ndarray:
    """Occupancy (uint8, grid.shape) of voxel centres inside any primitive grown by pad."""
    kind = np.asarray(kind)
    pos = np.asarray(pos, dtype=np.float64)
    params = np.asarray(params, dtype=np.float64)
    R = quat_to_matrix(quat)
    lo, hi = primitive_aabbs(kind, pos, quat, params)
    occ = np.zeros(grid.shape, dtype=np.uint8)
    org = np.asarray(grid.origin, dtype=np.float64)
    res = grid.resolution
    shape = np.asarray(grid.shape)
    m = abs(pad) + 1e-9
    for n in range(kind.shape[0]):
        i0 = np.clip(np.floor((lo[n] - m - org) / res - 0.5).astype(int), 0, shape)
        i1 = np.clip(np.ceil((hi[n] + m - org) / res - 0.5).astype(int) + 1, 0, shape)
        if (i1 <= i0).any():
            continue
        axes = [org[d] + (np.arange(i0[d], i1[d]) + 0.5) * res for d in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        local = (pts - pos[n]) @ R[n]  # R^T (p - c), row form
        hit = inside_primitive(int(kind[n]), params[n], local, pad).reshape(i1 - i0)
        occ[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]] |= hit.astype(np.uint8)
    return occ


def ray_hit_reference(kind, pos, quat, params, origins, dirs) -> np.ndarray:
    """Nearest hit distance t > 0 of unit rays (M, 3) with boxes, spheres and cylinders
    (float64 closed forms, every primitive against every ray); inf where nothing is hit."""
    kind = np.asarray(kind)
    pos = np.asarray(pos, dtype=np.float64)
    params = np.asarray(params, dtype=np.float64)
    R = quat_to_matrix(quat)
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    best = np.full(o.shape[0], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for n in range(kind.shape[0]):
            ol = (o - pos[n]) @ R[n]
            dl = d @ R[n]
            cands = []
            if kind[n] == BOX:
                h = params[n, :3]
                t1 = (-h - ol) / dl
                t2 = (h - ol) / dl
                tn = np.nanmax(np.minimum(t1, t2), axis=1)
                tf = np.nanmin(np.maximum(t1, t2), axis=1)
                ok = tn <= tf
                cands += [np.where(ok & (tn > 0), tn, np.inf), np.where(ok & (tn <= 0) & (tf > 0), tf, np.inf)]
            elif kind[n] == SPHERE:
                b = (ol * dl).sum(1)
                c = (ol * ol).sum(1) - params[n, 0] ** 2
                disc = b * b - c
                s = np.sqrt(np.where(disc >= 0, disc, np.nan))
                for t in (-b - s, -b + s):
                    cands.append(np.where(t > 0, t, np.inf))
            elif kind[n] == CYLINDER:
                r, hh = params[n, 0], params[n, 1]
                a = dl[:, 0] ** 2 + dl[:, 1] ** 2
                b = 2 * (ol[:, 0] * dl[:, 0] + ol[:, 1] * dl[:, 1])
                c = ol[:, 0] ** 2 + ol[:, 1] ** 2 - r * r
                disc = b * b - 4 * a * c
                s = np.sqrt(np.where(disc >= 0, disc, np.nan))
                for t in ((-b - s) / (2 * a), (-b + s) / (2 * a)):
                    z = ol[:, 2] + t * dl[:, 2]
                    cands.append(np.where((t > 0) & (np.abs(z) <= hh), t, np.inf))
                for zc in (-hh, hh):
                    t = (zc - ol[:, 2]) / dl[:, 2]
                    x, y = ol[:, 0] + t * dl[:, 0], ol[:, 1] + t * dl[:, 1]
                    cands.append(np.where((t > 0) & (x * x + y * y <= r * r), t, np.inf))
            else:
                raise ValueError("ray_hit_reference: cones are not covered")
            for c_ in cands:
                best = np.minimum(best, np.nan_to_num(c_, nan=np.inf))
    return best
