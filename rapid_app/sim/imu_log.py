"""The fleet's IMUs (spec 3.5: 200 Hz accelerometer + gyroscope; Algorithm 5 line 9, "read
IMU at 200 Hz (buffered)"), sampled inside the physics loop and handed to each logged step.

IMU tick j falls at t_j = j / rate. The physics step that covers it ((m dt, (m + 1) dt])
gives the sample: the acceleration is that step's velocity change over dt (world), read
in the body frame of the step's start (where its forces were computed), the body rates
those at its end, so a sample lags its tick by under one physics step (2 ms at 500 Hz). rapid_kernels.imu adds the noise and bias walk. A logged step holds
the ``per_step`` samples since the previous one, oldest first (spec 8: "depth + RGB + IMU
logged synchronously").
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from rapid_kernels.imu import Imu, ImuParams

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _imu_inputs(
    dt: float,
    q_before: wp.array(dtype=wp.transform),
    qd_before: wp.array(dtype=wp.spatial_vector),
    q_after: wp.array(dtype=wp.transform),
    qd_after: wp.array(dtype=wp.spatial_vector),
    # Out:
    rot_out: wp.array(dtype=wp.quat),
    acc_out: wp.array(dtype=wp.vec3),
    omega_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    # The step's forces were computed at its start attitude (the actuators read s0): the
    # accelerometer reads the velocity change in that frame; the gyro the end rates.
    q0 = wp.transform_get_rotation(q_before[i])
    q1 = wp.transform_get_rotation(q_after[i])
    rot_out[i] = q0
    acc_out[i] = (wp.spatial_top(qd_after[i]) - wp.spatial_top(qd_before[i])) / dt
    omega_out[i] = wp.quat_rotate_inv(q1, wp.spatial_bottom(qd_after[i]))


class ImuLog:
    """n drones' IMUs at ``params.rate_hz`` for a fleet stepping at ``physics_hz`` and
    logging at ``logging_hz`` (rate a whole multiple of the logging rate)."""

    def __init__(self, n: int, params: ImuParams, *, physics_hz: float, logging_hz: float, seed: int = 0,
                 device: str = "cpu"):
        self.n = int(n)
        self.imu = Imu(self.n, params=params, seed=seed, device=device)
        self.rate = float(params.rate_hz)
        self.dt = 1.0 / float(physics_hz)
        self.per_step = int(round(self.rate / float(logging_hz)))
        self.device = device
        self.rot = wp.empty(self.n, dtype=wp.quat, device=device)
        self.acc_w = wp.empty(self.n, dtype=wp.vec3, device=device)
        self.omega = wp.empty(self.n, dtype=wp.vec3, device=device)
        self.accel = np.zeros((self.n, self.per_step, 3), np.float32)
        self.gyro = np.zeros((self.n, self.per_step, 3), np.float32)
        self.count = 0

    def _ticks_by(self, m: int) -> int:
        """IMU ticks j >= 1 with t_j <= m dt (exact for rates that divide the physics rate's
        multiples; the 1e-9 absorbs float rounding at a tick on a step boundary)."""
        return int(math.floor(m * self.dt * self.rate + 1e-9))

    def physics_step(self, before, after, m: int):
        """Called after physics step m (from state ``before`` to ``after``, Newton states)."""
        if self._ticks_by(m + 1) == self._ticks_by(m):
            return
        wp.launch(_imu_inputs, dim=self.n, inputs=[self.dt, before.body_q, before.body_qd, after.body_q, after.body_qd],
                  outputs=[self.rot, self.acc_w, self.omega], device=self.device)
        acc, gyro = self.imu.sample(self.rot, self.acc_w, self.omega)
        if self.count == self.per_step:  # a step's worth already held: keep the newest
            self.accel[:, :-1] = self.accel[:, 1:]
            self.gyro[:, :-1] = self.gyro[:, 1:]
            self.count -= 1
        self.accel[:, self.count] = acc
        self.gyro[:, self.count] = gyro
        self.count += 1

    def take(self):
        """(accel, gyro) (n, per_step, 3) of the samples since the last take (zeros where
        fewer came), and start the next step's buffer."""
        a, g = self.accel.copy(), self.gyro.copy()
        self.accel[:] = 0.0
        self.gyro[:] = 0.0
        self.count = 0
        return a, g
