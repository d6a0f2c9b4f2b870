"""Host-side (numpy) helpers for primitive shapes: rotations, bounding boxes.

Quaternions inside the kernels are Warp's ``(x, y, z, w)``. The dataset uses
``[w, x, y, z]`` (spec); convert only with :func:`quat_xyzw_to_wxyz` /
:func:`quat_wxyz_to_xyzw`.
"""

from __future__ import annotations

import numpy as np

from .types import BOX, CONE, CYLINDER, SPHERE


def quat_xyzw_to_wxyz(q) -> np.ndarray:
    """Warp/Newton order (x, y, z, w) -> dataset order (w, x, y, z); shape (..., 4)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def quat_wxyz_to_xyzw(q) -> np.ndarray:
    """Dataset order (w, x, y, z) -> Warp/Newton order (x, y, z, w); shape (..., 4)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def quat_from_axis_angle(axis, angle) -> np.ndarray:
    """Unit quaternions (x, y, z, w) for rotations of ``angle`` (rad) about ``axis``.

    axis: (..., 3), need not be unit; angle: (...). Returns (..., 4) float64.
    """
    axis = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)
    n = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    s = np.sin(0.5 * angle)[..., None]
    return np.concatenate([n * s, np.cos(0.5 * angle)[..., None]], axis=-1)


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a*b of (x, y, z, w) quaternions (rotate by b, then by a)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of (x, y, z, w) quaternions; columns are the local axes."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def primitive_aabbs(kind, pos, quat, params) -> tuple[np.ndarray, np.ndarray]:
    """World axis-aligned bounds of primitives.

    kind (N,), pos (N, 3) m, quat (N, 4) xyzw, params (N, 4) (see ``types``).
    Returns (lo, hi), each (N, 3) float64. Tight for boxes, spheres, cylinders and cones.
    """
    kind = np.asarray(kind)
    pos = np.asarray(pos, dtype=np.float64)
    params = np.asarray(params, dtype=np.float64)
    R = quat_to_matrix(quat)
    lo = pos.copy()
    hi = pos.copy()
    b = kind == BOX
    half = np.einsum("nij,nj->ni", np.abs(R[b]), params[b, :3])
    lo[b] -= half
    hi[b] += half
    s = kind == SPHERE
    lo[s] -= params[s, 0:1]
    hi[s] += params[s, 0:1]
    # Cylinders and cones: an end disc of radius r with unit normal a spans
    # r * sqrt(1 - a_i^2) either side of its centre along world axis i.
    for k in (CYLINDER, CONE):
        m = kind == k
        a = R[m][:, :, 2]
        if k == CYLINDER:
            r0 = r1 = params[m, 0]
            hh = params[m, 1]
        else:
            r0, r1, hh = params[m, 0], params[m, 1], params[m, 2]
        disc = np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0))
        c0 = -hh[:, None] * a
        c1 = hh[:, None] * a
        lo[m] += np.minimum(c0 - r0[:, None] * disc, c1 - r1[:, None] * disc)
        hi[m] += np.maximum(c0 + r0[:, None] * disc, c1 + r1[:, None] * disc)
    return lo, hi


def optical_quat_from_yaw(yaw) -> np.ndarray:
    """Quaternions (x, y, z, w), shape (..., 4), of camera optical frames (x right, y down,
    z forward) looking horizontally along world heading ``yaw`` (rad), world z up."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    z = np.zeros_like(yaw)
    right = np.stack([s, -c, z], -1)
    down = np.stack([z, z, z - 1.0], -1)
    fwd = np.stack([c, s, z], -1)
    R = np.stack([right, down, fwd], axis=-1)  # columns: the optical axes in the world
    return quat_from_matrix(R)


def quat_from_matrix(R) -> np.ndarray:
    """Unit quaternions (x, y, z, w), shape (..., 4), of rotation matrices (..., 3, 3)
    (Shepperd's method: the largest of w, x, y, z is taken from the diagonal)."""
    R = np.asarray(R, dtype=np.float64)
    m = R.reshape(-1, 3, 3)
    q = np.zeros((m.shape[0], 4))
    tr = np.trace(m, axis1=1, axis2=2)
    for n in range(m.shape[0]):
        a = m[n]
        k = int(np.argmax([tr[n], a[0, 0], a[1, 1], a[2, 2]]))
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + tr[n])
            q[n] = [(a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s, (a[1, 0] - a[0, 1]) / s, 0.25 * s]
        elif k == 1:
            s = 2.0 * np.sqrt(1.0 + a[0, 0] - a[1, 1] - a[2, 2])
            q[n] = [0.25 * s, (a[0, 1] + a[1, 0]) / s, (a[0, 2] + a[2, 0]) / s, (a[2, 1] - a[1, 2]) / s]
        elif k == 2:
            s = 2.0 * np.sqrt(1.0 + a[1, 1] - a[0, 0] - a[2, 2])
            q[n] = [(a[0, 1] + a[1, 0]) / s, 0.25 * s, (a[1, 2] + a[2, 1]) / s, (a[0, 2] - a[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + a[2, 2] - a[0, 0] - a[1, 1])
            q[n] = [(a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s, 0.25 * s, (a[1, 0] - a[0, 1]) / s]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(R.shape[:-2] + (4,))
