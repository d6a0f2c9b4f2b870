"""Expert actions from trajectories (spec 2.3, 6.1-6.4, 6.6; 7.2.1), batched over a fleet.

World frame ENU, metres, seconds, radians. Per drone b and tick t:

1. sample its B-spline at t + i * 0.1 s, i = 0..N_MAX (rapid_kernels.bspline.evaluate):
   p_0 = tau(t), the trajectory's waypoints p_1..p_20, speed |v(t)|;
2. d_clear of eq. 31: minimum ESDF of the drone's local map in the 5 m, 30 deg cone
   along v(t) (rapid_kernels.query.EsdfQuery.cone_clearance);
3. the horizon N in {10, 15, 20} of eq. 30 (rapid_kernels.actions, horizon kernel);
4. the speed profile of eq. 33-37 along the trajectory's waypoints, clearance read from
   the local ESDF at each waypoint (speed-profile kernel): new waypoints p'_1..p'_N;
5. Algorithm 9 on p'_i: (dr, dpsi) (+ dz, ours) relative to the heading psi_t, padded to
   N_MAX = 20 with zeros beyond N;
6. optionally the 7.2.1 perturbation q' = q * Quaternion(roll, 0, yaw) with roll, yaw ~
   U(-0.3, 0.3) rad per episode (``sample_perturbation``): the same waypoints seen from
   the perturbed heading.

The Cartesian waypoints are also returned in the heading frame at t (origin p_0, x along
psi_t, z up): ``waypoints_body``, the dataset's ``action/waypoints``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rapid_kernels import actions as ak
from rapid_kernels import bspline as bs

from ..config import ActionConfig, DataConfig, PlannerConfig

N_MAX = ak.N_MAX


def _np(a) -> np.ndarray:
    return np.asarray(a, np.float64).copy() if isinstance(a, np.ndarray) else ak.copy_out(a)


def sample_perturbation(rng: np.random.Generator, batch: int, max_rad: float | None = None) -> np.ndarray:
    """(batch, 2) (roll, yaw) rad ~ U(-max_rad, max_rad) (7.2.1; default DataConfig.perturbation_rad),
    drawn once per episode from its generator."""
    m = DataConfig().perturbation_rad if max_rad is None else float(max_rad)
    return rng.uniform(-m, m, (int(batch), 2))


def heading_frame(waypoints, p0, psi, n) -> np.ndarray:
    """(B, N, 3) waypoints in the heading frame at t: R_z(-psi) (p_i - p_0), zero beyond n."""
    w = np.asarray(waypoints, np.float64) - np.asarray(p0, np.float64)[:, None]
    c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
    out = np.stack([c * w[..., 0] + s * w[..., 1], -s * w[..., 0] + c * w[..., 1], w[..., 2]], axis=-1)
    return np.where((np.arange(w.shape[1])[None] < np.asarray(n)[:, None])[..., None], out, 0.0)


@dataclass
class ActionBatch:
    """numpy results for B drones: n (B,) valid count; dr, dpsi, dz (B, 20); waypoints (B, 20, 3)
    world m and waypoints_body (heading frame); v (B, 20) profile speed m/s; d_clear (B,) m;
    psi (B,) the heading the action is relative to (perturbed when a perturbation was given);
    q (B, 4) [w, x, y, z] perturbed attitude or None."""

    n: np.ndarray
    dr: np.ndarray
    dpsi: np.ndarray
    dz: np.ndarray
    waypoints: np.ndarray
    waypoints_body: np.ndarray
    v: np.ndarray
    d_clear: np.ndarray
    psi: np.ndarray
    q: np.ndarray | None = None


class ExpertActions:
    """Expert action extraction for a fleet of ``batch`` drones with local ESDFs of one
    shape (module docstring). One kernel launch per step for the whole fleet."""

    def __init__(self, batch: int, *, action: ActionConfig | None = None, planner: PlannerConfig | None = None,
                 device: str = "cpu"):
        self.B = int(batch)
        self.a = action or ActionConfig()
        self.p = planner or PlannerConfig()
        self.device = device
        self.k = ak.ActionKernels(self.B, device=device)

    def sample(self, ctrl, n_ctrl, t, knot_dt: float | None = None, scale=None):
        """(p0 (B, 3), waypoints (B, 20, 3), velocity at t (B, 3)) of B-splines ctrl (B, n_max, 3)
        with n_ctrl (B,) control points, at times t (B,) s (clamped to each spline's end).
        ``scale`` (B,) in (0, 1]: waypoint i at t + scale * i * 0.1 s instead, the spline
        flown slower by that factor (velocities x scale, accelerations x scale^2, jerks x
        scale^3); velocity at t unscaled."""
        dt_k = self.p.knot_dt if knot_dt is None else knot_dt
        step = self.a.dt * (np.ones(self.B) if scale is None else np.asarray(scale, np.float64).reshape(self.B))
        times = np.asarray(t, np.float64).reshape(-1, 1) + step[:, None] * np.arange(N_MAX + 1)[None]
        pos, vel, _, _ = bs.evaluate(ctrl, times, dt_k, n_ctrl, device=self.device)
        return pos[:, 0].astype(np.float64), pos[:, 1:].astype(np.float64), vel[:, 0].astype(np.float64)

    def extract(self, p0, waypoints, vel, psi, esdf, origins, res: float, shape, *, q_wxyz=None,
                delta=None, d_clear=None, profile: bool = True) -> ActionBatch:
        """Steps 2-6 of the module docstring. p0 (B, 3), waypoints (B, 20, 3) at 0.1 s, vel (B, 3),
        psi (B,) rad; esdf (B, nx, ny, nz) local maps (m, float32; numpy, or a Warp array of
        B * nx * ny * nz values on the device, read in place) with origins (B, 3) m;
        q_wxyz (B, 4) and delta (B, 2) for the perturbation (both or neither); d_clear (B,) m
        replaces the cone clearance read from ``esdf`` (eq. 31's thresholds of 3 and 6 m
        need a map truncated beyond 6 m; the local maps stop at 2 m). ``profile`` False:
        the waypoints as given (no eq. 33-37 profile; ``v`` their segment speeds)."""
        from rapid_kernels.query import EsdfQuery

        a, P = self.a, self.p
        speed = np.linalg.norm(np.asarray(vel, np.float64), axis=1)
        import warp as wp

        # A Warp array (the fleet's local maps) is read where it lives: a host copy of 1024
        # maps of 100x100x30 is 1.2 GB a logging step.
        flat = esdf.reshape((esdf.size,)) if isinstance(esdf, wp.array) else \
            np.ascontiguousarray(esdf, np.float32).reshape(-1)
        q = EsdfQuery(shape, res, batch=self.B, device=self.device)
        if d_clear is None:
            d_clear = q.cone_clearance(flat, origins, np.asarray(p0, np.float32), np.asarray(vel, np.float32),
                                       length=a.cone_length, half_angle_deg=a.cone_half_angle_deg).copy()
        else:  # given by the caller, e.g. read from a map with a longer truncation than the local one
            d_clear = np.asarray(d_clear, np.float64).reshape(self.B)
        n = self.k.horizon(d_clear, speed, clear=a.horizon_clearance, fast=a.horizon_speed)
        if profile:
            v, wpts, _, _ = self.k.speed_profile(flat, origins, res, shape, waypoints, p0, n, speed, v_max=P.v_max,
                                                 a_max=P.a_max, dt=a.dt, cap_to_path=a.speed_cap_to_path,
                                                 straight=a.straight_heading, clear_d=a.clear_speed_distance,
                                                 clear_f=a.clear_speed_factor)
        else:
            n_np = ak.copy_out(n)  # the horizon, which the profile would have walked
            wpts = np.where((np.arange(N_MAX)[None] < n_np[:, None])[..., None], np.asarray(waypoints, np.float64), 0.0)
            prev = np.concatenate([np.asarray(p0, np.float64)[:, None], wpts[:, :-1]], axis=1)
            v = np.where(np.arange(N_MAX)[None] < n_np[:, None], np.linalg.norm(wpts - prev, axis=2) / a.dt, 0.0)
        dr, dpsi, dz = self.k.to_cylindrical(wpts, p0, psi, n)
        psi_out = np.asarray(psi, np.float64).copy()
        q_out = None
        dpsi_np = ak.copy_out(dpsi)
        if delta is not None:
            if q_wxyz is None:
                raise ValueError("ExpertActions.extract: a perturbation needs q_wxyz (B, 4)")
            qk, pk, dk = self.k.perturb(q_wxyz, psi, dpsi, delta)
            q_out, psi_out, dpsi_np = ak.copy_out(qk), ak.copy_out(pk), ak.copy_out(dk)
        n_np = ak.copy_out(n)
        w_np = _np(wpts)
        return ActionBatch(n_np, ak.copy_out(dr), dpsi_np, ak.copy_out(dz), w_np,
                           heading_frame(w_np, p0, psi_out, n_np), _np(v), d_clear, psi_out, q_out)

    def extract_gated(self, ctrl, n_ctrl, t, psi, esdf, origins, res: float, shape, *, limits, knot_dt=None,
                      q_wxyz=None, delta=None, d_clear=None):
        """The action of B-splines ctrl (B, n_max, 3) (n_ctrl (B,) control points) at times t
        (B,) s, passed through the feasibility gate before it is logged (Algorithm 8 line 1,
        spec 9.1.1: the logged waypoints p_0..p_N, not only the plan they come from, keep
        v, a, j, thrust and body rate within ``limits`` (rapid_kernels.feasibility.Limits)
        and d_min from the local map). Returns (ActionBatch, code (B,) the final gate
        result (0 ok; VIOLATION_NAMES), rescaled (B,) bool, scale (B,): alpha below where
        rescaled, 1 elsewhere).

        First the eq. 33-37 profile (``extract``). Eq. 36 bounds only the rise of the
        speed: a clearance or curvature limit met at speed cuts it within one 0.1 s step
        (617 of the 2588 actions of a default generate broke the limits that way, 599 of
        them the 30 m/s^3 jerk limit).
        Where the profiled waypoints fail, Algorithm 8's "reduce the target speed" is
        taken on the plan itself: the spline flown uniformly slower by the factor the
        profile wanted at its slowest, alpha = min_i v_i / |plan speed there| (<= 1),
        which keeps every eq. 33-35 limit and scales v, a and j by alpha, alpha^2,
        alpha^3: a plan that passed the gate passes again, sampled on itself."""
        import warp as wp

        from rapid_kernels.feasibility import EsdfGrids, FeasibilityGate

        if getattr(self, "_gate_limits", None) != limits:
            self._gate = FeasibilityGate(limits, device=self.device)
            self._gate_limits = limits
            self._mine = np.arange(self.B, dtype=np.int32)  # drone b reads its own local map
        full = (self.B,) + tuple(int(x) for x in shape)
        vals = esdf.reshape(full) if isinstance(esdf, wp.array) else np.asarray(esdf, np.float32).reshape(full)
        grids = EsdfGrids(vals, np.asarray(origins, np.float32).reshape(self.B, 3), float(res))
        mine = self._mine
        dt = self.a.dt

        def gate(ab, p0):
            pts = np.concatenate([np.asarray(p0, np.float64)[:, None], ab.waypoints], axis=1)
            return self._gate.check_waypoints(pts, dt, ab.n + 1, esdf=grids, map_index=mine).code

        p0, wps, vel0 = self.sample(ctrl, n_ctrl, t, knot_dt)
        kw = dict(q_wxyz=q_wxyz, delta=delta, d_clear=d_clear)
        ab = self.extract(p0, wps, vel0, psi, esdf, origins, res, shape, **kw)
        code = gate(ab, p0)
        bad = code != 0
        if not bad.any():
            return ab, code, bad, np.ones(self.B)
        # the plan's own speed over the profile's segments (waypoint i lies on segment seg_i)
        prev = np.concatenate([p0[:, None], wps[:, :-1]], axis=1)
        v_plan = np.linalg.norm(wps - prev, axis=2) / dt
        seg = ak.copy_out(self.k.seg).astype(np.int64)
        vp = np.take_along_axis(v_plan, np.clip(seg, 0, N_MAX - 1), axis=1)
        live = (np.arange(N_MAX)[None] < ab.n[:, None]) & (vp > 1e-6)
        alpha = np.clip(np.where(live, ab.v / np.where(live, vp, 1.0), 1.0).min(axis=1), 1e-3, 1.0)
        p0s, wps_s, _ = self.sample(ctrl, n_ctrl, t, knot_dt, scale=alpha)
        ab2 = self.extract(p0s, wps_s, vel0, psi, esdf, origins, res, shape, profile=False, **kw)
        code2 = gate(ab2, p0s)
        for f in ("dr", "dpsi", "dz", "waypoints", "waypoints_body", "v"):
            getattr(ab, f)[bad] = getattr(ab2, f)[bad]
        code = np.where(bad, code2, code)
        return ab, code, bad, np.where(bad, alpha, 1.0)
