"""IMU model (spec 3.5: 6-DOF accelerometer + gyroscope at 200 Hz), batched over drones.

From the body state in the world (ENU, z up): accelerometer = specific force in the body
frame (FLU), f = R^T (a - g) with g = (0, 0, -9.81) m/s^2, so a hovering drone reads
+9.81 on z; gyroscope = body rates. Each sample adds white noise (sigma_acc 0.01 m/s^2,
sigma_gyro 0.001 rad/s) and a bias that performs a random walk,
b_{k+1} = b_k + sigma_bias * sqrt(dt) * N(0, I) (bias instability densities are ours:
the spec gives none). Random numbers are keyed by (seed, step, drone): a hashed stream
per (seed, step) (``noise.stream_key``; the old ``step * 65537`` overflowed int32 after
164 s at 200 Hz) with the drone index as the offset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .noise import STREAM_IMU, stream_key

wp.set_module_options({"enable_backward": False})

GRAVITY = 9.81


@dataclass(frozen=True)
class ImuParams:
    rate_hz: float = 200.0
    sigma_acc: float = 0.01  # m/s^2 per sample
    sigma_gyro: float = 0.001  # rad/s per sample
    bias_acc_rw: float = 0.001  # m/s^2 / sqrt(s)
    bias_gyro_rw: float = 0.0001  # rad/s / sqrt(s)


@wp.func
def _randn3(state: wp.uint32) -> wp.vec3:
    return wp.vec3(wp.randn(state), wp.randn(state), wp.randn(state))


@wp.kernel
def _imu_kernel(
    sigma_acc: float,
    sigma_gyro: float,
    bias_acc_step: float,
    bias_gyro_step: float,
    key: int,
    # Data in:
    rot_in: wp.array(dtype=wp.quat),
    acc_world_in: wp.array(dtype=wp.vec3),
    omega_body_in: wp.array(dtype=wp.vec3),
    # Data in/out:
    bias_acc: wp.array(dtype=wp.vec3),
    bias_gyro: wp.array(dtype=wp.vec3),
    # Out:
    acc_out: wp.array(dtype=wp.vec3),
    gyro_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    state = wp.rand_init(key, i)  # key: stream (seed, step, STREAM_IMU), see noise.stream_key
    ba = bias_acc[i] + bias_acc_step * _randn3(state)
    bg = bias_gyro[i] + bias_gyro_step * _randn3(state)
    bias_acc[i] = ba
    bias_gyro[i] = bg
    f = wp.quat_rotate_inv(rot_in[i], acc_world_in[i] - wp.vec3(0.0, 0.0, -9.81))
    acc_out[i] = f + ba + sigma_acc * _randn3(state)
    gyro_out[i] = omega_body_in[i] + bg + sigma_gyro * _randn3(state)


class Imu:
    """IMUs of N drones; ``sample`` advances one 1/rate step and returns (acc, gyro)."""

    def __init__(self, n: int, *, params: ImuParams | None = None, seed: int = 0, device: str = "cpu"):
        self.n = int(n)
        self.p = params or ImuParams()
        self.seed = int(seed)
        self.device = device
        self.step = 0
        self.bias_acc = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.bias_gyro = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.acc = wp.empty(self.n, dtype=wp.vec3, device=device)
        self.gyro = wp.empty(self.n, dtype=wp.vec3, device=device)

    def sample(self, quat, acc_world, omega_body):
        """quat (N, 4) xyzw body-to-world, acc_world (N, 3) m/s^2, omega_body (N, 3) rad/s.
        Returns (acc (N, 3) m/s^2, gyro (N, 3) rad/s) in the body frame."""
        self.advance(quat, acc_world, omega_body)
        return self.acc.numpy().copy(), self.gyro.numpy().copy()

    def advance(self, quat, acc_world, omega_body):
        """``sample`` without the host copy: the readings stay in ``self.acc`` and
        ``self.gyro`` (N vec3 on the device) until the next call."""
        dev = self.device
        dt = 1.0 / self.p.rate_hz

        def arr(a, dtype, w):
            return a if isinstance(a, wp.array) else wp.array(np.asarray(a, np.float32).reshape(self.n, w),
                                                                  dtype=dtype, device=dev)

        wp.launch(_imu_kernel, dim=self.n,
                  inputs=[self.p.sigma_acc, self.p.sigma_gyro, self.p.bias_acc_rw * np.sqrt(dt),
                          self.p.bias_gyro_rw * np.sqrt(dt), stream_key(self.seed, self.step, STREAM_IMU),
                          arr(quat, wp.quat, 4), arr(acc_world, wp.vec3, 3), arr(omega_body, wp.vec3, 3)],
                  outputs=[self.bias_acc, self.bias_gyro, self.acc, self.gyro], device=dev)
        self.step += 1
