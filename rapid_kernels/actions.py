"""Per-tick action kernels (spec 6.1-6.4, Algorithms 7 and 9; 7.2.1), batched over drones.

World frame ENU, metres, seconds, radians. Arrays are (B, N_MAX, ...) with a valid count
n (B,) int32 per drone; entries at i >= n are padding (zeros). N_MAX = 20 (eq. 30).

Cylindrical action of drone b: steps (dr_i, dpsi_i), i = 1..n, from the current position
p_0 and heading theta_0 = psi_t (Algorithm 9):

    dp_i = p_i - p_{i-1},  dr_i = |dp_i|_2,  theta_i = atan2(dp_i.y, dp_i.x),
    dpsi_i = wrap(theta_i - theta_{i-1}) in [-pi, pi).

Ours: a step with horizontal length below 1e-9 m keeps theta_i = theta_{i-1} (atan2(0, 0)
would turn the heading to +x), and dz_i = dp_i.z is returned beside the spec's pair, so
that Algorithm 7 can invert 3-D waypoints exactly: p_i = p_{i-1} + (h cos theta_i,
h sin theta_i, dz_i) with h = sqrt(dr_i^2 - dz_i^2), theta_i = theta_{i-1} + dpsi_i. With
dz = 0 that is Algorithm 7 / eq. 32 as written. The conversions run in float64 (positions
of ~100 m in float32 lose 1e-5 m, and the round trip must hold to 1e-6).

Each kernel has a numpy reference (``*_reference``) that the tests compare against.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

# Arc length (m) within which a waypoint counts as at a segment's end. A speed capped to
# the segment (v = dr / dt) lands exactly on the end, where float rounding (CUDA's fused
# multiply-adds vs the CPU) would otherwise pick either segment's limit for the next step.
ARC_EPS = 1.0e-9

from .query import trilinear

wp.set_module_options({"enable_backward": False})

N_MAX = 20
TWO_PI = 2.0 * math.pi


# ---- numpy references -------------------------------------------------------------------------
def wrap_reference(a):
    """Angles (rad) wrapped to [-pi, pi)."""
    a = np.asarray(a, np.float64)
    return a - TWO_PI * np.floor((a + math.pi) / TWO_PI)


def horizon_reference(d_clear, speed, *, clear=(3.0, 6.0), fast=(5.0, 6.0)) -> np.ndarray:
    """Eq. 30: N (B,) int32 from d_clear (B,) m (eq. 31) and speed |v_t| (B,) m/s.

    10 when d_clear < clear[0] or v > fast[1]; 20 when d_clear >= clear[1] and v <= fast[0];
    otherwise 15. Eq. 30 leaves d_clear >= 6 m with 5 < v <= 6 m/s unassigned; it gets the
    medium horizon (15), the case that bounds it on both sides.
    """
    d = np.asarray(d_clear, np.float64)
    v = np.asarray(speed, np.float64)
    n = np.full(d.shape, 15, np.int32)
    n[(d >= clear[1]) & (v <= fast[0])] = 20
    n[(d < clear[0]) | (v > fast[1])] = 10
    return n


def to_cylindrical_reference(waypoints, p0, psi0, n):
    """Algorithm 9. waypoints (B, N, 3) m, p0 (B, 3) m, psi0 (B,) rad, n (B,) ->
    (dr, dpsi, dz) each (B, N) float64, zero beyond n."""
    w = np.asarray(waypoints, np.float64)
    B, N, _ = w.shape
    prev = np.concatenate([np.asarray(p0, np.float64)[:, None], w[:, :-1]], axis=1)
    d = w - prev
    dr = np.linalg.norm(d, axis=2)
    dpsi = np.zeros((B, N))
    theta = np.asarray(psi0, np.float64).copy()
    for i in range(N):
        h = np.hypot(d[:, i, 0], d[:, i, 1])
        th = np.where(h > 1e-9, np.arctan2(d[:, i, 1], d[:, i, 0]), theta)
        dpsi[:, i] = wrap_reference(th - theta)
        theta = th
    valid = np.arange(N)[None] < np.asarray(n)[:, None]
    return np.where(valid, dr, 0.0), np.where(valid, dpsi, 0.0), np.where(valid, d[..., 2], 0.0)


def to_cartesian_reference(dr, dpsi, p0, psi0, n, dz=None):
    """Algorithm 7 (+ dz, module docstring): (B, N, 3) float64 waypoints, zero beyond n."""
    dr = np.asarray(dr, np.float64)
    dpsi = np.asarray(dpsi, np.float64)
    B, N = dr.shape
    dz = np.zeros_like(dr) if dz is None else np.asarray(dz, np.float64)
    out = np.zeros((B, N, 3))
    p = np.asarray(p0, np.float64).copy()
    theta = np.asarray(psi0, np.float64).copy()
    for i in range(N):
        theta = theta + dpsi[:, i]
        h = np.sqrt(np.maximum(dr[:, i] ** 2 - dz[:, i] ** 2, 0.0))
        p = p + np.stack([h * np.cos(theta), h * np.sin(theta), dz[:, i]], axis=1)
        out[:, i] = p
    return np.where((np.arange(N)[None] < np.asarray(n)[:, None])[..., None], out, 0.0)


def speed_limits_reference(dr, dpsi, clearance, *, v_max, a_max, straight=0.1, clear_d=(1.0, 2.0),
                           clear_f=(0.5, 0.75)):
    """Eq. 33-35 per segment: (v_curve, v_clear) (B, N) m/s. R_i = dr_i / |sin(dpsi_i / 2)|
    (eq. 34 as written: the chord radius would be half of it); straight below ``straight``."""
    dr = np.asarray(dr, np.float64)
    dpsi = np.asarray(dpsi, np.float64)
    s = np.abs(np.sin(0.5 * dpsi))
    with np.errstate(divide="ignore"):
        R = np.where(s > 0, dr / np.where(s > 0, s, 1.0), np.inf)
    v_curve = np.where(np.abs(dpsi) <= straight, v_max, np.minimum(v_max, np.sqrt(a_max * R)))
    c = np.asarray(clearance, np.float64)
    v_clear = np.where(c < clear_d[0], clear_f[0] * v_max, np.where(c < clear_d[1], clear_f[1] * v_max, v_max))
    return v_curve, v_clear


def speed_profile_reference(path, p0, n, v0, clearance, *, v_max, a_max, dt=0.1, cap_to_path=True, **kw):
    """Eq. 33-37 along a path, per drone (the kernel's algorithm, in numpy).

    path (B, N, 3) m: the trajectory's waypoints at 0.1 s (segment i runs p_{i-1} -> p_i,
    p_0 = p0 (B, 3)); n (B,) valid; v0 (B,) m/s current speed; clearance (B, N) m: ESDF at
    path waypoint i. Segment i's limit is min(v_curve_i, v_clear_i) (eq. 33-35, from its
    own dr, dpsi and end clearance) and, with ``cap_to_path``, its own speed dr_i / dt
    (ours: the profile only slows the trajectory, so it cannot run past the plan's end).
    The new waypoints walk the path by arc length: v_i = min(limit of the segment holding
    s_{i-1}, v_{i-1} + a_max dt) (eq. 36), s_i = s_{i-1} + v_i dt (eq. 37), clamped to the
    path's end. Returns (v (B, N), waypoints (B, N, 3), segment index (B, N)), zero beyond n.
    """
    path = np.asarray(path, np.float64)
    B, N, _ = path.shape
    p0 = np.asarray(p0, np.float64)
    dr, dpsi, _ = to_cylindrical_reference(path, p0, np.zeros(B), n)
    # the first segment's turn is taken against the heading of travel before it: unknown
    # here, so it is straight (dpsi_1 = heading vs. +x is not a turn of the path)
    dpsi[:, 0] = 0.0
    v_curve, v_clear = speed_limits_reference(dr, dpsi, clearance, v_max=v_max, a_max=a_max, **kw)
    lim = np.minimum(v_curve, v_clear)
    if cap_to_path:
        lim = np.minimum(lim, dr / dt)
    v = np.zeros((B, N))
    out = np.zeros((B, N, 3))
    seg = np.zeros((B, N), np.int32)
    for b in range(B):
        nb = int(n[b])
        pts = np.concatenate([p0[b:b + 1], path[b, :nb]])
        cum = np.concatenate([[0.0], np.cumsum(dr[b, :nb])])
        s, vp, k = 0.0, float(v0[b]), 0
        for i in range(nb):
            while k < nb - 1 and s >= cum[k + 1] - ARC_EPS:
                k += 1
            vi = min(lim[b, k], vp + a_max * dt)
            vi = max(vi, 0.0)
            s = min(s + vi * dt, cum[nb])
            v[b, i], seg[b, i] = vi, k
            j = min(int(np.searchsorted(cum, s + ARC_EPS, side="right")) - 1, nb - 1)
            f = (s - cum[j]) / dr[b, j] if dr[b, j] > 0 else 0.0
            out[b, i] = pts[j] + min(max(f, 0.0), 1.0) * (pts[j + 1] - pts[j])
            vp = vi
    return v, out, seg


def yaw_of_wxyz(q):
    """Heading (rad) of the body x axis projected on the horizontal, q (..., 4) [w, x, y, z]."""
    q = np.asarray(q, np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def quat_mul_wxyz(a, b):
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def euler_wxyz(roll, pitch, yaw):
    """Quaternion [w, x, y, z] of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = np.cos(0.5 * np.asarray(roll)), np.sin(0.5 * np.asarray(roll))
    cp, sp = np.cos(0.5 * np.asarray(pitch)), np.sin(0.5 * np.asarray(pitch))
    cy, sy = np.cos(0.5 * np.asarray(yaw)), np.sin(0.5 * np.asarray(yaw))
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


def perturb_reference(q, psi, dpsi, delta):
    """Eq. 45: q' = q * Quaternion(roll, 0, yaw); delta (B, 2) = (roll, yaw) rad, q (B, 4)
    [w, x, y, z], psi (B,) the heading the action is relative to, dpsi (B, N). The same
    spatial waypoints, seen from the perturbed heading psi' = psi + wrap(yaw(q') - yaw(q)):
    only the first step changes, dpsi_1' = wrap(dpsi_1 - (psi' - psi)). Returns
    (q' (B, 4), psi' (B,), dpsi' (B, N))."""
    delta = np.asarray(delta, np.float64)
    qp = quat_mul_wxyz(q, euler_wxyz(delta[:, 0], 0.0, delta[:, 1]))
    dyaw = wrap_reference(yaw_of_wxyz(qp) - yaw_of_wxyz(q))
    out = np.asarray(dpsi, np.float64).copy()
    out[:, 0] = wrap_reference(out[:, 0] - dyaw)
    return qp, np.asarray(psi, np.float64) + dyaw, out


# ---- Warp kernels --------------------------------------------------------------------------------
@wp.func
def _wrap(a: wp.float64):
    two_pi = wp.float64(TWO_PI)
    return a - two_pi * wp.floor((a + wp.float64(math.pi)) / two_pi)


@wp.kernel
def _horizon_kernel(
    # Data in:
    dclear_in: wp.array(dtype=float),
    speed_in: wp.array(dtype=float),
    clear_lo: float,
    clear_hi: float,
    slow: float,
    fast: float,
    # Out:
    n_out: wp.array(dtype=wp.int32),
):
    b = wp.tid()
    d = dclear_in[b]
    v = speed_in[b]
    n = 15
    if d >= clear_hi and v <= slow:
        n = 20
    if d < clear_lo or v > fast:
        n = 10
    n_out[b] = n


@wp.func
def _start(p0_in: wp.array2d(dtype=wp.float64), psi0_in: wp.array(dtype=wp.float64), b: int):
    # Drone b's start: position (x, y, z) and heading, where its waypoint scan begins.
    return p0_in[b, 0], p0_in[b, 1], p0_in[b, 2], psi0_in[b]


@wp.kernel
def _to_cylindrical_kernel(
    # Data in:
    wp_in: wp.array3d(dtype=wp.float64),
    p0_in: wp.array2d(dtype=wp.float64),
    psi0_in: wp.array(dtype=wp.float64),
    n_in: wp.array(dtype=wp.int32),
    # Out:
    dr_out: wp.array2d(dtype=wp.float64),
    dpsi_out: wp.array2d(dtype=wp.float64),
    dz_out: wp.array2d(dtype=wp.float64),
):
    # One thread per drone: theta_i depends on theta_{i-1} (a scan over at most 20 steps).
    b = wp.tid()
    nmax = wp_in.shape[1]
    n = n_in[b]
    px, py, pz, theta = _start(p0_in, psi0_in, b)
    zero = wp.float64(0.0)
    for i in range(nmax):
        if i < n:
            dx = wp_in[b, i, 0] - px
            dy = wp_in[b, i, 1] - py
            dz = wp_in[b, i, 2] - pz
            h = wp.sqrt(dx * dx + dy * dy)
            th = theta
            if h > wp.float64(1.0e-9):
                th = wp.atan2(dy, dx)
            dr_out[b, i] = wp.sqrt(dx * dx + dy * dy + dz * dz)
            dpsi_out[b, i] = _wrap(th - theta)
            dz_out[b, i] = dz
            theta = th
            px = wp_in[b, i, 0]
            py = wp_in[b, i, 1]
            pz = wp_in[b, i, 2]
        else:
            dr_out[b, i] = zero
            dpsi_out[b, i] = zero
            dz_out[b, i] = zero


@wp.kernel
def _to_cartesian_kernel(
    # Data in:
    dr_in: wp.array2d(dtype=wp.float64),
    dpsi_in: wp.array2d(dtype=wp.float64),
    dz_in: wp.array2d(dtype=wp.float64),
    p0_in: wp.array2d(dtype=wp.float64),
    psi0_in: wp.array(dtype=wp.float64),
    n_in: wp.array(dtype=wp.int32),
    # Out:
    wp_out: wp.array3d(dtype=wp.float64),
):
    b = wp.tid()
    nmax = dr_in.shape[1]
    n = n_in[b]
    px, py, pz, theta = _start(p0_in, psi0_in, b)
    zero = wp.float64(0.0)
    for i in range(nmax):
        if i < n:
            theta = theta + dpsi_in[b, i]
            r = dr_in[b, i]
            dz = dz_in[b, i]
            h = wp.sqrt(wp.max(r * r - dz * dz, zero))
            px = px + h * wp.cos(theta)
            py = py + h * wp.sin(theta)
            pz = pz + dz
            wp_out[b, i, 0] = px
            wp_out[b, i, 1] = py
            wp_out[b, i, 2] = pz
        else:
            wp_out[b, i, 0] = zero
            wp_out[b, i, 1] = zero
            wp_out[b, i, 2] = zero


@wp.func
def _seg_delta(path_in: wp.array3d(dtype=wp.float64), p0_in: wp.array2d(dtype=wp.float64), b: int, k: int):
    # Segment k of drone b's path, from the point before waypoint k (the start for k = 0).
    ax = p0_in[b, 0]
    ay = p0_in[b, 1]
    az = p0_in[b, 2]
    if k > 0:
        ax = path_in[b, k - 1, 0]
        ay = path_in[b, k - 1, 1]
        az = path_in[b, k - 1, 2]
    return path_in[b, k, 0] - ax, path_in[b, k, 1] - ay, path_in[b, k, 2] - az


@wp.func
def _seg_len(path_in: wp.array3d(dtype=wp.float64), p0_in: wp.array2d(dtype=wp.float64), b: int, k: int):
    dx, dy, dz = _seg_delta(path_in, p0_in, b, k)
    return wp.sqrt(dx * dx + dy * dy + dz * dz)


@wp.func
def _seg_heading(path_in: wp.array3d(dtype=wp.float64), p0_in: wp.array2d(dtype=wp.float64), b: int, k: int,
                 prev: wp.float64):
    dx, dy, dz = _seg_delta(path_in, p0_in, b, k)
    th = prev
    if wp.sqrt(dx * dx + dy * dy) > wp.float64(1.0e-9):
        th = wp.atan2(dy, dx)
    return th


@wp.func
def _seg_turn(path_in: wp.array3d(dtype=wp.float64), p0_in: wp.array2d(dtype=wp.float64), b: int, k: int):
    # dpsi of segment k against segment k-1 (0 for the first: no heading of travel before it);
    # the heading of a segment without horizontal length is its predecessor's (Algorithm 9, ours)
    th = wp.float64(0.0)
    out = wp.float64(0.0)
    for j in range(k + 1):
        th_new = _seg_heading(path_in, p0_in, b, j, th)
        if j == k and k > 0:
            out = _wrap(th_new - th)
        th = th_new
    return out


@wp.func
def _seg_limit(dr: wp.float64, dpsi: wp.float64, clear: wp.float64, v_max: wp.float64, a_max: wp.float64,
               straight: wp.float64, clear_lo: wp.float64, clear_hi: wp.float64, f_lo: wp.float64,
               f_hi: wp.float64, cap: int, dt: wp.float64):
    # eq. 33-35 (and the path's own speed with cap) for one segment
    v = v_max
    s = wp.abs(wp.sin(wp.float64(0.5) * dpsi))
    if wp.abs(dpsi) > straight and s > wp.float64(0.0):
        v = wp.min(v_max, wp.sqrt(a_max * dr / s))
    if clear < clear_lo:
        v = wp.min(v, f_lo * v_max)
    elif clear < clear_hi:
        v = wp.min(v, f_hi * v_max)
    if cap != 0:
        v = wp.min(v, dr / dt)
    return v


@wp.kernel
def _speed_profile_kernel(
    # Model:
    esdf: wp.array(dtype=float),
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    outside: float,
    # Data in:
    path_in: wp.array3d(dtype=wp.float64),
    p0_in: wp.array2d(dtype=wp.float64),
    n_in: wp.array(dtype=wp.int32),
    v0_in: wp.array(dtype=float),
    v_max: wp.float64,
    a_max: wp.float64,
    dt: wp.float64,
    straight: wp.float64,
    clear_lo: wp.float64,
    clear_hi: wp.float64,
    f_lo: wp.float64,
    f_hi: wp.float64,
    cap: int,
    # Out:
    v_out: wp.array2d(dtype=float),
    seg_out: wp.array2d(dtype=wp.int32),
    clear_out: wp.array2d(dtype=float),
    wp_out: wp.array3d(dtype=wp.float64),
):
    # One thread per drone; speed_profile_reference is the same algorithm in numpy, in the
    # same float64 operation order (steps capped at a segment's own speed land exactly on
    # its end, so a float32 walk would pick the other segment at such ties). The path has
    # at most N_MAX segments: per-segment values are recomputed on demand rather than
    # stored (no local arrays of runtime size in a kernel).
    b = wp.tid()
    nmax = path_in.shape[1]
    n = n_in[b]
    zero = wp.float64(0.0)
    # clearance at every path waypoint (eq. 35 queries the local ESDF there)
    for i in range(nmax):
        c = float(0.0)
        if i < n:
            q = wp.vec3(float(path_in[b, i, 0]), float(path_in[b, i, 1]), float(path_in[b, i, 2]))
            d, g = trilinear(esdf, b, origins[b], res, dims, q, outside)
            c = d
        clear_out[b, i] = c
    total = zero
    for i in range(nmax):
        if i < n:
            total = total + _seg_len(path_in, p0_in, b, i)
    s = zero
    vp = wp.float64(v0_in[b])
    k = int(0)
    cum_k = zero        # arc length at the start of segment k
    for i in range(nmax):
        if i < n:
            # advance k while s is at or past the end of segment k (k < n - 1)
            for _ in range(nmax):
                if k < n - 1:
                    len_k = _seg_len(path_in, p0_in, b, k)
                    if s >= cum_k + len_k - wp.float64(ARC_EPS):
                        cum_k = cum_k + len_k
                        k = k + 1
            lim = _seg_limit(_seg_len(path_in, p0_in, b, k), _seg_turn(path_in, p0_in, b, k),
                             wp.float64(clear_out[b, k]), v_max, a_max, straight, clear_lo, clear_hi, f_lo, f_hi,
                             cap, dt)
            vi = wp.max(wp.min(lim, vp + a_max * dt), zero)
            s = wp.min(s + vi * dt, total)
            v_out[b, i] = float(vi)
            seg_out[b, i] = k
            # position at arc length s: the last segment whose start is <= s
            acc = zero
            j_at = int(0)
            acc_at = zero
            for j in range(nmax):
                if j < n:
                    if j == 0 or s >= acc - wp.float64(ARC_EPS):
                        j_at = j
                        acc_at = acc
                    acc = acc + _seg_len(path_in, p0_in, b, j)
            lj = _seg_len(path_in, p0_in, b, j_at)
            f = zero
            if lj > zero:
                f = wp.clamp((s - acc_at) / lj, zero, wp.float64(1.0))
            for a in range(3):
                pa = p0_in[b, a]
                if j_at > 0:
                    pa = path_in[b, j_at - 1, a]
                wp_out[b, i, a] = pa + f * (path_in[b, j_at, a] - pa)
            vp = vi
        else:
            v_out[b, i] = 0.0
            seg_out[b, i] = 0
            for a in range(3):
                wp_out[b, i, a] = zero


@wp.kernel
def _perturb_kernel(
    # Data in:
    q_in: wp.array2d(dtype=wp.float64),
    psi_in: wp.array(dtype=wp.float64),
    dpsi_in: wp.array2d(dtype=wp.float64),
    delta_in: wp.array2d(dtype=wp.float64),
    # Out:
    q_out: wp.array2d(dtype=wp.float64),
    psi_out: wp.array(dtype=wp.float64),
    dpsi_out: wp.array2d(dtype=wp.float64),
):
    b = wp.tid()
    half = wp.float64(0.5)
    one = wp.float64(1.0)
    two = wp.float64(2.0)
    cr = wp.cos(half * delta_in[b, 0])
    sr = wp.sin(half * delta_in[b, 0])
    cy = wp.cos(half * delta_in[b, 1])
    sy = wp.sin(half * delta_in[b, 1])
    # Quaternion(roll, 0, yaw) = qz(yaw) qx(roll), [w, x, y, z]
    w2 = cr * cy
    x2 = sr * cy
    y2 = sr * sy
    z2 = cr * sy
    w1 = q_in[b, 0]
    x1 = q_in[b, 1]
    y1 = q_in[b, 2]
    z1 = q_in[b, 3]
    w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    x = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    y = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    z = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
    q_out[b, 0] = w
    q_out[b, 1] = x
    q_out[b, 2] = y
    q_out[b, 3] = z
    yaw0 = wp.atan2(two * (w1 * z1 + x1 * y1), one - two * (y1 * y1 + z1 * z1))
    yaw1 = wp.atan2(two * (w * z + x * y), one - two * (y * y + z * z))
    dyaw = _wrap(yaw1 - yaw0)
    psi_out[b] = psi_in[b] + dyaw
    for i in range(dpsi_in.shape[1]):
        dpsi_out[b, i] = dpsi_in[b, i]
    dpsi_out[b, 0] = _wrap(dpsi_in[b, 0] - dyaw)


# ---- wrappers -----------------------------------------------------------------------------------
def _f64(a, shape, device):
    if isinstance(a, wp.array):
        return a
    return wp.array(np.ascontiguousarray(np.broadcast_to(np.asarray(a, np.float64), shape)), dtype=wp.float64,
                    device=device)


def _i32(a, shape, device):
    if isinstance(a, wp.array):
        return a
    return wp.array(np.ascontiguousarray(np.broadcast_to(np.asarray(a, np.int32), shape)), dtype=wp.int32,
                    device=device)


def _f32(a, shape, device):
    if isinstance(a, wp.array):
        return a
    return wp.array(np.ascontiguousarray(np.broadcast_to(np.asarray(a, np.float32), shape)), dtype=float,
                    device=device)


class ActionKernels:
    """Preallocated per-tick action outputs for B drones (N_MAX = 20 slots); every method
    launches one kernel over the fleet and returns its (device) output arrays. Inputs may be
    numpy (copied in) or Warp arrays of the documented dtype (used as they are, so the tick
    can be captured in a CUDA graph)."""

    def __init__(self, batch: int, *, n_max: int = N_MAX, device: str = "cpu"):
        self.B = int(batch)
        self.N = int(n_max)
        self.device = device
        B, N = self.B, self.N
        z = lambda *s, dt=wp.float64: wp.zeros(s, dtype=dt, device=device)  # noqa: E731
        self.n = z(B, dt=wp.int32)
        self.dr, self.dpsi, self.dz = z(B, N), z(B, N), z(B, N)
        self.waypoints = z(B, N, 3)
        self.v = z(B, N, dt=float)
        self.seg = z(B, N, dt=wp.int32)
        self.clear = z(B, N, dt=float)
        self.profile_waypoints = z(B, N, 3)
        self.q, self.psi, self.dpsi_perturbed = z(B, 4), z(B), z(B, N)

    def horizon(self, d_clear, speed, *, clear=(3.0, 6.0), fast=(5.0, 6.0)):
        """Eq. 30 into self.n (B,) int32; d_clear (B,) m, speed (B,) m/s (float32)."""
        wp.launch(_horizon_kernel, dim=self.B,
                  inputs=[_f32(d_clear, (self.B,), self.device), _f32(speed, (self.B,), self.device),
                          float(clear[0]), float(clear[1]), float(fast[0]), float(fast[1])],
                  outputs=[self.n], device=self.device)
        return self.n

    def to_cylindrical(self, waypoints, p0, psi0, n):
        """Algorithm 9: waypoints (B, N, 3), p0 (B, 3), psi0 (B,) float64 -> dr, dpsi, dz (B, N)."""
        B, N = self.B, self.N
        wp.launch(_to_cylindrical_kernel, dim=B,
                  inputs=[_f64(waypoints, (B, N, 3), self.device), _f64(p0, (B, 3), self.device),
                          _f64(psi0, (B,), self.device), _i32(n, (B,), self.device)],
                  outputs=[self.dr, self.dpsi, self.dz], device=self.device)
        return self.dr, self.dpsi, self.dz

    def to_cartesian(self, dr, dpsi, p0, psi0, n, dz=None):
        """Algorithm 7 (+ dz): -> waypoints (B, N, 3) float64."""
        B, N = self.B, self.N
        dz = np.zeros((B, N)) if dz is None else dz
        wp.launch(_to_cartesian_kernel, dim=B,
                  inputs=[_f64(dr, (B, N), self.device), _f64(dpsi, (B, N), self.device), _f64(dz, (B, N), self.device),
                          _f64(p0, (B, 3), self.device), _f64(psi0, (B,), self.device), _i32(n, (B,), self.device)],
                  outputs=[self.waypoints], device=self.device)
        return self.waypoints

    def speed_profile(self, esdf, origins, res: float, shape, path, p0, n, v0, *, v_max: float, a_max: float,
                      dt: float = 0.1, cap_to_path: bool = True, straight: float = 0.1, clear_d=(1.0, 2.0),
                      clear_f=(0.5, 0.75), outside: float = -1.0):
        """Eq. 33-37 (speed_profile_reference) with the clearance read from the drones' local
        ESDFs: esdf (B, nx, ny, nz) float32 (flat Warp array or numpy), origins (B, 3).
        Returns (v (B, N) m/s, waypoints (B, N, 3) m, segment (B, N), clearance (B, N) m)."""
        B, N = self.B, self.N
        if isinstance(esdf, np.ndarray):
            esdf = wp.array(np.ascontiguousarray(esdf, np.float32).reshape(-1), dtype=float, device=self.device)
        org = origins if isinstance(origins, wp.array) else wp.array(np.asarray(origins, np.float32).reshape(B, 3),
                                                                     dtype=wp.vec3, device=self.device)
        wp.launch(_speed_profile_kernel, dim=B,
                  inputs=[esdf, org, float(res), wp.vec3i(*[int(s) for s in shape]), float(outside),
                          _f64(path, (B, N, 3), self.device), _f64(p0, (B, 3), self.device), _i32(n, (B,), self.device),
                          _f32(v0, (B,), self.device)]
                  + [wp.float64(x) for x in (v_max, a_max, dt, straight, clear_d[0], clear_d[1], clear_f[0], clear_f[1])]
                  + [int(bool(cap_to_path))],
                  outputs=[self.v, self.seg, self.clear, self.profile_waypoints], device=self.device)
        return self.v, self.profile_waypoints, self.seg, self.clear

    def perturb(self, q_wxyz, psi, dpsi, delta):
        """Eq. 45 (perturb_reference): q (B, 4) [w, x, y, z], psi (B,), dpsi (B, N), delta (B, 2)
        (roll, yaw) rad -> (q', psi', dpsi')."""
        B, N = self.B, self.N
        wp.launch(_perturb_kernel, dim=B,
                  inputs=[_f64(q_wxyz, (B, 4), self.device), _f64(psi, (B,), self.device), _f64(dpsi, (B, N), self.device),
                          _f64(delta, (B, 2), self.device)],
                  outputs=[self.q, self.psi, self.dpsi_perturbed], device=self.device)
        return self.q, self.psi, self.dpsi_perturbed


def copy_out(a: wp.array) -> np.ndarray:
    """numpy copy of a Warp array (on the CPU .numpy() aliases the device memory)."""
    return a.numpy().copy()
