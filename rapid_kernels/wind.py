"""Wind (spec 7.4, eqs. 50-52): constant drag of eq. 51 plus Dryden turbulence, N drones.

Units: m, s, N; world ENU (z up). Per drone the episode draws a mean wind velocity
``wind_mean`` = v_wind d (d uniform on the sphere, |.| = v_wind m/s). Every physics step:

* Turbulence u (m/s, world) follows the Dryden model's low-altitude form (MIL-F-8785C),
  with W20 = v_wind and the altitude h = body z clamped to [3.05, 304.8] m (10-1000 ft):
  sigma_w = 0.1 W20, sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h_ft)^0.4,
  L_w = h, L_u = L_v = h / (0.177 + 0.000823 h_ft)^1.2 (h_ft = h in feet, L in m).
  Each axis is the first-order (longitudinal) Dryden shaping filter
  H(s) = sigma sqrt(2 L / (pi V)) / (1 + (L / V) s) on white noise, discretised exactly as
  u_{k+1} = phi u_k + sigma sqrt(1 - phi^2) n_k, phi = exp(-V dt / L), so u is stationary
  with variance sigma^2 and correlation time L / V. V is the airspeed |v_drone - wind_mean|,
  at least ``v_min`` (0.5 m/s, so hover still decorrelates). x, y use (sigma_u, L_u), z uses
  (sigma_w, L_w); the horizontal pair is isotropic, so no wind-aligned frame is needed.
  (The Dryden lateral and vertical filters are second order; ours are first order.)
* Force: w = wind_mean + u, F = rho C_d A |w| w. With u = 0 this is eq. 51 as printed
  (rho C_d A v^2 d, no 1/2); rho = 1.225 kg/m^3, C_d = 0.5, A = 0.04 m^2 give 0.61 N at
  5 m/s. The drone's own velocity is not in the drag (the spec's model has none).

Random numbers are keyed by (seed, step, drone); ``step`` is read from a device counter so a
captured graph draws fresh noise each replay.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

RHO_AIR = 1.225
CD = 0.5
AREA = 0.04
FT = 0.3048


@wp.func
def dryden_params(h: float):
    """(sigma_u / sigma_w, L_u m, L_w m) at altitude h (m), MIL-F-8785C low altitude."""
    hc = wp.clamp(h, 10.0 * 0.3048, 1000.0 * 0.3048)
    hf = hc / 0.3048
    den = 0.177 + 0.000823 * hf
    return 1.0 / wp.pow(den, 0.4), hc / wp.pow(den, 1.2), hc


@wp.kernel
def _wind_kernel(
    # Model:
    wind_mean: wp.array(dtype=wp.vec3),
    w20: wp.array(dtype=float),
    rho_cd_a: float,
    v_min: float,
    dt: float,
    seed: int,
    step: wp.array(dtype=wp.int32),
    # Data in:
    body_q: wp.array(dtype=wp.transform),
    body_qd: wp.array(dtype=wp.spatial_vector),
    # Data in/out:
    turb: wp.array(dtype=wp.vec3),
    # Out:
    force_out: wp.array(dtype=wp.vec3),
    wind_out: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    wm = wind_mean[i]
    u = turb[i]
    sw = 0.1 * w20[i]
    if sw > 0.0:
        h = wp.transform_get_translation(body_q[i])[2]
        ratio, lu, lw = dryden_params(h)
        su = sw * ratio
        v = wp.max(wp.length(wp.spatial_top(body_qd[i]) - wm), v_min)
        phu = wp.exp(-v * dt / lu)
        phw = wp.exp(-v * dt / lw)
        state = wp.rand_init(seed, step[0] * 65537 + i)
        u = wp.vec3(phu * u[0] + su * wp.sqrt(1.0 - phu * phu) * wp.randn(state),
                    phu * u[1] + su * wp.sqrt(1.0 - phu * phu) * wp.randn(state),
                    phw * u[2] + sw * wp.sqrt(1.0 - phw * phw) * wp.randn(state))
        turb[i] = u
    w = wm + u
    wind_out[i] = w
    force_out[i] = rho_cd_a * wp.length(w) * w


def dryden_params_np(h):
    """numpy twin of :func:`dryden_params`: (sigma_u / sigma_w, L_u, L_w) at h (m)."""
    hc = np.clip(h, 10 * FT, 1000 * FT)
    den = 0.177 + 0.000823 * hc / FT
    return 1.0 / den ** 0.4, hc / den ** 1.2, hc


def eq51_force(speed, direction, rho=RHO_AIR, cd=CD, area=AREA):
    """Eq. 51: rho C_d A v^2 d (N), direction (..., 3) unit."""
    return rho * cd * area * np.asarray(speed)[..., None] ** 2 * np.asarray(direction)


class Wind:
    """Wind of N drones. ``wind_mean`` (N,) vec3 m/s and ``w20`` (N,) m/s are set per episode;
    ``turb`` (N,) vec3 m/s is the Dryden state; ``force`` (N,) vec3 N and ``velocity`` (N,)
    vec3 m/s are written by :meth:`step`."""

    def __init__(self, n: int, *, rho: float = RHO_AIR, cd: float = CD, area: float = AREA, v_min: float = 0.5,
                 seed: int = 0, device: str = "cpu"):
        self.n = int(n)
        self.device = device
        self.rho_cd_a = float(rho * cd * area)
        self.v_min = float(v_min)
        self.seed = int(seed)
        self.wind_mean = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.w20 = wp.zeros(self.n, dtype=float, device=device)
        self.turb = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.force = wp.zeros(self.n, dtype=wp.vec3, device=device)
        self.velocity = wp.zeros(self.n, dtype=wp.vec3, device=device)

    def set_episode(self, wind_mean, *, turbulence: bool = True):
        """wind_mean (N, 3) m/s; W20 = |wind_mean| when ``turbulence`` else 0. Resets u to 0."""
        wm = np.asarray(wind_mean, np.float32).reshape(self.n, 3)
        self.wind_mean.assign(wm)
        self.w20.assign(np.linalg.norm(wm, axis=1).astype(np.float32) * (1.0 if turbulence else 0.0))
        self.turb.zero_()

    def step(self, body_q, body_qd, dt: float, step_counter):
        wp.launch(_wind_kernel, dim=self.n,
                  inputs=[self.wind_mean, self.w20, self.rho_cd_a, self.v_min, float(dt), self.seed, step_counter,
                          body_q, body_qd, self.turb],
                  outputs=[self.force, self.velocity], device=self.device)


def dryden_sigma(w20: float, h: float) -> tuple[float, float]:
    """(sigma_u, sigma_w) m/s of the turbulence at mean wind w20 (m/s) and altitude h (m)."""
    ratio, _, _ = dryden_params_np(h)
    return 0.1 * w20 * float(ratio), 0.1 * w20


def dryden_correlation(dt_lag: float, airspeed: float, length: float) -> float:
    """Autocorrelation exp(-V t / L) of the first-order Dryden process at lag t (s)."""
    return math.exp(-airspeed * dt_lag / length)
