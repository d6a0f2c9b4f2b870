"""Geometric controller (spec 10.3.1, eqs. 79-83) batched over a fleet: one launch, N drones.

Frames and units: world ENU (z up), body FLU; metres, seconds, radians, newtons.
Quaternions are Warp's (x, y, z, w), body-to-world.

Per drone i at a control tick (50 Hz):

    e_p = p_ref - p                                   (79)
    e_v = v_ref - v                                   (80)
    a_des = K_p * e_p + K_v * e_v + a_ref + g e_z     (81, plus the reference's acceleration
                                                       as feed-forward; * is per axis)
    F = m_est * |a_des|                               (82)
    b3 = a_des / |a_des|, b1c = (cos yaw, sin yaw, 0), b2 = b3 x b1c / |.|, b1 = b2 x b3
    R_des = [b1 b2 b3]
    e_R = 1/2 (R_des^T R - R^T R_des)^vee             (the rotation vector of R_des^T R for
                                                       small errors, body frame)
    w_cmd = R^T R_des w_ff - K_R * e_R                (83, with the sign that drives R to
                                                       R_des; the spec's (R_des - R)^vee is
                                                       read as this attitude error)

The feed-forward body rate w_ff (in the R_des frame) follows the flat-output map of
Mellinger and Kumar (2011) from the reference jerk and yaw rate:
h = (j - (b3 . j) b3) / |a_des|, w_ff = (-h . b2, h . b1, yaw_rate * b3_z). With zero jerk
and yaw rate the controller is exactly eqs. 79-83.

The reference is a table at control times, shape (N, K) per field, flattened to N*K. A
drone reads row ``clamp(tick - ref_offset[i], 0, K - 1)`` where ``tick`` is a device
counter of control ticks, so a captured CUDA graph walks the table without host work.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .shapes import quat_to_matrix

wp.set_module_options({"enable_backward": False})

GRAVITY = 9.81


@wp.func
def _vee_skew_part(m: wp.mat33) -> wp.vec3:
    # vee of the skew-symmetric part (m - m^T) / 2.
    return wp.vec3(0.5 * (m[2, 1] - m[1, 2]), 0.5 * (m[0, 2] - m[2, 0]), 0.5 * (m[1, 0] - m[0, 1]))


@wp.func
def desired_rotation(a_des: wp.vec3, yaw: float) -> wp.mat33:
    """R_des whose third column is a_des / |a_des| and whose heading is yaw (rad)."""
    n = wp.length(a_des)
    b3 = wp.vec3(0.0, 0.0, 1.0)
    if n > 1.0e-6:
        b3 = a_des / n
    b1c = wp.vec3(wp.cos(yaw), wp.sin(yaw), 0.0)
    b2 = wp.cross(b3, b1c)
    nb2 = wp.length(b2)
    if nb2 < 1.0e-6:
        # Thrust axis horizontal along the heading: any b2 orthogonal to b3 will do.
        b2 = wp.cross(b3, wp.vec3(-wp.sin(yaw), wp.cos(yaw), 0.0))
        nb2 = wp.length(b2)
    b2 = b2 / nb2
    b1 = wp.cross(b2, b3)
    return wp.matrix_from_cols(b1, b2, b3)


@wp.kernel
def _controller_kernel(
    # Model:
    kp: wp.array(dtype=wp.vec3),
    kv: wp.array(dtype=wp.vec3),
    kr: wp.array(dtype=wp.vec3),
    mass_est: wp.array(dtype=float),
    gravity: float,
    # Data in:
    pos_in: wp.array(dtype=wp.vec3),
    vel_in: wp.array(dtype=wp.vec3),
    rot_in: wp.array(dtype=wp.quat),
    ref_p: wp.array(dtype=wp.vec3),
    ref_v: wp.array(dtype=wp.vec3),
    ref_a: wp.array(dtype=wp.vec3),
    ref_j: wp.array(dtype=wp.vec3),
    ref_yaw: wp.array(dtype=float),
    ref_yaw_rate: wp.array(dtype=float),
    ref_len: int,
    ref_offset: wp.array(dtype=wp.int32),
    tick: wp.array(dtype=wp.int32),
    # Out:
    thrust_out: wp.array(dtype=float),
    rate_out: wp.array(dtype=wp.vec3),
    err_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    k = wp.clamp(tick[0] - ref_offset[i], 0, ref_len - 1)
    r = i * ref_len + k
    p = pos_in[i]
    v = vel_in[i]
    q = rot_in[i]
    e_p = ref_p[r] - p
    e_v = ref_v[r] - v
    a_des = wp.cw_mul(kp[i], e_p) + wp.cw_mul(kv[i], e_v) + ref_a[r] + wp.vec3(0.0, 0.0, gravity)
    n = wp.length(a_des)
    thrust_out[i] = mass_est[i] * n
    rd = desired_rotation(a_des, ref_yaw[r])
    rm = wp.quat_to_matrix(q)
    e_r = _vee_skew_part(wp.transpose(rd) * rm)
    b1 = wp.vec3(rd[0, 0], rd[1, 0], rd[2, 0])
    b2 = wp.vec3(rd[0, 1], rd[1, 1], rd[2, 1])
    b3 = wp.vec3(rd[0, 2], rd[1, 2], rd[2, 2])
    w_ff = wp.vec3(0.0, 0.0, 0.0)
    if n > 1.0e-6:
        jr = ref_j[r]
        h = (jr - wp.dot(b3, jr) * b3) / n
        w_ff = wp.vec3(-wp.dot(h, b2), wp.dot(h, b1), ref_yaw_rate[r] * b3[2])
    rate_out[i] = wp.transpose(rm) * (rd * w_ff) - wp.cw_mul(kr[i], e_r)
    err_out[i] = e_p


def controller_reference(kp, kv, kr, mass_est, pos, vel, rot_xyzw, ref_p, ref_v, ref_a, ref_j, ref_yaw, ref_yaw_rate,
                         gravity: float = GRAVITY):
    """numpy reference of the controller for one row of reference per drone (all (N, 3) / (N,)).

    Returns (thrust (N,) N, body-rate command (N, 3) rad/s body frame, e_p (N, 3) m)."""
    n_d = pos.shape[0]
    thrust = np.zeros(n_d)
    rate = np.zeros((n_d, 3))
    e_out = np.zeros((n_d, 3))
    for i in range(n_d):
        e_p = ref_p[i] - pos[i]
        e_v = ref_v[i] - vel[i]
        a_des = kp[i] * e_p + kv[i] * e_v + ref_a[i] + np.array([0.0, 0.0, gravity])
        n = np.linalg.norm(a_des)
        thrust[i] = mass_est[i] * n
        b3 = a_des / n if n > 1e-6 else np.array([0.0, 0.0, 1.0])
        yaw = ref_yaw[i]
        b2 = np.cross(b3, [np.cos(yaw), np.sin(yaw), 0.0])
        if np.linalg.norm(b2) < 1e-6:
            b2 = np.cross(b3, [-np.sin(yaw), np.cos(yaw), 0.0])
        b2 /= np.linalg.norm(b2)
        b1 = np.cross(b2, b3)
        rd = np.stack([b1, b2, b3], axis=1)
        rm = quat_to_matrix(rot_xyzw[i])
        m = rd.T @ rm
        e_r = 0.5 * np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
        w_ff = np.zeros(3)
        if n > 1e-6:
            h = (ref_j[i] - np.dot(b3, ref_j[i]) * b3) / n
            w_ff = np.array([-np.dot(h, b2), np.dot(h, b1), ref_yaw_rate[i] * b3[2]])
        rate[i] = rm.T @ (rd @ w_ff) - kr[i] * e_r
        e_out[i] = e_p
    return thrust, rate, e_out


class GeometricController:
    """Controller of N drones with per-drone gains; owns its outputs.

    Arrays (device): ``thrust`` (N,) N collective thrust command; ``rate`` (N,) vec3 body-rate
    command rad/s (FLU, before clipping); ``pos_err`` (N,) vec3 e_p in m (world).
    Gains ``kp``, ``kv`` (1/s^2, 1/s) and ``kr`` (1/s) are (N,) vec3, ``mass_est`` (N,) kg.
    """

    def __init__(self, n: int, *, ref_len: int = 1, gravity: float = GRAVITY, device: str = "cpu"):
        self.n = int(n)
        self.device = device
        self.gravity = float(gravity)
        self.kp = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.kv = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.kr = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.mass_est = wp.zeros(self.n, dtype=float, device=device)
        self.thrust = wp.zeros(self.n, dtype=float, device=device)
        self.rate = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.pos_err = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.ref_offset = wp.zeros(self.n, dtype=wp.int32, device=device)
        self.tick = wp.zeros(1, dtype=wp.int32, device=device)
        self.alloc_reference(ref_len)

    def alloc_reference(self, ref_len: int):
        """(Re)allocate the reference table with K = ref_len rows per drone (outside capture)."""
        self.ref_len = int(ref_len)
        m = self.n * self.ref_len
        d = self.device
        self.ref_p, self.ref_v = wp.zeros(m, dtype=wp.vec3, device=d), wp.zeros(m, dtype=wp.vec3, device=d)
        self.ref_a, self.ref_j = wp.zeros(m, dtype=wp.vec3, device=d), wp.zeros(m, dtype=wp.vec3, device=d)
        self.ref_yaw, self.ref_yaw_rate = wp.zeros(m, dtype=float, device=d), wp.zeros(m, dtype=float, device=d)

    def set_gains(self, kp, kv, kr, mass_est):
        """Copy per-drone gains (N, 3) and the controller's mass (N,) kg onto the device."""
        for dst, src in ((self.kp, kp), (self.kv, kv), (self.kr, kr)):
            a = np.asarray(src, np.float32).reshape(self.n, 3)
            dst.assign(a)
        self.mass_est.assign(np.asarray(mass_est, np.float32).reshape(self.n))

    def set_reference(self, p, v, a, yaw, *, jerk=None, yaw_rate=None, offset=None):
        """Upload a reference table: p, v, a, jerk (N, K, 3) world m, m/s, m/s^2, m/s^3;
        yaw, yaw_rate (N, K) rad, rad/s. Row k is the reference at control tick
        ``offset[i] + k`` (offset (N,) int, default the current tick of zero)."""
        p = np.asarray(p, np.float32)
        if p.ndim != 3 or p.shape[0] != self.n or p.shape[2] != 3:
            raise ValueError(f"GeometricController.set_reference: p has shape {p.shape}, expected ({self.n}, K, 3)")
        k = p.shape[1]
        if k != self.ref_len:
            self.alloc_reference(k)
        z3 = np.zeros_like(p)
        z1 = np.zeros(p.shape[:2], np.float32)
        for dst, src, zero in ((self.ref_p, p, z3), (self.ref_v, v, z3), (self.ref_a, a, z3),
                               (self.ref_j, jerk, z3), (self.ref_yaw, yaw, z1), (self.ref_yaw_rate, yaw_rate, z1)):
            arr = zero if src is None else np.asarray(src, np.float32).reshape(zero.shape)
            dst.assign(arr.reshape((self.n * k,) + zero.shape[2:]))
        off = np.zeros(self.n, np.int32) if offset is None else np.asarray(offset, np.int32).reshape(self.n)
        self.ref_offset.assign(off)

    def update(self, pos, vel, rot):
        """Launch for all drones: pos, vel (N,) vec3 world; rot (N,) quat body-to-world."""
        wp.launch(_controller_kernel, dim=self.n,
                  inputs=[self.kp, self.kv, self.kr, self.mass_est, self.gravity, pos, vel, rot,
                          self.ref_p, self.ref_v, self.ref_a, self.ref_j, self.ref_yaw, self.ref_yaw_rate,
                          self.ref_len, self.ref_offset, self.tick],
                  outputs=[self.thrust, self.rate, self.pos_err], device=self.device)
