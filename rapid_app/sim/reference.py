"""Reference trajectories for the controller: a callable ``ref(t) -> Reference`` sampled at
control ticks into the fleet's table (the planner's B-spline plugs in the same way).

Units: m, s, rad; world ENU (z up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class Reference:
    """Reference at times t (T,): p, v, a, j (T, 3) in m, m/s, m/s^2, m/s^3; yaw, yaw_rate (T,)."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray


class FigureEight:
    """Lemniscate of Gerono in a horizontal plane: p = c + (A sin wt, (B/2) sin 2wt, 0),
    with w chosen so the mean speed over a lap is ``speed`` m/s. Yaw follows the velocity
    (the camera looks along the path), yaw rate its exact derivative."""

    def __init__(self, speed: float = 7.0, *, a: float = 10.0, b: float = 10.0, center=(0.0, 0.0, 2.0)):
        self.A, self.B = float(a), float(b)
        self.c = np.asarray(center, np.float64)
        # Arc length of one lap for w = 1 (period 2 pi), by dense quadrature.
        s = np.linspace(0.0, 2.0 * math.pi, 20001)
        sp = np.hypot(self.A * np.cos(s), self.B * np.cos(2 * s))
        lap = float(np.trapezoid(sp, s)) if hasattr(np, "trapezoid") else float(np.trapz(sp, s))
        self.w = float(speed) * 2.0 * math.pi / lap
        self.period = 2.0 * math.pi / self.w
        self.lap_length = lap

    def __call__(self, t) -> Reference:
        t = np.atleast_1d(np.asarray(t, np.float64))
        w, A, B = self.w, self.A, self.B
        z = np.zeros_like(t)
        p = np.stack([A * np.sin(w * t), 0.5 * B * np.sin(2 * w * t), z], -1) + self.c
        v = np.stack([A * w * np.cos(w * t), B * w * np.cos(2 * w * t), z], -1)
        a = np.stack([-A * w**2 * np.sin(w * t), -2 * B * w**2 * np.sin(2 * w * t), z], -1)
        j = np.stack([-A * w**3 * np.cos(w * t), -4 * B * w**3 * np.cos(2 * w * t), z], -1)
        yaw = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
        yaw_rate = (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.maximum(v[:, 0] ** 2 + v[:, 1] ** 2, 1e-9)
        return Reference(p, v, a, j, yaw, yaw_rate)


def hold(p, yaw: float = 0.0):
    """Constant reference at p (3,) m and yaw rad."""
    p = np.asarray(p, np.float64)

    def ref(t) -> Reference:
        t = np.atleast_1d(np.asarray(t, np.float64))
        z = np.zeros((t.shape[0], 3))
        return Reference(np.tile(p, (t.shape[0], 1)), z, z, z, np.full(t.shape[0], float(yaw)), np.zeros(t.shape[0]))

    return ref


def load_reference(fleet, refs, ticks: int, *, t0: float = 0.0):
    """Sample ``refs`` (one callable for all drones, or one per drone) at the fleet's control
    ticks t0 + k / controller_hz, k = 0..ticks-1, and upload them (fleet.set_reference)."""
    t = t0 + np.arange(int(ticks)) * fleet.dt_ctrl
    if callable(refs):
        refs = [refs] * fleet.n
    rs = [r(t) for r in refs]
    st = lambda name: np.stack([getattr(r, name) for r in rs])  # noqa: E731
    fleet.set_reference(st("p"), st("v"), st("a"), st("yaw"), jerk=st("j"), yaw_rate=st("yaw_rate"))
    return rs
