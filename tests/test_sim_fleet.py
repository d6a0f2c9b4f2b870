"""The Newton quadrotor fleet: hover, free flight, actuator limits, motor lag, tracking,
collision reporting, graph capture, per-episode randomisation."""

import numpy as np
import pytest

from rapid_app.config import Config, ConfigError
from rapid_app.sim.episode import KP_NOM, nominal_episode, sample_episode
from rapid_app.sim.fleet import QuadrotorFleet

G = 9.81


def _fleet(n, device, **cfg_data):
    cfg = Config()
    for k, v in cfg_data.items():
        setattr(cfg.data, k, v)
    return QuadrotorFleet(n, cfg=cfg, device=device)


def test_hover_stays_within_1cm_for_10s(device):
    f = _fleet(3, device)
    params = sample_episode([1, 2, 3])  # randomised mass, inertia, lag and gains
    params.wind_mean[:] = 0.0
    params.drift_vel[:] = 0.0
    start = np.array([[0, 0, 2.0], [5, 0, 3.0], [0, 5, 1.0]])
    f.reset(params, pos=start, yaw=[0.0, 0.5, -1.0])
    f.capture()
    log = f.run(500)  # 10 s at 50 Hz
    dev = np.linalg.norm(log.pos - start[None], axis=-1)
    assert dev.max() < 0.01, dev.max()


def test_free_body_under_constant_thrust_matches_analytic(device):
    f = _fleet(2, device)
    f.reset(nominal_episode(2), pos=[[0, 0, 1.0], [0, 0, 1.0]], thrust=15.0)
    f.set_command(15.0, np.zeros((2, 3)))
    roll = 0.3  # drone 1 tilted about x: thrust has a -y component
    q = f.state_0.body_q.numpy().copy()
    q[1, 3:7] = [np.sin(roll / 2), 0, 0, np.cos(roll / 2)]
    f.state_0.body_q.assign(q)
    periods = 50  # 1 s
    log = f.run(periods)
    a_body = 15.0 / 1.1
    acc = np.array([[0, 0, a_body - G], [0, -a_body * np.sin(roll), a_body * np.cos(roll) - G]])
    t = log.t[-1]
    dt = f.dt
    steps = periods * f.substeps
    want = np.array([[0, 0, 1.0], [0, 0, 1.0]]) + 0.5 * acc * t**2
    # Symplectic Euler: x_n = x_0 + a dt^2 n (n + 1) / 2, i.e. analytic + a dt t / 2.
    want_discrete = np.array([[0, 0, 1.0], [0, 0, 1.0]]) + acc * dt**2 * steps * (steps + 1) / 2
    np.testing.assert_allclose(log.pos[-1], want_discrete, atol=2e-4)
    np.testing.assert_allclose(log.pos[-1], want, atol=np.abs(acc).max() * dt * t / 2 + 2e-4)
    np.testing.assert_allclose(log.vel[-1], acc * t, atol=2e-4)
    np.testing.assert_allclose(log.rot[-1, 1], q[1, 3:7], atol=1e-5)  # zero rate command holds attitude


def test_thrust_saturation_and_rate_clipping_in_step_response(device):
    f = _fleet(3, device)
    f.reset(nominal_episode(3), pos=np.zeros((3, 3)))
    # drone 0: thrust step to 60 N (above 35); drone 1: to 0 N (below 5); drone 2: roll-rate step to 10 rad/s
    f.set_command([60.0, 0.0, 1.1 * G], [[0, 0, 0], [0, 0, 0], [10.0, 0, 0]])
    log = f.run(25)  # 0.5 s
    assert log.thrust_act[-1, 0] == pytest.approx(35.0, rel=1e-3)
    assert log.thrust_act[-1, 1] == pytest.approx(5.0, rel=1e-3)
    assert log.thrust_act[:, 0].max() <= 35.0 + 1e-4 and log.thrust_act[:, 1].min() >= 5.0 - 1e-4
    wx = log.omega[:, 2, 0]
    assert wx[-1] == pytest.approx(4.0, rel=0.01)
    assert wx.max() < 4.0 * 1.2  # second-order loop overshoot only; never the 10 rad/s asked for
    assert np.abs(log.omega[:, 2, 1:]).max() < 1e-3


def test_motor_lag_is_first_order_within_1_percent(device):
    f = _fleet(2, device, controller_hz=500.0)  # log every physics step
    params = nominal_episode(2)
    params.tau[:] = [0.015, 0.025]
    f.reset(params, pos=np.zeros((2, 3)))
    f0, fc = 1.1 * G, 25.0
    f.set_command(fc, np.zeros((2, 3)))
    log = f.run(100)  # 0.2 s
    for i, tau in enumerate((0.015, 0.025)):
        want = fc + (f0 - fc) * np.exp(-log.t / tau)
        err = np.abs(log.thrust_act[:, i] - want).max() / (fc - f0)
        assert err < 0.01, (i, err)
        # the body follows: v_z(t) = int (F(s) / m - g) ds
        vz_want = ((fc / 1.1 - G) * log.t - (fc - f0) / 1.1 * tau * (1 - np.exp(-log.t / tau)))
        assert np.abs(log.vel[:, i, 2] - vz_want).max() < 0.01 * np.abs(vz_want).max() + 1e-3


def test_figure_eight_tracking(device):
    from rapid_app.sim.tracking import figure_eight_errors

    r = figure_eight_errors(device, randomised=4, laps=1.0)
    print(f"figure-eight 7 m/s mean error: nominal {r['nominal']:.3f} m, randomised {r['randomised']:.3f} m, "
          f"5 m/s wind {r['wind']:.3f} m (spec ~0.02 / ~0.08 / ~0.15)")
    assert r["nominal"] < 0.1
    assert r["wind"] > r["nominal"]


def test_collision_reported_on_its_step_for_the_right_drone(device):
    import warp as wp

    from rapid_kernels.collision import CollisionMonitor
    from rapid_kernels.esdf import ExactEsdf
    from rapid_kernels.query import EsdfQuery

    shape, res = (60, 20, 20), 0.1
    occ = np.zeros((2,) + shape, np.uint8)
    occ[1, 40:, :, :] = 1  # map 1 has a wall from x = 4 m; map 0 is empty
    esdf = ExactEsdf(shape, res, batch=2, device=device).compute(occ)
    mon = CollisionMonitor(3, esdf, shape, res, np.zeros((2, 3)), map_index=[0, 1, 1], device=device)
    cfg = Config()
    cfg.data.controller_hz = 500.0  # one physics step per period: the log has every step
    f = QuadrotorFleet(3, cfg=cfg, device=device, collision=mon)
    start = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    vel = np.array([[3.0, 0, 0], [3.0, 0, 0], [0.0, 0.5, 0]])  # drone 2 shares the wall map, flies along it
    f.reset(nominal_episode(3), pos=start, vel=vel)
    ticks = 600
    t = np.arange(ticks) * f.dt_ctrl
    p = start[:, None, :] + vel[:, None, :] * t[None, :, None]
    f.set_reference(p, np.broadcast_to(vel[:, None, :], p.shape), np.zeros_like(p), np.zeros((3, ticks)))
    f.capture()
    log = f.run(ticks)
    hit, dmin = f.collisions()
    q = EsdfQuery(shape, res, batch=2, device=device)
    d1, _ = q.distance(esdf, np.zeros((2, 3)), log.pos[1:, 1], 1, outside=1e6)  # after each physics step
    want = int(np.argmax(d1 < 0.3))
    assert d1.min() < 0.3
    assert hit[1] == want, (hit, want)
    assert hit[0] == -1 and hit[2] == -1
    assert dmin[1] < 0.3 <= dmin[2]
    del wp


def test_captured_graph_equals_plain_launches(device):
    outs = []
    for capture in (False, True):
        f = _fleet(4, device)
        params = sample_episode([5, 6, 7, 8])
        f.reset(params, pos=np.zeros((4, 3)) + [0, 0, 2.0])
        z = np.zeros((4, 30, 3))
        p = z + [0, 0, 2.0]
        p[:, :, 0] = np.linspace(0, 3, 30)
        f.set_reference(p, z, z, np.zeros((4, 30)))
        if capture:
            f.capture()
        log = f.run(20)
        outs.append((log.pos, log.est_pos))
    np.testing.assert_allclose(outs[0][0], outs[1][0], atol=1e-6)
    np.testing.assert_allclose(outs[0][1], outs[1][1], atol=1e-6)


def test_vio_feedback_drifts_with_the_estimate(device):
    cfg = Config()
    cfg.sim.controller_feedback = "vio"
    cfg.sim.vio_sigma_pos = cfg.sim.vio_sigma_vel = cfg.sim.vio_sigma_att = cfg.sim.vio_drift_walk = 0.0
    f = QuadrotorFleet(1, cfg=cfg, device=device)
    params = nominal_episode(1, drift_vel=(0.6 / 60, 0.0, 0.0))  # 0.6 m/min along x
    f.reset(params, pos=[[0, 0, 2.0]])
    f.capture()
    log = f.run(500)  # 10 s: the estimate drifts +0.1 m, so the drone settles near -0.1 m
    assert log.pos[-1, 0, 0] == pytest.approx(-0.1, abs=0.01)
    assert log.est_pos[-1, 0, 0] == pytest.approx(0.0, abs=0.01)


def test_episode_sampling_ranges_shares_and_determinism():
    seeds = np.arange(3000)
    p = sample_episode(seeds)
    q = sample_episode(seeds[:10])
    np.testing.assert_array_equal(p.kp[:10], q.kp)
    assert p.mass.min() >= 1.0 and p.mass.max() <= 1.2
    assert p.tau.min() >= 0.015 and p.tau.max() <= 0.025
    ratio = p.inertia / np.array(Config().sim.inertia)
    assert ratio.min() >= 0.9 and ratio.max() <= 1.1 and np.allclose(ratio[:, 0], ratio[:, 1])
    assert np.std(p.kp / np.array(KP_NOM)) == pytest.approx(0.15, rel=0.06)
    assert np.std(p.kr / np.array(Config().sim.kr)) == pytest.approx(0.10, rel=0.06)
    shares = np.bincount(p.wind_class, minlength=3) / len(seeds)
    np.testing.assert_allclose(shares, [0.6, 0.3, 0.1], atol=0.03)
    speed = np.linalg.norm(p.wind_mean, axis=1)
    assert np.all(speed[p.wind_class == 0] == 0)
    assert speed[p.wind_class == 1].min() >= 1 and speed[p.wind_class == 1].max() <= 3
    assert speed[p.wind_class == 2].min() >= 3 and speed[p.wind_class == 2].max() <= 5
    d = p.wind_mean[p.wind_class > 0] / speed[p.wind_class > 0, None]
    assert np.abs(d.mean(axis=0)).max() < 0.06  # uniform on the sphere: zero mean
    np.testing.assert_allclose(np.linalg.norm(p.drift_vel, axis=1), 0.08 / 60)


def test_bad_sim_config_is_named():
    from rapid_app.config import load_config

    with pytest.raises(ConfigError, match="sim.rate_limit"):
        load_config(overrides=["sim.rate_limit=-1"])
    with pytest.raises(ConfigError, match="sim.controller_feedback"):
        load_config(overrides=["sim.controller_feedback=gps"])
    cfg = Config()
    cfg.sim.wind_light_share, cfg.sim.wind_strong_share = 0.8, 0.5
    with pytest.raises(ConfigError, match="wind_light_share"):
        sample_episode([0], cfg)
    cfg = Config()
    cfg.data.controller_hz = 70.0
    with pytest.raises(ValueError, match="whole number"):
        QuadrotorFleet(1, cfg=cfg)


def test_physics_granular_stepping_equals_control_periods(device):
    """advance_physics (sensing at non-tick times) runs the same controller schedule as
    whole control periods: 20 periods == 200 physics steps taken 25 at a time."""
    outs = []
    for granular in (False, True):
        f = _fleet(3, device)
        f.reset(sample_episode([1, 2, 3]), pos=np.zeros((3, 3)) + [0, 0, 2.0])
        z = np.zeros((3, 30, 3))
        p = z + [0, 0, 2.0]
        p[:, :, 1] = np.linspace(0, 2, 30)
        f.set_reference(p, z, z, np.zeros((3, 30)))
        if granular:
            for _ in range(8):
                f.advance_physics(25)
        else:
            f.step(20)
        outs.append((f.state_0.body_q.numpy().copy(), f.controller.tick.numpy().copy(), f.phys_steps))
    np.testing.assert_allclose(outs[0][0], outs[1][0], atol=1e-6)
    assert outs[0][1][0] == outs[1][1][0] == 20 and outs[0][2] == outs[1][2] == 200


def test_moving_sphere_hits_the_hovering_drone_on_the_analytic_step(device):
    """Exact monitor in the fleet: a 0.5 m sphere at 2 m/s along x passes 3 m from drone
    0's hover point and through drone 1's; drone 2 hovers at drone 1's point in a scene
    set without the sphere. Hit when |x_s(t)| - r < 0.3 m, i.e. at t = 1.1 s with obstacle
    time t = (step + 1) dt + t0; the same step from plain launches, a replayed graph and
    advance_physics."""
    from rapid_app.scenes.dynamic import DynamicObstacles, empty
    from rapid_kernels.collision import CollisionMonitor
    from rapid_kernels.geometry import PrimitiveSet
    from rapid_kernels.types import BOX

    sphere = DynamicObstacles(kind=np.zeros(1, np.int32), shape=np.zeros(1, np.int32), size=np.full((1, 3), 0.5),
                              p0=np.array([[-3.0, 3.0, 2.0]]), vel=np.array([[2.0, 0, 0]]), amp=np.zeros(1),
                              omega=np.zeros(1), phase=np.zeros(1), direction=np.array([[1.0, 0, 0]]))
    far = PrimitiveSet([BOX], [[30, 30, 1]], [[0, 0, 0, 1]], [[1, 1, 1, 0]], device=device)
    start = np.array([[0.0, 0.0, 2.0], [0.0, 3.0, 2.0], [0.0, 3.0, 2.0]])
    t0 = 0.2345  # the crossing falls between physics steps
    outs = []
    for mode in ("plain", "graph", "physics"):
        mon = CollisionMonitor.exact(3, [far, far], [sphere, empty()], set_index=[0, 0, 1], t0=t0, cutoff=3.0,
                                     device=device)
        f = QuadrotorFleet(3, device=device, collision=mon)
        f.reset(nominal_episode(3), pos=start)
        if mode == "graph":
            f.capture()
        if mode == "physics":
            for _ in range(13):
                f.advance_physics(50)
        else:
            f.step(65)
        hit, dmin = f.collisions()
        outs.append((hit, dmin, mon.dist.numpy().copy()))
        want = int(np.ceil((1.1 - t0) / f.dt)) - 1
        assert hit[1] == want, (mode, hit, want)
        assert hit[0] == -1 and hit[2] == -1
        t_end = f.phys_steps * f.dt + t0
        np.testing.assert_allclose(outs[-1][2][1], abs(-3.0 + 2.0 * t_end) - 0.5, atol=1e-3)  # hover holds
        assert dmin[0] == pytest.approx(np.hypot(3.0, 0.0) - 0.5, abs=1e-3)
    for o in outs[1:]:
        np.testing.assert_array_equal(o[0], outs[0][0])
        np.testing.assert_allclose(o[1], outs[0][1], atol=1e-6)


def test_imu_log_reads_the_specific_force_and_rates_at_200_hz(device):
    """A free body under constant thrust (analytic): the accelerometer reads thrust / m on
    body z whatever the tilt, the gyroscope zero; a 20 Hz logged step gets 10 samples."""
    from rapid_app.sim.imu_log import ImuLog
    from rapid_kernels.imu import ImuParams

    f = _fleet(2, device)
    f.reset(nominal_episode(2), pos=[[0, 0, 1.0], [0, 0, 1.0]], thrust=15.0)
    f.set_command(15.0, np.zeros((2, 3)))
    q = f.state_0.body_q.numpy().copy()
    q[1, 3:7] = [np.sin(0.15), 0, 0, np.cos(0.15)]  # drone 1 rolled 0.3 rad
    f.state_0.body_q.assign(q)
    exact = ImuParams(200.0, 0.0, 0.0, 0.0, 0.0)
    imu = ImuLog(2, exact, physics_hz=500.0, logging_hz=20.0, device=device)
    assert imu.take()[0].shape == (2, 10, 3)
    for _ in range(3):
        f.advance_physics(25, imu=imu)
        n = imu.count
        acc, gyro = imu.take()
        assert n == 10
        np.testing.assert_allclose(acc, np.broadcast_to([0, 0, 15.0 / 1.1], acc.shape), atol=2e-3)
        np.testing.assert_allclose(gyro, 0.0, atol=1e-5)
    # With the spec's noise the samples scatter by sigma_acc around the same reading.
    noisy = ImuLog(2, ImuParams(), physics_hz=500.0, logging_hz=20.0, seed=3, device=device)
    for _ in range(10):
        f.advance_physics(25, imu=noisy)
        acc, _ = noisy.take()
        assert 0.003 < acc[..., 0].std() < 0.03


_FIRST_IMPORT = '''
import gc, sys, weakref
class Big:
    pass
def first_import():
    big = Big()  # stands for a fleet's buffers in the caller's frame
    ref = weakref.ref(big)
    from rapid_app.sim import import_newton
    import_newton()
    return ref
assert "newton" not in sys.modules
ref = first_import()
gc.collect()
print("freed" if ref() is None else "pinned")
'''

_FLY = '''
import gc
import warp as wp
wp.config.quiet = True
import rapid_app.bench.generate_cases
from rapid_app.bench import REGISTRY
from rapid_app.mapping.local_map import LocalMapFleet
case = REGISTRY["generate"].prepare("analytic:160x120:4", "cpu")
case.run()
gc.collect()
print(sum(isinstance(o, LocalMapFleet) for o in gc.get_objects()))
'''


def test_newton_imported_first_inside_a_function_does_not_pin_its_frame():
    """Newton keeps the ImportError of its optional USD schemas, whose traceback held every
    frame of the first import's stack: the first fleet's fly() frame and all its device
    buffers stayed alive, and a 1024-drone GPU run ran out of memory on the next fleet.
    rapid_app.sim.import_newton drops that traceback. Fresh interpreters, so that Newton
    is first imported where the test says: a function holding a local, then fly() itself
    (a 4-drone bench fleet: none of its local maps outlives it)."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", _FIRST_IMPORT], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.split()[-1] == "freed", r.stderr[-2000:]
    r = subprocess.run([sys.executable, "-c", _FLY], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0 and r.stdout.split()[-1] == "0", r.stderr[-2000:]
