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


@wp.kernel
def _store(slot: int, shift: int, per: int, acc_in: wp.array(dtype=wp.vec3), gyro_in: wp.array(dtype=wp.vec3),
           acc_buf: wp.array2d(dtype=wp.vec3), gyro_buf: wp.array2d(dtype=wp.vec3)):
    # Drone i's sample into column ``slot`` of the step's buffer; ``shift``: the buffer is
    # full, drop its oldest first (keep the newest per_step).
    i = wp.tid()
    if shift != 0:
        for k in range(per - 1):
            acc_buf[i, k] = acc_buf[i, k + 1]
            gyro_buf[i, k] = gyro_buf[i, k + 1]
    acc_buf[i, slot] = acc_in[i]
    gyro_buf[i, slot] = gyro_in[i]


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
        # The step's samples stay on the device until take(): one host copy a logged step,
        # not one a 200 Hz tick.
        self.accel = wp.zeros((self.n, self.per_step), dtype=wp.vec3, device=device)
        self.gyro = wp.zeros((self.n, self.per_step), dtype=wp.vec3, device=device)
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
        self.imu.advance(self.rot, self.acc_w, self.omega)
        full = self.count == self.per_step  # a step's worth already held: keep the newest
        if full:
            self.count -= 1
        wp.launch(_store, dim=self.n, inputs=[self.count, int(full), self.per_step, self.imu.acc, self.imu.gyro],
                  outputs=[self.accel, self.gyro], device=self.device)
        self.count += 1

    def take(self):
        """(accel, gyro) (n, per_step, 3) of the samples since the last take (zeros where
        fewer came), and start the next step's buffer."""
        a = self.accel.numpy().reshape(self.n, self.per_step, 3).copy()
        g = self.gyro.numpy().reshape(self.n, self.per_step, 3).copy()
        self.accel.zero_()
        self.gyro.zero_()
        self.count = 0
        return a, g
