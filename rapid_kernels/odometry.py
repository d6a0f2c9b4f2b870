"""VIO-like odometry (spec Table 15) beside ground truth, N drones, at the control rate.

Frames and units: world ENU (z up), body FLU; m, m/s, rad. Inputs are Newton's ``body_q``
(p, quat x y z w) and ``body_qd`` (v, w world). Per drone and tick of dt seconds:

* truth: position, velocity (world), attitude, body rates (FLU) copied out of Newton's
  state (what the dataset logs as ground truth and what the controller uses by default);
* estimate: p_hat = p + delta + sigma_p n, v_hat = v + sigma_v n,
  R_hat = R exp([sigma_att n]x) (body-frame perturbation), where the drift delta (m)
  integrates a drift velocity b: delta += b dt, b += sigma_b sqrt(dt) n. The episode draws
  b with |b| = drift rate (default Table 15's real-v2 VIO drift, 0.08 m/min) in a direction
  uniform on the sphere, so |delta| grows by that rate; sigma_b (m/s/sqrt(s)) lets it wander.

Random numbers are keyed by (seed, tick, drone) with ``tick`` read from a device counter.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def _randn3(state: wp.uint32) -> wp.vec3:
    return wp.vec3(wp.randn(state), wp.randn(state), wp.randn(state))


@wp.func
def quat_exp_small(r: wp.vec3) -> wp.quat:
    """Unit quaternion of rotation vector r (rad), exact for any angle."""
    a = wp.length(r)
    if a < 1.0e-9:
        return wp.quat(0.5 * r[0], 0.5 * r[1], 0.5 * r[2], 1.0)
    s = wp.sin(0.5 * a) / a
    return wp.quat(s * r[0], s * r[1], s * r[2], wp.cos(0.5 * a))


@wp.kernel
def _odometry_kernel(
    # Model:
    sigma_p: float,
    sigma_v: float,
    sigma_att: float,
    sigma_b: float,
    dt: float,
    seed: int,
    tick: wp.array(dtype=wp.int32),
    # Data in:
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    # Data in/out:
    drift: wp.array(dtype=wp.vec3),
    drift_vel: wp.array(dtype=wp.vec3),
    # Out:
    pos_out: wp.array(dtype=wp.vec3),
    vel_out: wp.array(dtype=wp.vec3),
    rot_out: wp.array(dtype=wp.quat),
    omega_out: wp.array(dtype=wp.vec3),
    est_pos_out: wp.array(dtype=wp.vec3),
    est_vel_out: wp.array(dtype=wp.vec3),
    est_rot_out: wp.array(dtype=wp.quat),
):
    i = wp.tid()
    x = body_q[i]
    p = wp.transform_get_translation(x)
    q = wp.transform_get_rotation(x)
    v = wp.spatial_top(body_qd[i])
    pos_out[i] = p
    vel_out[i] = v
    rot_out[i] = q
    omega_out[i] = wp.quat_rotate_inv(q, wp.spatial_bottom(body_qd[i]))
    state = wp.rand_init(seed, tick[0] * 65537 + i)
    b = drift_vel[i] + sigma_b * wp.sqrt(dt) * _randn3(state)
    d = drift[i] + b * dt
    drift_vel[i] = b
    drift[i] = d
    est_pos_out[i] = p + d + sigma_p * _randn3(state)
    est_vel_out[i] = v + sigma_v * _randn3(state)
    est_rot_out[i] = wp.normalize(q * quat_exp_small(sigma_att * _randn3(state)))


class Odometry:
    """Ground truth and VIO-like estimates of N drones (all (N,) device arrays):
    ``pos``, ``vel`` vec3 world (m, m/s), ``rot`` quat body-to-world, ``omega`` vec3 body
    rad/s; ``est_pos``, ``est_vel``, ``est_rot`` the estimates; ``drift`` vec3 m (p_hat - p
    before white noise) and ``drift_vel`` vec3 m/s."""

    def __init__(self, n: int, *, sigma_p: float = 0.01, sigma_v: float = 0.02, sigma_att: float = 0.005,
                 sigma_b: float = 1.0e-4, seed: int = 0, device: str = "cpu"):
        self.n = int(n)
        self.device = device
        self.sigma = (float(sigma_p), float(sigma_v), float(sigma_att), float(sigma_b))
        self.seed = int(seed)
        z = lambda dt=wp.vec3: wp.zeros(self.n, dtype=dt, device=device)  # noqa: E731
        self.pos, self.vel, self.omega, self.est_pos, self.est_vel = z(), z(), z(), z(), z()
        self.rot, self.est_rot = z(wp.quat), z(wp.quat)
        self.drift, self.drift_vel = z(), z()

    def set_episode(self, drift_vel):
        """drift_vel (N, 3) m/s; resets the accumulated drift to zero."""
        self.drift_vel.assign(np.asarray(drift_vel, np.float32).reshape(self.n, 3))
        self.drift.zero_()

    def update(self, body_q, body_qd, dt: float, tick):
        sp, sv, sa, sb = self.sigma
        wp.launch(_odometry_kernel, dim=self.n,
                  inputs=[sp, sv, sa, sb, float(dt), self.seed, tick, body_q, body_qd, self.drift, self.drift_vel],
                  outputs=[self.pos, self.vel, self.rot, self.omega, self.est_pos, self.est_vel, self.est_rot],
                  device=self.device)
