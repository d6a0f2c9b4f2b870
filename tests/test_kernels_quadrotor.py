"""Controller, actuator, wind, odometry and collision kernels against numpy references."""

import numpy as np
import pytest
import warp as wp

from rapid_kernels.actuator import Actuators, actuator_reference
from rapid_kernels.collision import CollisionMonitor, advance
from rapid_kernels.control import GeometricController, controller_reference
from rapid_kernels.odometry import Odometry
from rapid_kernels.shapes import quat_from_axis_angle
from rapid_kernels.wind import Wind, dryden_params_np, eq51_force


def _random_quats(rng, n):
    return quat_from_axis_angle(rng.standard_normal((n, 3)), rng.uniform(-1.0, 1.0, n))


def _body_arrays(pos, quat, vel, omega, device):
    q = np.concatenate([pos, quat], axis=1).astype(np.float32)
    qd = np.concatenate([vel, omega], axis=1).astype(np.float32)
    return wp.array(q, dtype=wp.transform, device=device), wp.array(qd, dtype=wp.spatial_vector, device=device)


def test_controller_matches_reference(device):
    rng = np.random.default_rng(1)
    n = 64
    c = GeometricController(n, device=device)
    kp = rng.uniform(3, 9, (n, 3))
    kv = rng.uniform(2, 5, (n, 3))
    kr = rng.uniform(1, 3, (n, 3))
    m = rng.uniform(1.0, 1.2, n)
    c.set_gains(kp, kv, kr, m)
    ref = [rng.standard_normal((n, 1, 3)) for _ in range(4)]
    yaw, yaw_rate = rng.uniform(-3, 3, (n, 1)), rng.uniform(-1, 1, (n, 1))
    c.set_reference(ref[0], ref[1], ref[2], yaw, jerk=ref[3], yaw_rate=yaw_rate)
    pos, vel = rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
    quat = _random_quats(rng, n)
    c.update(wp.array(pos, dtype=wp.vec3, device=device), wp.array(vel, dtype=wp.vec3, device=device),
             wp.array(quat, dtype=wp.quat, device=device))
    f, w, e = controller_reference(kp, kv, kr, m, pos, vel, quat, ref[0][:, 0], ref[1][:, 0], ref[2][:, 0],
                                   ref[3][:, 0], yaw[:, 0], yaw_rate[:, 0])
    np.testing.assert_allclose(c.thrust.numpy(), f, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(c.rate.numpy(), w, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(c.pos_err.numpy(), e, atol=1e-5)


def test_controller_reads_the_tick_row(device):
    c = GeometricController(2, device=device)
    c.set_gains(np.ones((2, 3)), np.zeros((2, 3)), np.ones((2, 3)), [1.0, 1.0])
    p = np.zeros((2, 3, 3))
    p[:, :, 0] = [0.0, 1.0, 2.0]  # row k: x = k
    z = np.zeros_like(p)
    c.set_reference(p, z, z, np.zeros((2, 3)), offset=[0, 1])
    zeros = wp.zeros(2, dtype=wp.vec3, device=device)
    ident = wp.array(np.tile([0, 0, 0, 1.0], (2, 1)), dtype=wp.quat, device=device)
    for tick, want in ((0, [0.0, 0.0]), (2, [2.0, 1.0]), (9, [2.0, 2.0])):
        c.tick.assign(np.array([tick], np.int32))
        c.update(zeros, zeros, ident)
        np.testing.assert_allclose(c.pos_err.numpy()[:, 0], want)


def test_actuator_matches_reference(device):
    rng = np.random.default_rng(2)
    n = 64
    a = Actuators(n, device=device)
    tau = rng.uniform(0.015, 0.025, n)
    a.tau.assign(tau.astype(np.float32))
    f0, t0 = rng.uniform(5, 30, n), 0.1 * rng.standard_normal((n, 3))
    a.thrust_act.assign(f0.astype(np.float32))
    a.torque_act.assign(t0.astype(np.float32))
    inertia = np.zeros((n, 3, 3))
    inertia[:, [0, 1, 2], [0, 1, 2]] = rng.uniform(0.008, 0.02, (n, 3))
    pos, quat = rng.standard_normal((n, 3)), _random_quats(rng, n)
    vel, omega = rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
    fcmd, rcmd, fw = rng.uniform(0, 45, n), 6 * rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
    bq, bqd = _body_arrays(pos, quat, vel, omega, device)
    body_f = wp.zeros(n, dtype=wp.spatial_vector, device=device)
    a.step(wp.array(inertia.astype(np.float32), dtype=wp.mat33, device=device), bq, bqd,
           wp.array(fcmd.astype(np.float32), device=device), wp.array(rcmd, dtype=wp.vec3, device=device),
           wp.array(fw, dtype=wp.vec3, device=device), body_f, 0.002)
    force, torque, f1, t1 = actuator_reference(inertia, tau, 5.0, 35.0, 4.0, 40.0, (1.0, 1.0, 0.3), 0.002, quat, omega,
                                               fcmd, rcmd, fw, f0, t0)
    bf = body_f.numpy()
    np.testing.assert_allclose(bf[:, :3], force, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(bf[:, 3:], torque, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(a.thrust_act.numpy(), f1, rtol=1e-5)
    np.testing.assert_allclose(a.torque_act.numpy(), t1, rtol=1e-4, atol=1e-6)
    assert np.abs(a.rate_clipped.numpy()).max() <= 4.0


def test_constant_wind_is_eq51(device):
    rng = np.random.default_rng(3)
    n = 16
    w = Wind(n, device=device)
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    speed = rng.uniform(0, 5, n)
    w.set_episode(speed[:, None] * d, turbulence=False)
    bq, bqd = _body_arrays(np.zeros((n, 3)), np.tile([0, 0, 0, 1.0], (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)), device)
    w.step(bq, bqd, 0.002, wp.zeros(1, dtype=wp.int32, device=device))
    np.testing.assert_allclose(w.force.numpy(), eq51_force(speed, d), rtol=1e-5, atol=1e-7)
    assert abs(1.225 * 0.5 * 0.04 * 25 - 0.6125) < 1e-12  # 5 m/s -> 0.61 N


def test_dryden_variance_and_correlation(device):
    # Many independent drones hovering at 2 m in a 5 m/s wind: after k steps from u = 0 the
    # variance is sigma^2 (1 - phi^(2k)) and the lag-m covariance phi^m of that.
    n, dt, k, lag = 4000, 0.01, 150, 40
    w = Wind(n, seed=7, device=device)
    w.set_episode(np.tile([5.0, 0.0, 0.0], (n, 1)))
    bq, bqd = _body_arrays(np.tile([0, 0, 2.0], (n, 1)), np.tile([0, 0, 0, 1.0], (n, 1)), np.zeros((n, 3)),
                           np.zeros((n, 3)), device)
    step = wp.zeros(1, dtype=wp.int32, device=device)
    hist = []
    for _ in range(k + lag):
        w.step(bq, bqd, dt, step)
        advance(step, device)
        hist.append(w.turb.numpy().copy())
    ratio, lu, lw = dryden_params_np(2.0)
    sw = 0.5
    for ax, (sig, length) in enumerate(((sw * ratio, lu), (sw * ratio, lu), (sw, lw))):
        phi = np.exp(-5.0 * dt / length)
        u0, u1 = hist[k - 1][:, ax], hist[k - 1 + lag][:, ax]
        var = sig**2 * (1 - phi ** (2 * k))
        assert abs(u0.var() / var - 1) < 0.08, (ax, u0.var(), var)
        cov = np.mean(u0 * u1)
        assert abs(cov / (phi**lag * var) - 1) < 0.12, (ax, cov, phi**lag * var)


def test_odometry_truth_drift_and_noise(device):
    rng = np.random.default_rng(4)
    n, dt, ticks = 2000, 0.02, 50
    od = Odometry(n, sigma_p=0.01, sigma_v=0.02, sigma_att=0.005, sigma_b=0.0, device=device)
    b = rng.standard_normal((n, 3))
    b *= (0.08 / 60) / np.linalg.norm(b, axis=1, keepdims=True)
    od.set_episode(b)
    pos, quat = rng.standard_normal((n, 3)), _random_quats(rng, n)
    vel, omega = rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
    bq, bqd = _body_arrays(pos, quat, vel, omega, device)
    tick = wp.zeros(1, dtype=wp.int32, device=device)
    for _ in range(ticks):
        od.update(bq, bqd, dt, tick)
        advance(tick, device)
    np.testing.assert_allclose(od.pos.numpy(), pos, atol=1e-6)
    np.testing.assert_allclose(od.vel.numpy(), vel, atol=1e-6)
    from rapid_kernels.shapes import quat_to_matrix
    wb = np.einsum("nji,nj->ni", quat_to_matrix(quat), omega)
    np.testing.assert_allclose(od.omega.numpy(), wb, atol=1e-5)
    np.testing.assert_allclose(od.drift.numpy(), b * dt * ticks, rtol=1e-4, atol=1e-9)
    dp = od.est_pos.numpy() - pos - od.drift.numpy()
    assert abs(dp.std() / 0.01 - 1) < 0.05
    assert abs((od.est_vel.numpy() - vel).std() / 0.02 - 1) < 0.05


def test_collision_records_first_step_per_drone(device):
    from rapid_kernels.esdf import ExactEsdf

    occ = np.zeros((2, 20, 8, 8), np.uint8)
    occ[1, 15:, :, :] = 1  # map 1: a wall from x = 1.5 m (res 0.1)
    esdf = ExactEsdf((20, 8, 8), 0.1, batch=2, device=device).compute(occ)
    mon = CollisionMonitor(3, esdf, (20, 8, 8), 0.1, np.zeros((2, 3)), map_index=[0, 1, 0], device=device)
    step = wp.zeros(1, dtype=wp.int32, device=device)
    xs = np.linspace(0.4, 1.4, 11)
    for s, x in enumerate(xs):
        p = np.tile([x, 0.4, 0.4], (3, 1))
        bq, _ = _body_arrays(p, np.tile([0, 0, 0, 1.0], (3, 1)), np.zeros((3, 3)), np.zeros((3, 3)), device)
        mon.update(bq, step)
        advance(step, device)
    hit = mon.hit_step.numpy()
    ref = esdf.numpy().reshape(2, 20, 8, 8)[1]
    assert hit[0] == -1 and hit[2] == -1
    # ESDF of map 1 along x at the voxel centres we pass: first step below 0.3 m.
    d = np.interp(xs, (np.arange(20) + 0.5) * 0.1, ref[:, 4, 4])
    assert hit[1] == int(np.argmax(d < 0.3)), (hit, d)
    assert mon.min_dist.numpy()[1] == pytest.approx(d.min(), abs=1e-5)
