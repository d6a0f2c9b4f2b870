"""Per-episode draws of the quadrotor's dynamics (spec Table 14, 3.6.2, 10.3.2, 7.4.2).

One ``numpy.random.Generator`` per drone, from its episode seed (no global RNG state):
same seed, same draw. Units SI; vectors are world ENU except the inertia diagonal (body
FLU axes).

* mass ~ U(randomization.mass) = U(1.0, 1.2) kg;
* inertia: the nominal diagonal (``sim.inertia``) times U(1 - s, 1 + s), s =
  randomization.inertia_scale = 0.10, one factor for Ixx = Iyy (the airframe is symmetric)
  and one for Izz;
* motor lag tau ~ U(randomization.motor_tau) = U(0.015, 0.025) s;
* gains (eqs. 84-86): K ~ N(K_nom, (s K_nom)^2) per axis with s = randomization.gain_scale
  (0.15) for K_p and K_v and sim.attitude_gain_scale (0.10) for K_R, truncated at +-3 s
  (a gain never flips sign);
* wind (7.4.2): class none / light / strong with shares 0.6 / 0.3 / 0.1, speed
  U(sim.wind_light) = U(1, 3) or U(sim.wind_strong) = U(3, 5) m/s, direction uniform on
  the sphere (eq. 51's d_wind);
* VIO drift velocity: |b| = sim.vio_drift_rate (m/min, Table 15) / 60, direction uniform
  on the sphere.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KP_NOM = (5.0, 5.0, 8.0)
KV_NOM = (3.0, 3.0, 4.0)
KR_NOM = (2.5, 2.5, 1.5)

# Nominal inertia of a 1.1 kg X-quadrotor (kg m^2, body FLU), from a mass layout: four
# 0.15 kg motor+propeller units at 0.17 m arm length (45 deg off the body axes, so 0.120 m
# from the x and y axes) and a 0.5 kg central box 0.15 x 0.15 x 0.05 m:
#   Ixx = Iyy = 4 * 0.15 * 0.120^2 + 0.5 * (0.15^2 + 0.05^2) / 12 = 0.00971
#   Izz       = 4 * 0.15 * 0.17^2  + 0.5 * (0.15^2 + 0.15^2) / 12 = 0.01922
INERTIA_NOM = (0.00971, 0.00971, 0.01922)


@dataclass
class EpisodeParams:
    """Dynamics of N drones for one episode (numpy, host)."""

    mass: np.ndarray  # (N,) kg
    inertia: np.ndarray  # (N, 3) kg m^2, diagonal in body FLU
    tau: np.ndarray  # (N,) s, motor lag
    kp: np.ndarray  # (N, 3) 1/s^2
    kv: np.ndarray  # (N, 3) 1/s
    kr: np.ndarray  # (N, 3) 1/s
    wind_mean: np.ndarray  # (N, 3) m/s, world
    wind_class: np.ndarray  # (N,) int: 0 none, 1 light, 2 strong
    drift_vel: np.ndarray  # (N, 3) m/s, VIO drift velocity

    @property
    def n(self) -> int:
        return int(self.mass.shape[0])


def _unit_sphere(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / max(np.linalg.norm(v), 1e-12)


def nominal_episode(n: int, *, mass: float = 1.1, inertia=INERTIA_NOM, tau: float = 0.02, kp=KP_NOM, kv=KV_NOM,
                    kr=KR_NOM, wind_mean=(0.0, 0.0, 0.0), drift_vel=(0.0, 0.0, 0.0)) -> EpisodeParams:
    """Every drone nominal (spec values), no wind, no VIO drift unless given."""
    t = lambda v: np.tile(np.asarray(v, np.float64), (n, 1))  # noqa: E731
    wm = t(wind_mean)
    return EpisodeParams(mass=np.full(n, float(mass)), inertia=t(inertia), tau=np.full(n, float(tau)), kp=t(kp),
                         kv=t(kv), kr=t(kr), wind_mean=wm, wind_class=(np.linalg.norm(wm, axis=1) > 0).astype(int),
                         drift_vel=t(drift_vel))


def _gain(rng, nom, scale):
    nom = np.asarray(nom, np.float64)
    z = np.clip(rng.standard_normal(3), -3.0, 3.0)
    return nom * (1.0 + scale * z)


def sample_episode(seeds, cfg=None) -> EpisodeParams:
    """Draw the dynamics of len(seeds) drones, drone i from ``default_rng(seeds[i])``.

    cfg: a :class:`rapid_app.config.Config` (default: the spec's values)."""
    from ..config import Config, ConfigError

    cfg = cfg or Config()
    r, s = cfg.randomization, cfg.sim
    p_light, p_strong = s.wind_light_share, s.wind_strong_share
    if p_light + p_strong > 1.0 + 1e-9:
        raise ConfigError(f"sim.wind_light_share + sim.wind_strong_share = {p_light + p_strong}: must be <= 1")
    seeds = np.atleast_1d(np.asarray(seeds)).ravel()
    n = seeds.shape[0]
    out = nominal_episode(n, inertia=s.inertia, kp=s.kp, kv=s.kv, kr=s.kr)
    for i, sd in enumerate(seeds):
        rng = np.random.default_rng(int(sd))
        out.mass[i] = rng.uniform(*r.mass)
        fxy, fz = rng.uniform(1.0 - r.inertia_scale, 1.0 + r.inertia_scale, 2)
        out.inertia[i] = np.asarray(s.inertia) * np.array([fxy, fxy, fz])
        out.tau[i] = rng.uniform(*r.motor_tau)
        out.kp[i] = _gain(rng, s.kp, r.gain_scale)
        out.kv[i] = _gain(rng, s.kv, r.gain_scale)
        out.kr[i] = _gain(rng, s.kr, s.attitude_gain_scale)
        u = rng.uniform()
        cls = 0 if u < 1.0 - p_light - p_strong else (1 if u < 1.0 - p_strong else 2)
        speed = 0.0 if cls == 0 else rng.uniform(*(s.wind_light if cls == 1 else s.wind_strong))
        out.wind_class[i] = cls
        out.wind_mean[i] = speed * _unit_sphere(rng)
        out.drift_vel[i] = s.vio_drift_rate / 60.0 * _unit_sphere(rng)
    return out
