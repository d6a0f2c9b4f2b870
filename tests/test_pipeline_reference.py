"""The fleet loop's batched plan helpers against per-drone references: sampling the local
plans into the controller's reference (heading held where the plan is slow, unwrapped)
and the progress search on the global plans (padded to one array)."""

import math

import numpy as np

from rapid_app.pipeline.loop import _plan_reference, _progress
from rapid_kernels import bspline as bs


def _reference_one(ctrl, dt, t, yaw_prev, v_min=0.5):
    p, v, a, j = (x[0] for x in bs.evaluate_reference(ctrl, np.clip(t, 0.0, (len(ctrl) - 3) * dt), dt))
    sp = np.hypot(v[:, 0], v[:, 1])
    yaw = np.where(sp > v_min, np.arctan2(v[:, 1], v[:, 0]), np.nan)
    last = yaw_prev
    for k in range(len(yaw)):
        yaw[k] = last if np.isnan(yaw[k]) else last + math.remainder(yaw[k] - last, 2 * math.pi)
        last = yaw[k]
    rate = np.where(sp > v_min, (v[:, 0] * a[:, 1] - v[:, 1] * a[:, 0]) / np.maximum(sp ** 2, 1e-9), 0.0)
    return p, v, a, j, yaw, rate


def _progress_one(ctrl, dt, pos, t_prev, window=2.0, step=0.02):
    T = (len(ctrl) - 3) * dt
    ts = np.arange(t_prev, min(T, t_prev + window) + 1e-9, step)
    if ts.size == 0:
        return T
    p = bs.evaluate_reference(ctrl, ts, dt)[0][0]
    return float(ts[int(np.argmin(np.linalg.norm(p - pos, axis=1)))])


def test_batched_plan_reference_equals_the_per_drone_loop():
    rng = np.random.default_rng(0)
    C = np.cumsum(rng.normal(0, 0.3, (7, 20, 3)), axis=1)
    C[2] = C[2, :1]                                    # standing still: the heading is held throughout
    C[3, 8:] = C[3, 8:9]                               # stops half way: held from there
    C[4, :, 0] = -np.linspace(0, 9, 20)                # flies along -x: yaw near +-pi, unwrapped
    C[4, :, 1] = 0.01 * np.sin(np.arange(20))
    t = np.linspace(0, 2.5, 60)
    yaw_prev = rng.uniform(-7, 7, 7)
    got = _plan_reference(C, 0.1, t, yaw_prev)
    for b in range(7):
        for x, y in zip(_reference_one(C[b], 0.1, t, yaw_prev[b]), got):
            np.testing.assert_allclose(y[b], x, atol=1e-9)
    assert np.all(np.abs(np.diff(got[4], axis=1)) < np.pi)  # unwrapped


def test_batched_progress_equals_the_per_drone_search():
    rng = np.random.default_rng(1)
    lens = np.array([20, 12, 20, 8, 15, 20])
    C = np.cumsum(rng.normal(0, 0.4, (6, 20, 3)), axis=1)
    pos = C[np.arange(6), lens // 2] + rng.normal(0, 0.3, (6, 3))
    t_prev = np.array([0.0, 0.5, 1.0, 0.9, 0.3, 3.0])  # the last: beyond its plan's end
    got = _progress(C, lens, 0.1, pos, t_prev)
    for b in range(6):
        assert abs(got[b] - _progress_one(C[b, :lens[b]], 0.1, pos[b], t_prev[b])) < 1e-9
