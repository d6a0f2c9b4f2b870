"""Uniform cubic B-splines (spec 2.1.3, eq. 9): evaluation, batched, and fitting.

Convention. A spline has control points ``q_0 .. q_M`` (``n = M + 1 >= 4`` of them, world
frame ENU, metres) and knot span ``dt`` (s, Table 2: 0.1). It is defined on
``t in [0, (n - 3) dt]``; segment ``s = floor(t / dt)`` (clamped to ``[0, n - 4]``) uses
``q_s .. q_{s+3}`` with local parameter ``u = t / dt - s in [0, 1]``:

    p(t) = [1 u u^2 u^3] M_B [q_s q_{s+1} q_{s+2} q_{s+3}]^T,
    M_B = 1/6 [[1, 4, 1, 0], [-3, 0, 3, 0], [3, -6, 3, 0], [-1, 3, -3, 1]].

Velocity, acceleration and jerk are the u-derivatives divided by dt, dt^2, dt^3. At the
knots ``t_k = k dt`` this gives ``p = (q_k + 4 q_{k+1} + q_{k+2}) / 6``,
``v = (q_{k+2} - q_k) / (2 dt)``, ``a = (q_k - 2 q_{k+1} + q_{k+2}) / dt^2``. Jerk is
constant on each span: ``(q_{s+3} - 3 q_{s+2} + 3 q_{s+1} - q_s) / dt^3``.

Batches are padded: control points (B, n_max, 3) with the count of each spline in
``n_ctrl`` (B,); times outside a spline's domain are clamped to it.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

M_B = np.array([[1.0, 4.0, 1.0, 0.0], [-3.0, 0.0, 3.0, 0.0], [3.0, -6.0, 3.0, 0.0], [-1.0, 3.0, -3.0, 1.0]]) / 6.0


def basis(u, order: int = 0) -> np.ndarray:
    """Weights (..., 4) of the 4 control points of a span at local parameter u (...),
    for the ``order``-th u-derivative (0 position .. 3 jerk; divide by dt**order)."""
    u = np.asarray(u, dtype=np.float64)
    one, z = np.ones_like(u), np.zeros_like(u)
    if order == 0:
        pw = np.stack([one, u, u * u, u * u * u], -1)
    elif order == 1:
        pw = np.stack([z, one, 2 * u, 3 * u * u], -1)
    elif order == 2:
        pw = np.stack([z, z, 2 * one, 6 * u], -1)
    elif order == 3:
        pw = np.stack([z, z, z, 6 * one], -1)
    else:
        raise ValueError(f"basis: order must be 0..3, got {order}")
    return pw @ M_B


def duration(n_ctrl, dt: float):
    """Domain length (s) of splines with ``n_ctrl`` control points."""
    return (np.asarray(n_ctrl) - 3) * dt


def span_of(t, n_ctrl, dt: float):
    """(segment index, local u) of times t for splines with n_ctrl control points; t is
    clamped to the domain."""
    n_ctrl = np.asarray(n_ctrl)
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, (n_ctrl - 3) * dt)
    s = np.clip(np.floor(t / dt).astype(np.int64), 0, n_ctrl - 4)
    return s, t / dt - s


def evaluate_reference(ctrl, times, dt: float, n_ctrl=None):
    """Numpy reference: (pos, vel, acc, jerk), each (B, T, 3) float64.

    ctrl (B, n_max, 3) or (n, 3) m; times (B, T) or (T,) s; n_ctrl (B,) (default n_max).
    """
    c = np.asarray(ctrl, dtype=np.float64)
    if c.ndim == 2:
        c = c[None]
    B, n_max, _ = c.shape
    n_ctrl = np.full(B, n_max) if n_ctrl is None else np.asarray(n_ctrl).reshape(B)
    t = np.broadcast_to(np.asarray(times, dtype=np.float64), (B,) + np.shape(times)[-1:])
    s, u = span_of(t, n_ctrl[:, None], dt)
    idx = s[..., None] + np.arange(4)  # (B, T, 4)
    pts = np.take_along_axis(c[:, :, None, :], idx.reshape(B, -1, 1, 1).repeat(3, -1), axis=1)
    pts = pts.reshape(B, t.shape[1], 4, 3)
    out = []
    for order in range(4):
        w = basis(u, order) / dt ** order
        out.append(np.einsum("btk,btkd->btd", w, pts))
    return tuple(out)


@wp.func
def eval_span(q0: wp.vec3, q1: wp.vec3, q2: wp.vec3, q3: wp.vec3, u: float, dt: float):
    """(p, v, a, j) of one span at local parameter u (see the module docstring)."""
    u2 = u * u
    u3 = u2 * u
    p = (q0 * (1.0 - 3.0 * u + 3.0 * u2 - u3) + q1 * (4.0 - 6.0 * u2 + 3.0 * u3)
         + q2 * (1.0 + 3.0 * u + 3.0 * u2 - 3.0 * u3) + q3 * u3) / 6.0
    v = (q0 * (-3.0 + 6.0 * u - 3.0 * u2) + q1 * (-12.0 * u + 9.0 * u2)
         + q2 * (3.0 + 6.0 * u - 9.0 * u2) + q3 * (3.0 * u2)) / (6.0 * dt)
    a = (q0 * (1.0 - u) + q1 * (3.0 * u - 2.0) + q2 * (1.0 - 3.0 * u) + q3 * u) / (dt * dt)
    j = (q3 - q2 * 3.0 + q1 * 3.0 - q0) / (dt * dt * dt)
    return p, v, a, j


@wp.func
def eval_at(ctrl: wp.array2d(dtype=wp.vec3), b: int, n: int, t: float, dt: float):
    """(p, v, a, j) of spline b (n control points) at time t (clamped to its domain)."""
    tc = wp.clamp(t, 0.0, float(n - 3) * dt)
    s = wp.clamp(int(wp.floor(tc / dt)), 0, n - 4)
    u = tc / dt - float(s)
    return eval_span(ctrl[b, s], ctrl[b, s + 1], ctrl[b, s + 2], ctrl[b, s + 3], u, dt)


@wp.kernel
def _eval_kernel(
    # Model:
    ctrl: wp.array2d(dtype=wp.vec3),
    n_ctrl: wp.array(dtype=wp.int32),
    dt: float,
    # Data in:
    times_in: wp.array2d(dtype=float),
    # Out:
    pos_out: wp.array2d(dtype=wp.vec3),
    vel_out: wp.array2d(dtype=wp.vec3),
    acc_out: wp.array2d(dtype=wp.vec3),
    jerk_out: wp.array2d(dtype=wp.vec3),
):
    b, k = wp.tid()
    p, v, a, j = eval_at(ctrl, b, n_ctrl[b], times_in[b, k], dt)
    pos_out[b, k] = p
    vel_out[b, k] = v
    acc_out[b, k] = a
    jerk_out[b, k] = j


def _padded(ctrl, n_ctrl):
    c = np.asarray(ctrl, dtype=np.float32)
    if c.ndim == 2:
        c = c[None]
    if c.ndim != 3 or c.shape[2] != 3:
        raise ValueError(f"B-spline control points must be (B, n, 3) or (n, 3), got {np.shape(ctrl)}")
    B, n_max, _ = c.shape
    n = np.full(B, n_max, np.int32) if n_ctrl is None else np.asarray(n_ctrl, np.int32).reshape(-1)
    if n.shape[0] != B:
        raise ValueError(f"n_ctrl has {n.shape[0]} entries for {B} splines")
    if B and (n.min() < 4 or n.max() > n_max):
        raise ValueError(f"n_ctrl must lie in [4, {n_max}] (a cubic spline needs 4 control points)")
    return np.ascontiguousarray(c), n


def evaluate(ctrl, times, dt: float, n_ctrl=None, *, device: str = "cpu"):
    """Warp evaluation: (pos, vel, acc, jerk) numpy (B, T, 3) float32, as evaluate_reference."""
    c, n = _padded(ctrl, n_ctrl)
    B = c.shape[0]
    t = np.ascontiguousarray(np.broadcast_to(np.asarray(times, np.float32), (B,) + np.shape(times)[-1:]))
    T = t.shape[1]
    outs = [wp.empty((B, T), dtype=wp.vec3, device=device) for _ in range(4)]
    wp.launch(_eval_kernel, dim=(B, T),
              inputs=[wp.array(c, dtype=wp.vec3, device=device), wp.array(n, dtype=wp.int32, device=device),
                      float(dt), wp.array(t, dtype=float, device=device)],
              outputs=outs, device=device)
    # .numpy() aliases device memory on the CPU: copy so the caller owns the result.
    return tuple(o.numpy().copy() for o in outs)


def fit(points, dt: float, *, start_vel=None, start_acc=None, end_vel=None, end_acc=None,
        end_weight: float = 100.0) -> np.ndarray:
    """Control points (K + 3, 3) of the spline through ``points`` (K + 1, 3) sampled at
    t_k = k dt, in the least-squares sense, with end conditions.

    Rows: the K + 1 knot positions (weight 1), and the given start/end velocity (m/s) and
    acceleration (m/s^2) (weight ``end_weight``). The first and last positions are also
    weighted ``end_weight`` so the spline starts and ends where the path does. Without end
    conditions the system is underdetermined by two; a small second-difference
    regulariser picks the smoothest solution then.
    """
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] < 2:
        raise ValueError(f"fit: points must be (K + 1 >= 2, 3), got {P.shape}")
    K = P.shape[0] - 1
    n = K + 3
    # Every row has three consecutive non-zeros (first column, coefficients, value, weight).
    first, coefs, rhs, wts = [], [], [], []

    def add(coef, i0, value, w):
        first.append(i0)
        coefs.append(coef)
        rhs.append(np.broadcast_to(np.asarray(value, dtype=np.float64), (len(i0), 3)))
        wts.append(np.broadcast_to(np.asarray(w, dtype=np.float64), len(i0)))

    k = np.arange(K + 1)
    add(np.tile(np.array([1.0, 4.0, 1.0]) / 6.0, (K + 1, 1)), k, P, np.where((k == 0) | (k == K), end_weight, 1.0))
    for kk, vel, acc in ((0, start_vel, start_acc), (K, end_vel, end_acc)):
        if vel is not None:
            add(np.array([[-1.0, 0.0, 1.0]]) / (2 * dt), np.array([kk]), np.reshape(vel, (1, 3)), end_weight)
        if acc is not None:
            add(np.array([[1.0, -2.0, 1.0]]) / dt ** 2, np.array([kk]), np.reshape(acc, (1, 3)), end_weight)
    # Tiny smoothness prior (second differences, in position units) so the system is
    # always full rank; it is 1e-6 of the data rows and does not move a well-posed fit.
    add(np.tile(np.array([1.0, -2.0, 1.0]), (n - 2, 1)), np.arange(n - 2), np.zeros(3), 1e-3)
    i0 = np.concatenate(first)
    w = np.concatenate(wts)
    C = np.concatenate(coefs) * w[:, None]
    y = np.concatenate(rhs) * w[:, None]
    if all(x is not None for x in (start_vel, start_acc, end_vel, end_acc)):
        # With both ends' velocity and acceleration (every caller's case) the system is well
        # conditioned and its normal equations are banded (bandwidth 2: rows touch three
        # consecutive control points): a banded Cholesky is O(n), where the dense lstsq of
        # the (2n, n) system took ~40 ms at n = 300 (same solution to 2e-7 m, dt 0.01-1 s).
        # Without them, squaring the condition number would cost accuracy: dense lstsq.
        from scipy.linalg import LinAlgError, cho_solve_banded, cholesky_banded

        band = np.zeros((3, n))  # lower form: band[k, j] = N[j + k, j]
        b = np.zeros((n, 3))
        for a in range(3):
            np.add.at(b, i0 + a, C[:, a:a + 1] * y)
            for c in range(a, 3):
                np.add.at(band[c - a], i0 + a, C[:, a] * C[:, c])
        try:
            return cho_solve_banded((cholesky_banded(band, lower=True), True), b)
        except LinAlgError:
            pass
    A = np.zeros((len(i0), n))
    for a in range(3):
        A[np.arange(len(i0)), i0 + a] = C[:, a]
    q, *_ = np.linalg.lstsq(A, y, rcond=None)
    return q
