"""Quadrotor actuator model (spec 3.6.1, 10.3.3, eqs. 88-90), one physics step for N drones.

Frames and units: world ENU (z up), body FLU; N, N m, rad/s, s. ``body_q`` / ``body_qd``
are Newton's: transform (p, quat x y z w) of the body, spatial vector (v, w) of the COM
in the world frame. Output ``body_f`` is Newton's world-frame (force, torque) about the COM.

Per drone, every physics step of dt seconds:

1. Saturate the commands: F_c = clip(F_cmd, F_min, F_max) (eq. 89, 5..35 N);
   w_c = clip(w_cmd, -w_max, w_max) per axis (eq. 90, 4 rad/s).
2. Body-rate inner loop (ours; the spec names none): a proportional rate loop with
   gyroscopic feed-forward, tau_c = J (k_w (w_c - w_b)) + w_b x J w_b, clipped per axis to
   +-tau_max (what differential rotor thrust can give; ours). J is the drone's
   (randomised) inertia, so the loop's bandwidth is k_w for every drone.
3. First-order motor lag (eq. 88) on collective thrust and on torque (the rotors make
   both), discretised exactly for a command held over the step:
   x += (1 - exp(-dt / tau)) (x_c - x). A step in F_cmd is therefore sampled exactly from
   F(t) = F_c + (F0 - F_c) exp(-t / tau). As the lag preserves bounds, saturating before it
   is the same as eq. 89's saturation of F_actual.
4. Wrench: force R (0, 0, F) + F_wind (world), torque R tau.

With k_w = 40 1/s and tau = 0.02 s the rate loop w/w_c = k_w / (tau s^2 + s + k_w) has
w_n = 44.7 rad/s and damping 0.56 (0.50 at tau = 0.025 s). k_w sets most of the tracking
error on fast paths (docs/sim.md: 0.09 m at 20 1/s, 0.05 m at 40 1/s on the 7 m/s
figure-eight); 40 1/s is a typical multirotor rate-loop bandwidth.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .shapes import quat_to_matrix

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _actuator_kernel(
    # Model:
    inertia: wp.array(dtype=wp.mat33),
    tau_motor: wp.array(dtype=float),
    f_min: float,
    f_max: float,
    rate_max: float,
    rate_gain: float,
    torque_max: wp.vec3,
    dt: float,
    # Data in:
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    thrust_cmd: wp.array(dtype=float),
    rate_cmd: wp.array(dtype=wp.vec3),
    wind_force: wp.array(dtype=wp.vec3),
    # Data in/out:
    thrust_act: wp.array(dtype=float),
    torque_act: wp.array(dtype=wp.vec3),
    # Out:
    body_f: wp.array(dtype=wp.spatial_vector),
    rate_clipped_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    q = wp.transform_get_rotation(body_q[i])
    w_b = wp.quat_rotate_inv(q, wp.spatial_bottom(body_qd[i]))
    f_c = wp.clamp(thrust_cmd[i], f_min, f_max)
    rc = rate_cmd[i]
    w_c = wp.vec3(wp.clamp(rc[0], -rate_max, rate_max), wp.clamp(rc[1], -rate_max, rate_max),
                  wp.clamp(rc[2], -rate_max, rate_max))
    j = inertia[i]
    t_c = j * (rate_gain * (w_c - w_b)) + wp.cross(w_b, j * w_b)
    t_c = wp.vec3(wp.clamp(t_c[0], -torque_max[0], torque_max[0]), wp.clamp(t_c[1], -torque_max[1], torque_max[1]),
                  wp.clamp(t_c[2], -torque_max[2], torque_max[2]))
    alpha = 1.0 - wp.exp(-dt / tau_motor[i])
    f = thrust_act[i] + alpha * (f_c - thrust_act[i])
    t = torque_act[i] + alpha * (t_c - torque_act[i])
    thrust_act[i] = f
    torque_act[i] = t
    force = wp.quat_rotate(q, wp.vec3(0.0, 0.0, f)) + wind_force[i]
    body_f[i] = wp.spatial_vector(force, wp.quat_rotate(q, t))
    rate_clipped_out[i] = w_c


def actuator_reference(inertia, tau_motor, f_min, f_max, rate_max, rate_gain, torque_max, dt,
                       pos_rot_xyzw, omega_world, thrust_cmd, rate_cmd, wind_force, thrust_act, torque_act):
    """numpy reference of one actuator step. Shapes: inertia (N, 3, 3); tau (N,); rot (N, 4);
    omega_world, rate_cmd, wind_force, torque_act (N, 3); thrust_cmd, thrust_act (N,).

    Returns (force_world (N, 3), torque_world (N, 3), thrust_act (N,), torque_act (N, 3))."""
    r = quat_to_matrix(pos_rot_xyzw)
    w_b = np.einsum("nji,nj->ni", r, omega_world)
    f_c = np.clip(thrust_cmd, f_min, f_max)
    w_c = np.clip(rate_cmd, -rate_max, rate_max)
    jw = np.einsum("nij,nj->ni", inertia, w_b)
    t_c = np.einsum("nij,nj->ni", inertia, rate_gain * (w_c - w_b)) + np.cross(w_b, jw)
    t_c = np.clip(t_c, -np.asarray(torque_max), np.asarray(torque_max))
    alpha = 1.0 - np.exp(-dt / np.asarray(tau_motor))
    f = thrust_act + alpha * (f_c - thrust_act)
    t = torque_act + alpha[:, None] * (t_c - torque_act)
    force = r[:, :, 2] * f[:, None] + wind_force
    torque = np.einsum("nij,nj->ni", r, t)
    return force, torque, f, t


class Actuators:
    """Motor state of N drones (``thrust_act`` (N,) N, ``torque_act`` (N,) vec3 N m, body frame)
    and the per-episode lag ``tau`` (N,) s; ``step`` writes Newton's ``body_f``."""

    def __init__(self, n: int, *, f_min: float = 5.0, f_max: float = 35.0, rate_max: float = 4.0,
                 rate_gain: float = 40.0, torque_max=(1.0, 1.0, 0.3), device: str = "cpu"):
        if not (0.0 <= f_min < f_max):
            raise ValueError(f"Actuators: thrust range [{f_min}, {f_max}] must satisfy 0 <= min < max")
        self.n = int(n)
        self.device = device
        self.f_min, self.f_max, self.rate_max, self.rate_gain = float(f_min), float(f_max), float(rate_max), \
            float(rate_gain)
        self.torque_max = wp.vec3(*[float(t) for t in torque_max])
        self.tau = wp.full(self.n, 0.02, dtype=float, device=device)
        self.thrust_act = wp.zeros(self.n, dtype=float, device=device)
        self.torque_act = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.rate_clipped = wp.zeros(self.n, dtype=wp.vec3, device=device)

    def step(self, inertia, body_q, body_qd, thrust_cmd, rate_cmd, wind_force, body_f, dt: float):
        wp.launch(_actuator_kernel, dim=self.n,
                  inputs=[inertia, self.tau, self.f_min, self.f_max, self.rate_max, self.rate_gain, self.torque_max,
                          float(dt), body_q, body_qd, thrust_cmd, rate_cmd, wind_force, self.thrust_act,
                          self.torque_act],
                  outputs=[body_f, self.rate_clipped], device=self.device)
