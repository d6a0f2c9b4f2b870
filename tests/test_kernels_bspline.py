"""Uniform cubic B-spline: Warp evaluation against the numpy reference, derivatives against
finite differences, knot formulas, and the least-squares fit."""

import numpy as np
import pytest

from rapid_kernels import bspline as bs


def _random(rng, B=40, n_max=24):
    ctrl = np.cumsum(rng.normal(0.0, 0.1, (B, n_max, 3)), axis=1)
    n = rng.integers(4, n_max + 1, B)
    return ctrl, n


def test_kernel_matches_reference(device):
    rng = np.random.default_rng(0)
    ctrl, n = _random(rng)
    t = rng.uniform(-0.2, 2.5, (len(n), 50))  # outside the domain: clamped
    ref = bs.evaluate_reference(ctrl, t, 0.1, n)
    got = bs.evaluate(ctrl, t, 0.1, n, device=device)
    for order, (r, g) in enumerate(zip(ref, got)):
        scale = 10.0 ** order  # units of m/s^order at dt = 0.1: float32 rounding grows with it
        np.testing.assert_allclose(g, r, atol=2e-5 * scale * max(1.0, np.abs(r).max() / scale))


def test_derivatives_match_finite_differences_and_knot_formulas():
    rng = np.random.default_rng(1)
    q = np.cumsum(rng.normal(0.0, 0.1, (12, 3)), axis=0)
    dt, h = 0.1, 1e-5
    t = rng.uniform(0.01, 0.89, 40)
    p, v, a, j = (x[0] for x in bs.evaluate_reference(q, t, dt))
    pp, vp, ap, _ = (x[0] for x in bs.evaluate_reference(q, t + h, dt))
    pm, vm, am, _ = (x[0] for x in bs.evaluate_reference(q, t - h, dt))
    np.testing.assert_allclose((pp - pm) / (2 * h), v, atol=1e-5)
    np.testing.assert_allclose((vp - vm) / (2 * h), a, atol=1e-3)
    # jerk is constant on a span: compare away from knots
    far = np.abs(t / dt - np.round(t / dt)) > 0.01
    np.testing.assert_allclose(((ap - am) / (2 * h))[far], j[far], atol=1e-2)
    k = np.arange(10)
    pk, vk, ak, _ = (x[0] for x in bs.evaluate_reference(q, k * dt, dt))
    np.testing.assert_allclose(pk, (q[k] + 4 * q[k + 1] + q[k + 2]) / 6, atol=1e-12)
    np.testing.assert_allclose(vk, (q[k + 2] - q[k]) / (2 * dt), atol=1e-10)
    np.testing.assert_allclose(ak, (q[k] - 2 * q[k + 1] + q[k + 2]) / dt ** 2, atol=1e-8)


def test_fit_reproduces_a_cubic_with_its_end_conditions():
    rng = np.random.default_rng(2)
    c = rng.normal(size=(4, 3))
    dt = 0.1
    t = np.arange(31) * dt

    def poly(t, order):
        # d^order/dt^order of sum_k c_k t^k
        fall = {0: [1, 1, 1, 1], 1: [0, 1, 2, 3], 2: [0, 0, 2, 6]}[order]
        return sum(fall[k] * t[:, None] ** max(k - order, 0) * c[k] for k in range(4))

    P, V, A = poly(t, 0), poly(t, 1), poly(t, 2)
    q = bs.fit(P, dt, start_vel=V[0], start_acc=A[0], end_vel=V[-1], end_acc=A[-1])
    assert q.shape == (33, 3)  # K + 3 for K + 1 samples
    p, v, a, _ = (x[0] for x in bs.evaluate_reference(q, t, dt))
    np.testing.assert_allclose(p, P, atol=1e-4)
    np.testing.assert_allclose(v[[0, -1]], V[[0, -1]], atol=1e-3)
    np.testing.assert_allclose(a[[0, -1]], A[[0, -1]], atol=1e-2)


@pytest.mark.parametrize("dt", [0.01, 0.1, 1.0])
def test_fit_equals_dense_least_squares(dt):
    """bs.fit (banded Cholesky with all end conditions, dense lstsq otherwise) gives the
    dense least-squares control points of the same weighted system."""
    rng = np.random.default_rng(3)
    for K in (1, 2, 7, 120):
        P = np.cumsum(rng.normal(0, 1.0, (K + 1, 3)), axis=0)
        for kw in ({}, {"end_acc": np.ones(3)},
                   {"start_vel": rng.normal(size=3), "start_acc": rng.normal(size=3), "end_vel": np.zeros(3),
                    "end_acc": np.zeros(3)}):
            n = K + 3
            rows, rhs, wts = [], [], []

            def add(coef, idx, value, w):
                r = np.zeros(n)
                r[idx] = coef
                rows.append(r)
                rhs.append(np.asarray(value, float))
                wts.append(w)

            for k in range(K + 1):
                add(np.array([1, 4, 1]) / 6.0, [k, k + 1, k + 2], P[k], 100.0 if k in (0, K) else 1.0)
            for kk, vel, acc in ((0, kw.get("start_vel"), kw.get("start_acc")), (K, kw.get("end_vel"), kw.get("end_acc"))):
                if vel is not None:
                    add(np.array([-1.0, 0, 1]) / (2 * dt), [kk, kk + 1, kk + 2], vel, 100.0)
                if acc is not None:
                    add(np.array([1.0, -2, 1]) / dt ** 2, [kk, kk + 1, kk + 2], acc, 100.0)
            for i in range(n - 2):
                add(np.array([1.0, -2, 1]), [i, i + 1, i + 2], np.zeros(3), 1e-3)
            A = np.array(rows) * np.array(wts)[:, None]
            want = np.linalg.lstsq(A, np.array(rhs) * np.array(wts)[:, None], rcond=None)[0]
            np.testing.assert_allclose(bs.fit(P, dt, **kw), want, rtol=0, atol=1e-6 * max(1.0, np.abs(want).max()))
