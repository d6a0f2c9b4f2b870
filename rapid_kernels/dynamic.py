"""Moving obstacles on the device: p(t) = p0 + v t + A sin(w t + phi) d (spec 7.3).

The same closed form as ``rapid_app.scenes.dynamic.DynamicObstacles.positions``; kernels
of later stages call :func:`obstacle_position` directly.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def obstacle_position(p0: wp.vec3, vel: wp.vec3, amp: float, omega: float, phase: float, d: wp.vec3,
                      t: float) -> wp.vec3:
    return p0 + vel * t + d * (amp * wp.sin(omega * t + phase))


@wp.kernel
def positions_kernel(
    # Model:
    p0: wp.array(dtype=wp.vec3),
    vel: wp.array(dtype=wp.vec3),
    amp: wp.array(dtype=float),
    omega: wp.array(dtype=float),
    phase: wp.array(dtype=float),
    direction: wp.array(dtype=wp.vec3),
    # Data in:
    times_in: wp.array(dtype=float),
    # Out:
    pos_out: wp.array2d(dtype=wp.vec3),
):
    i, k = wp.tid()
    pos_out[i, k] = obstacle_position(p0[k], vel[k], amp[k], omega[k], phase[k], direction[k], times_in[i])


def obstacle_positions(p0, vel, amp, omega, phase, direction, times, *, device: str = "cpu") -> np.ndarray:
    """Centres (T, K, 3) m of K obstacles at T times (s); arrays as in DynamicObstacles."""
    k = np.asarray(amp).shape[0]
    t = np.asarray(times, dtype=np.float32).reshape(-1)
    out = wp.empty((t.shape[0], k), dtype=wp.vec3, device=device)
    if k and t.size:
        v3 = lambda a: wp.array(np.asarray(a, np.float32).reshape(k, 3), dtype=wp.vec3, device=device)  # noqa: E731
        f1 = lambda a: wp.array(np.asarray(a, np.float32).reshape(k), dtype=float, device=device)  # noqa: E731
        wp.launch(positions_kernel, dim=(t.shape[0], k),
                  inputs=[v3(p0), v3(vel), f1(amp), f1(omega), f1(phase), v3(direction),
                          wp.array(t, dtype=float, device=device)], outputs=[out], device=device)
    return out.numpy().reshape(t.shape[0], k, 3)
