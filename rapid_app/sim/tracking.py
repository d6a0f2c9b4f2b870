"""Tracking study (spec 10.3.2, 7.4.2): mean position error on a 7 m/s figure-eight with
nominal gains, randomised dynamics, and 5 m/s wind, all drones in one fleet.

Rows of the fleet: drone 0 nominal (no wind); drones 1..R randomised per episode (gains,
mass, inertia, motor lag; no wind); drones R+1..2R nominal with a 5 m/s mean wind in a
direction uniform on the sphere plus Dryden turbulence. Every drone starts on the path
with the reference velocity at hover thrust; the error is |p - p_ref| at every control
tick over ``laps`` laps (m).
"""

from __future__ import annotations

import numpy as np

from .episode import nominal_episode, sample_episode
from .fleet import QuadrotorFleet
from .reference import FigureEight, load_reference


def figure_eight_errors(device: str = "cpu", *, speed: float = 7.0, randomised: int = 8, wind_speed: float = 5.0,
                        laps: float = 1.0, seed: int = 0, cfg=None) -> dict:
    """Returns {"nominal": m, "randomised": m, "wind": m, per-drone arrays, "period_s": s}."""
    r = int(randomised)
    n = 1 + 2 * r
    ref = FigureEight(speed)
    fleet = QuadrotorFleet(n, cfg=cfg, device=device, seed=seed)
    s = fleet.cfg.sim
    params = nominal_episode(n, inertia=s.inertia, tau=s.motor_tau, kp=s.kp, kv=s.kv, kr=s.kr)
    rnd = sample_episode(seed * 1000 + np.arange(r), fleet.cfg)
    for name in ("mass", "inertia", "tau", "kp", "kv", "kr"):
        getattr(params, name)[1:1 + r] = getattr(rnd, name)
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((r, 3))
    params.wind_mean[1 + r:] = wind_speed * d / np.linalg.norm(d, axis=1, keepdims=True)
    params.wind_class[1 + r:] = 2
    ticks = int(round(laps * ref.period / fleet.dt_ctrl))
    r0 = ref(np.zeros(1))
    fleet.reset(params, pos=np.tile(r0.p, (n, 1)), vel=np.tile(r0.v, (n, 1)), yaw=np.full(n, r0.yaw[0]))
    rs = load_reference(fleet, ref, ticks + 1)
    fleet.capture()
    log = fleet.run(ticks)
    err = np.linalg.norm(log.pos - rs[0].p[:ticks + 1][:, None, :], axis=-1).mean(axis=0)
    return {"nominal": float(err[0]), "randomised": float(err[1:1 + r].mean()), "wind": float(err[1 + r:].mean()),
            "randomised_each": err[1:1 + r], "wind_each": err[1 + r:], "period_s": ref.period,
            "max_thrust_cmd": float(log.thrust_cmd.max()), "max_rate_cmd": float(np.abs(log.rate_cmd).max())}
