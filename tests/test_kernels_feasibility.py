"""Feasibility gate: the Warp kernel against the numpy reference on random candidates
(B-splines and waypoint sets, with an ESDF), the flatness body rate against numerical
differentiation of the attitude, and hand-made violations of each kind."""

import dataclasses

import numpy as np
import pytest

from rapid_kernels import bspline as bs
from rapid_kernels import feasibility as fe


def _sphere_esdf(rng, shape=(40, 40, 20), res=0.25):
    origin = np.array([-5.0, -5.0, -2.5])
    c = origin + (np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1) + 0.5) * res
    centres = rng.uniform([-3, -3, -1], [3, 3, 1], (6, 3))
    radii = rng.uniform(0.3, 1.0, 6)
    d = np.min(np.linalg.norm(c[..., None, :] - centres, axis=-1) - radii, axis=-1)
    return fe.EsdfGrids(d.astype(np.float32)[None], origin[None], res)


def _scaled(lim, f):
    """Limits tightened (f < 1) or loosened (f > 1) by the factor f in every check."""
    return dataclasses.replace(lim, v_max=lim.v_max * f, a_max=lim.a_max * f, j_max=lim.j_max * f,
                               f_max=lim.f_max * f, f_min=lim.f_min / f, omega_max=lim.omega_max * f,
                               d_min=lim.d_min / f)


def _compare(got, ref_fn, lim):
    """Kernel codes equal the reference wherever the reference is not within 1e-4 of a
    limit (float32 kernel vs float64 reference); elsewhere it equals one of the two."""
    lo_c, lo_t = ref_fn(_scaled(lim, 1 - 1e-4))
    hi_c, hi_t = ref_fn(_scaled(lim, 1 + 1e-4))
    sure = (lo_c == hi_c) & ((lo_t == hi_t) | (np.isnan(lo_t) & np.isnan(hi_t)))
    assert sure.mean() > 0.8
    np.testing.assert_array_equal(got.code[sure], lo_c[sure])
    np.testing.assert_allclose(got.time[sure], lo_t[sure], atol=1e-5)
    assert np.all((got.code == lo_c) | (got.code == hi_c))
    return lo_c


def test_bspline_gate_matches_reference(device):
    rng = np.random.default_rng(0)
    B, n_max = 300, 30
    # straight-ish random walks: speeds 0.2-9 m/s, wiggles from smooth to jerky
    ctrl = rng.uniform(-3, 3, (B, 1, 3)) * [1, 1, 0.3] + np.cumsum(
        rng.normal(0, 1, (B, 1, 3)) * rng.uniform(0.02, 0.6, (B, 1, 1))
        + rng.normal(0, 1, (B, n_max, 3)) * rng.uniform(0.0003, 0.006, (B, 1, 1)), axis=1)
    n = rng.integers(4, n_max + 1, B)
    grids = _sphere_esdf(rng)
    lim = fe.Limits()
    got = fe.FeasibilityGate(lim, device=device).check_bspline(ctrl, 0.1, n, esdf=grids)
    codes = _compare(got, lambda L: fe.check_bspline_reference(ctrl, 0.1, n, limits=L, esdf=grids), lim)
    # the random set exercises several kinds of violation and some feasible candidates
    assert len(set(codes.tolist())) >= 4, np.bincount(codes)
    # stats agree with the reference's dense evaluation
    k = np.arange((n[0] - 3) * 10 + 1)
    p, v, a, j = (x[0] for x in bs.evaluate_reference(ctrl[:1, :n[0]], k * 0.01, 0.1))
    assert got.stats[0, 0] == pytest.approx(np.linalg.norm(v, axis=1).max(), rel=1e-4)
    assert got.stats[0, 2] == pytest.approx(np.linalg.norm(j, axis=1).max(), rel=1e-3)


def test_waypoint_gate_matches_reference(device):
    rng = np.random.default_rng(1)
    B, n_max = 300, 20
    step = rng.normal(0, 1, (B, 1, 3)) * rng.uniform(0.05, 0.5, (B, 1, 1))
    pts = rng.uniform(-3, 3, (B, 1, 3)) * [1, 1, 0.3] + np.cumsum(step + rng.normal(0, 0.01, (B, n_max, 3)), axis=1)
    n = rng.integers(2, n_max + 1, B)
    grids = _sphere_esdf(rng)
    lim = fe.Limits()
    got = fe.FeasibilityGate(lim, device=device).check_waypoints(pts, 0.1, n, esdf=grids)
    codes = _compare(got, lambda L: fe.check_waypoints_reference(pts, 0.1, n, limits=L, esdf=grids), lim)
    assert len(set(codes.tolist())) >= 4, np.bincount(codes)


def _attitude(v, a, g=9.81, vmin=0.5):
    """Rotation matrices (M, 3, 3) of the flat outputs with the gate's yaw policy."""
    f = a + [0, 0, g]
    zb = f / np.linalg.norm(f, axis=-1, keepdims=True)
    psi = np.arctan2(v[:, 1], v[:, 0])
    yc = np.stack([-np.sin(psi), np.cos(psi), 0 * psi], -1)
    xb = np.cross(yc, zb)
    xb /= np.linalg.norm(xb, axis=-1, keepdims=True)
    return np.stack([xb, np.cross(zb, xb), zb], -1)


def test_flatness_body_rate_matches_numerical_attitude_derivative():
    rng = np.random.default_rng(2)
    q = np.cumsum(rng.normal(0.3, 0.05, (12, 3)) * [1, 0.6, 0.2], axis=0)
    t = np.linspace(0.05, 0.85, 60)
    h = 1e-6
    _, v, a, j = (x[0] for x in bs.evaluate_reference(q, t, 0.1))
    assert (np.linalg.norm(v[:, :2], axis=1) > 0.5).all()
    R = [_attitude(*(x[0] for x in bs.evaluate_reference(q, t + s, 0.1)[1:3])) for s in (-h, h)]
    Rdot = (R[1] - R[0]) / (2 * h)
    W = np.einsum("mji,mjk->mik", _attitude(v, a), Rdot)   # R^T dR/dt = [omega]_x (body)
    omega = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1)
    np.testing.assert_allclose(fe.body_rate_reference(v, a, j), np.linalg.norm(omega, axis=1), rtol=1e-4, atol=1e-6)


def _line(v0, a, T=1.0, dt=0.1):
    """Control points of p(t) = v0 t + a t^2 / 2 (exactly representable)."""
    t = np.arange(int(round(T / dt)) + 1) * dt
    P = v0 * t[:, None] + 0.5 * a * t[:, None] ** 2
    return bs.fit(P, dt, start_vel=v0, start_acc=a, end_vel=v0 + a * T, end_acc=a)


@pytest.mark.parametrize("name,v0,a,want", [
    ("hover", [0, 0, 0], [0, 0, 0], fe.OK),
    ("cruise", [7.5, 0, 0], [0, 0, 0], fe.OK),
    ("too fast", [8.5, 0, 0], [0, 0, 0], fe.VELOCITY),
    ("hard brake", [6, 0, 0], [-10.5, 0, 0], fe.ACCELERATION),
    ("sinking fast", [0, 0, 0], [0, 0, -6.0], fe.THRUST_LOW),
])
def test_hand_made_violations(device, name, v0, a, want):
    q = _line(np.array(v0, float), np.array(a, float), T=0.5 if name == "hard brake" else 1.0)
    r = fe.FeasibilityGate(device=device).check_bspline(q[None], 0.1)
    assert r.code[0] == want, (name, r.names(), r.stats)


def test_jerk_thrust_and_body_rate_violations(device):
    gate = fe.FeasibilityGate(device=device)
    dt = 0.1
    # a jerk of 40 m/s^3 on one span (third difference 0.04 m), then constant acceleration
    q = np.zeros((8, 3))
    q[:, 0] = [0, 0, 0, 0, 0.04, 0.04 * 4, 0.04 * 9, 0.04 * 16]
    r = gate.check_bspline(q[None], dt)
    assert r.code[0] == fe.JERK and 0.0 <= r.time[0] <= 0.2
    # thrust: 1.1 kg at a 25 m/s^2 climb needs 38 N (limits a_max raised to isolate it)
    strong = fe.FeasibilityGate(dataclasses.replace(fe.Limits(), a_max=50.0), device=device)
    r = strong.check_bspline(_line(np.zeros(3), np.array([0, 0, 25.0]), T=0.3)[None], dt)
    assert r.code[0] == fe.THRUST_HIGH
    # body rate: a tight level turn at 1 m/s, yaw rate 5 rad/s (a = 5 m/s^2, jerk 25 m/s^3)
    t = np.arange(11) * dt
    w = 5.0
    P = np.stack([np.sin(w * t) / w, (1 - np.cos(w * t)) / w, 0 * t], -1)
    r = gate.check_waypoints(P[None], dt)
    assert r.code[0] == fe.BODY_RATE, r.names()


def test_clearance_is_checked_between_waypoints(device):
    rng = np.random.default_rng(3)
    grids = _sphere_esdf(rng)
    # A straight flight through the whole grid at 4 m/s: it meets a sphere somewhere, and
    # the reference gives the time at which the distance first falls below d_min.
    t = np.arange(26) * 0.1
    P = np.stack([-4 + 4 * t, 0 * t, 0 * t], -1)
    gate = fe.FeasibilityGate(device=device, clearance_substeps=8)
    r = gate.check_waypoints(P[None], 0.1, esdf=grids)
    code, tt = fe.check_waypoints_reference(P[None], 0.1, esdf=grids, clearance_substeps=8)
    assert r.code[0] == code[0]
    if code[0] == fe.CLEARANCE:
        assert r.time[0] == pytest.approx(tt[0], abs=1e-6)
    # outside the map is a violation (outside = -1 m)
    far = P + [0, 100, 0]
    assert gate.check_waypoints(far[None], 0.1, esdf=grids).code[0] == fe.CLEARANCE


def test_bad_inputs_raise_clear_errors():
    gate = fe.FeasibilityGate()
    with pytest.raises(ValueError, match="n_ctrl"):
        gate.check_bspline(np.zeros((2, 5, 3)), 0.1, [3, 5])
    with pytest.raises(ValueError, match="waypoints"):
        gate.check_waypoints(np.zeros((2, 5)), 0.1)
