"""Fleet local replanning (spec 2.1.4; 6.5.2 Algorithm 8; 7.2.2): one call replans every
drone whose mask says so, on its own rolling local ESDF, in batched launches.

World frame ENU, SI units; splines follow rapid_kernels.bspline (uniform cubic, knot span
dt = PlannerConfig.knot_dt). A local plan has ``n = round(horizon_s / dt) + 3`` control
points: the receding horizon T_h = (n - 3) dt (1.5 s by default), the first three fixed by
the drone's state (p, v, a) at the replan time.

One replan, per drone with mask set:

1. guess (kernel): the drone's guide spline (its global plan or previous trajectory, set
   with ``set_reference``) sampled from ``t_ref`` (the guide time that corresponds to now)
   at the local knots, shifted so it starts at the drone, clipped into the local map;
   the local target is the guide at ``t_ref + T_h``.
2. optimise (rapid_kernels.local_opt: L-BFGS preconditioned by the quadratic terms'
   Hessian, ``local_opt_iterations`` an attempt; a thread a drone on the CPU, a block a
   drone on CUDA) eq. 10-13 with a soft end point and the drone's lambda_obs.
3. gate (rapid_kernels.feasibility's kernel on preallocated outputs, 0.01 s samples,
   clearance on the local map; outside the map is a violation).
4. Algorithm 8 (kernel, per drone, by the first violation): velocity / acceleration ->
   reduce the speed (time-stretch the guide by 0.85, v_lim * 0.85); jerk / thrust ->
   soften (smoothing x4, end weights / 2, acc and jerk limits x 0.8: our fixed-size
   stand-in for "add waypoints", a fixed n keeps every buffer preallocated); body rate ->
   smooth the heading (smoothing x4 and slower); clearance -> margin + 0.1 m, collision
   weight x2. Repeat 2-4 at most ``attempts`` (3) times: status OK (first attempt) or
   RETRY_k.
5. Still infeasible: an EmergencyStop plan (decelerate at a_max, less 1 % for float32
   rounding, along the current velocity, then hover) is written and the drone is flagged NEEDS_GLOBAL. With
   ``global_fallback`` the host then runs, for each flagged drone only (CPU, not the
   batched path), kinodynamic A* on a copy of that drone's local map from its state to the
   local target (pushed out of obstacles), fits a B-spline to it, and runs the batched
   optimiser, gate and retries once more on those drones with that detour as the guide:
   status GLOBAL_REPLAN if one passes, else EMERGENCY_STOP (the E-stop plan stays).
6. The final plans are gated once more: ``clearance_min`` and ``final_code`` say what the
   plan each drone ends with does (an E-stop plan can still violate clearance).

Steps 1-6 up to the host part of 5 are ``step()``: kernel launches on preallocated
buffers with no host round trip, capturable in a CUDA graph (``use_graph``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from rapid_kernels import bspline as bs
from rapid_kernels import local_opt as lo
from rapid_kernels.feasibility import Limits

from ..config import PlannerConfig

OK, RETRY_1, RETRY_2, RETRY_3 = lo.OK, lo.RETRY_1, lo.RETRY_2, lo.RETRY_3
GLOBAL_REPLAN, EMERGENCY_STOP, SKIPPED, NEEDS_GLOBAL = lo.GLOBAL_REPLAN, lo.EMERGENCY_STOP, lo.SKIPPED, lo.NEEDS_GLOBAL
STATUS_NAMES = lo.STATUS_NAMES


@dataclass
class LocalReplanResult:
    """Per drone (B,): ``ctrl`` (B, n, 3) m the plan from now (unchanged for SKIPPED
    drones), ``status`` int32 (STATUS_NAMES), ``costs`` (B, 5) float32 (smoothness,
    collision, dynamics, endpoint, total: the optimiser's terms of the accepted plan; 0
    for E-stops), ``clearance_min`` (B,) m min local-ESDF distance along the final plan at
    the gate's samples, ``final_code`` (B,) the gate's verdict on it (0 ok),
    ``global_requested`` (B,) bool drones that went to the CPU A* fallback, ``iterations``
    (B,) L-BFGS iterations of the last optimisation, dt s."""

    ctrl: np.ndarray
    status: np.ndarray
    costs: np.ndarray
    clearance_min: np.ndarray
    final_code: np.ndarray
    global_requested: np.ndarray
    iterations: np.ndarray
    dt: float

    def names(self) -> list[str]:
        return [STATUS_NAMES[s] for s in self.status]

    def counts(self) -> dict:
        return {STATUS_NAMES[s]: int((self.status == s).sum()) for s in np.unique(self.status)}


class LocalReplanner:
    """Batched local replanning for ``batch`` drones on local maps of ``map_shape`` voxels
    at ``resolution`` m (LocalMapFleet layout: one flat ESDF, map b for drone b).

    ``ref_capacity``: control points a guide spline may have; ``detour_capacity``: those
    of a CPU A* detour (longer ones are cut: only the first T_h is used). ``opt_method``:
    the L-BFGS layout (rapid_kernels.local_opt.LocalOptimizer: "auto", "thread", "block")."""

    def __init__(self, batch: int, *, map_shape=(100, 100, 30), resolution: float = 0.2, truncation: float = 2.0,
                 cfg: PlannerConfig | None = None, mass: float = 1.1, attempts: int = 3,
                 global_fallback: bool = True, ref_capacity: int = 1024, detour_capacity: int = 128,
                 opt_params: lo.LocalOptParams | None = None, opt_method: str = "auto", device: str = "cpu"):
        self.cfg = cfg = cfg or PlannerConfig()
        self.batch = B = int(batch)
        self.shape = tuple(int(s) for s in map_shape)
        self.res = float(resolution)
        self.trunc = float(truncation)
        self.dt = float(cfg.knot_dt)
        self.n = n = int(round(cfg.horizon_s / self.dt)) + 3
        self.attempts = int(attempts)
        self.global_fallback = bool(global_fallback)
        self.device = dev = device
        self.limits = Limits(v_max=cfg.v_max, a_max=cfg.a_max, j_max=cfg.j_max, f_max=cfg.f_max, f_min=cfg.f_min,
                             mass=mass, omega_max=cfg.omega_max, d_min=cfg.d_min,
                             heading_speed_min=cfg.heading_speed_min)
        # E-stop deceleration: a_max less 1 % so float32 rounding does not trip the gate's
        # acceleration check (the construction keeps |a| <= a_stop exactly otherwise)
        self.a_stop = 0.99 * float(cfg.a_max)
        self.params = opt_params or lo.LocalOptParams(
            dt=self.dt, w_collision=cfg.opt_w_collision, w_smooth=cfg.local_opt_w_smooth,
            w_feasibility=cfg.local_opt_w_feasibility, w_end=cfg.local_opt_w_end, w_end_vel=cfg.local_opt_w_end_vel,
            v_lim=0.9 * cfg.v_max, a_lim=0.9 * cfg.a_max, j_lim=0.9 * cfg.j_max,
            d_thr=cfg.d_min + cfg.opt_clearance_margin, outside=self.trunc, iterations=cfg.local_opt_iterations,
            precond=cfg.local_opt_precondition)
        self.opt = lo.LocalOptimizer(B, n, map_shape=self.shape, resolution=self.res, params=self.params, device=dev,
                                     method=opt_method)
        self.gate = lo.GateBuffers(B, n, self.limits, map_shape=self.shape, resolution=self.res,
                                   samples_per_span=cfg.gate_samples_per_span, device=dev)
        self._retry = lo._Retry()
        self._retry.factor = float(cfg.opt_retry_factor)
        self._retry.soften_ws = 4.0
        self._retry.soften_we = 0.5
        self._retry.soften_lim = 0.8
        self._retry.margin_step = 0.1
        self._retry.wc_factor = 2.0
        self._row = wp.array(self.params.row(1.0), dtype=float, device=dev)
        extent = np.asarray(self.shape, np.float64) * self.res
        self._extent = wp.vec3(*extent)
        # keep guesses where the gate can read the map: half a voxel (outermost centres)
        # plus d_min from the map's faces
        self._margin = wp.vec3(*([0.5 * self.res + cfg.d_min] * 3))
        v3 = wp.vec3
        # inputs (device; fill them, or pass numpy to replan())
        self.pos, self.vel, self.acc = (wp.zeros(B, dtype=v3, device=dev) for _ in range(3))
        self.t_ref = wp.zeros(B, dtype=float, device=dev)
        self.mask = wp.zeros(B, dtype=wp.int32, device=dev)
        self.origins = wp.zeros(B, dtype=v3, device=dev)
        self.lambda_obs = wp.ones(B, dtype=float, device=dev)
        self.ref = wp.zeros((B, int(ref_capacity)), dtype=v3, device=dev)
        self.n_ref = wp.full(B, 4, dtype=wp.int32, device=dev)
        self._ref_host = [np.zeros((4, 3)) for _ in range(B)]
        self.detour = wp.zeros((B, int(detour_capacity)), dtype=v3, device=dev)
        self.n_detour = wp.full(B, 4, dtype=wp.int32, device=dev)
        self._t_zero = wp.zeros(B, dtype=float, device=dev)
        # state and outputs
        self.par = wp.zeros((B, lo.NPAR), dtype=float, device=dev)
        self.active = wp.zeros(B, dtype=wp.int32, device=dev)
        self.status = wp.zeros(B, dtype=wp.int32, device=dev)
        self.code = wp.zeros(B, dtype=wp.int32, device=dev)
        self.final_code = wp.zeros(B, dtype=wp.int32, device=dev)
        self.guess = wp.zeros((B, n), dtype=v3, device=dev)
        self.trial = wp.zeros((B, n), dtype=v3, device=dev)
        self.target = wp.zeros(B, dtype=v3, device=dev)
        self.target_v = wp.zeros(B, dtype=v3, device=dev)
        self.ctrl = wp.zeros((B, n), dtype=v3, device=dev)
        self.costs = wp.zeros((B, lo.NCOST), dtype=float, device=dev)
        self.clearance = wp.zeros(B, dtype=float, device=dev)
        self._sel = wp.zeros(B, dtype=wp.int32, device=dev)
        self._graph = None
        self._graph_key = None

    # ---- per-episode inputs ---------------------------------------------------------------
    def set_reference(self, ctrl, drones=None):
        """Guide splines: ``ctrl`` a list of (n_i, 3) arrays (or (k, n, 3)) m, knot span
        dt, one per drone in ``drones`` (default all). Time 0 of a guide is its first knot;
        ``t_ref`` in replan() is measured on it. Host upload (not in the graph)."""
        drones = list(range(self.batch)) if drones is None else [int(d) for d in np.atleast_1d(drones)]
        ctrl = list(ctrl)
        if len(ctrl) != len(drones):
            raise ValueError(f"set_reference: {len(ctrl)} splines for {len(drones)} drones")
        cap = self.ref.shape[1]
        R = self.ref.numpy().copy()
        N = self.n_ref.numpy().copy()
        for d, c in zip(drones, ctrl):
            c = np.asarray(c, np.float32).reshape(-1, 3)
            if not (4 <= len(c) <= cap):
                raise ValueError(f"set_reference: drone {d} spline has {len(c)} control points; need 4..{cap}")
            R[d, :len(c)] = c
            N[d] = len(c)
            self._ref_host[d] = c.astype(np.float64)
        self.ref.assign(R)
        self.n_ref.assign(N)

    def set_lambda_obs(self, lam):
        """lambda_obs (B,) per drone (7.2.2: drawn once per episode)."""
        self.lambda_obs.assign(np.broadcast_to(np.asarray(lam, np.float32), (self.batch,)).copy())

    # ---- the batched step -----------------------------------------------------------------
    def _attempt(self, esdf, guide, n_guide, t_guide, ok_status: int, final: bool, fail_status: int):
        dev, B, n = self.device, self.batch, self.n
        wp.launch(lo._guess_kernel, dim=(B, n),
                  inputs=[self.dt, self.dt, self._extent, self._margin, self.active, guide, n_guide, t_guide,
                          self.pos, self.vel, self.acc, self.origins, self.par],
                  outputs=[self.guess, self.target, self.target_v], device=dev)
        self.opt.launch(esdf, self.origins, self.guess, self.par, self.target, self.target_v, self.active,
                        out=self.trial)
        self.gate.launch(self.trial, esdf, self.origins, self.dt)
        wp.launch(lo._decide_kernel, dim=B,
                  inputs=[self._retry, int(ok_status), int(final), int(fail_status), self.gate.first,
                          self.gate.stats, self.trial, self.opt.cost_out],
                  outputs=[self.par, self.active, self.status, self.code, self.ctrl, self.costs, self.clearance],
                  device=dev)

    def _final_gate(self, esdf, from_status: int, to_status: int):
        self.gate.launch(self.ctrl, esdf, self.origins, self.dt)
        wp.launch(lo._finalize_kernel, dim=self.batch, inputs=[int(from_status), int(to_status), self.gate.first,
                                                                 self.gate.stats],
                  outputs=[self.status, self.final_code, self.clearance], device=self.device)

    def step(self, esdf: wp.array):
        """Enqueue the batched replan (module docstring, steps 1-6 without the host A*) on
        the input buffers. Graph-capturable. Drones that exhaust their attempts end as
        NEEDS_GLOBAL with an E-stop plan (EMERGENCY_STOP when global_fallback is off)."""
        dev, B = self.device, self.batch
        wp.launch(lo._init_kernel, dim=B, inputs=[self.mask, self.lambda_obs, self._row],
                  outputs=[self.par, self.active, self.status], device=dev)
        for k in range(self.attempts + 1):
            self._attempt(esdf, self.ref, self.n_ref, self.t_ref, k, k == self.attempts, NEEDS_GLOBAL)
        wp.launch(lo._estop_kernel, dim=B, inputs=[self.dt, self.a_stop, NEEDS_GLOBAL,
                                                              self.status, self.pos, self.vel],
                  outputs=[self.ctrl, self.costs], device=dev)
        to = NEEDS_GLOBAL if self.global_fallback else EMERGENCY_STOP
        self._final_gate(esdf, NEEDS_GLOBAL, to)

    def _run_step(self, esdf, use_graph: bool):
        if not (use_graph and wp.get_device(self.device).is_cuda):
            self.step(esdf)
            return
        key = (esdf.ptr, esdf.size)
        if self._graph is None or self._graph_key != key:
            self.step(esdf)  # compile and load the modules outside the capture
            with wp.ScopedCapture(device=self.device) as cap:
                self.step(esdf)
            self._graph, self._graph_key = cap.graph, key
        wp.capture_launch(self._graph)

    # ---- the whole call ------------------------------------------------------------------
    def replan(self, mask, pos, vel, acc, t_ref, esdf, origins, *, use_graph: bool = False) -> LocalReplanResult:
        """Replan the drones with ``mask`` (B,) bool set (10 Hz tick, collision predicted
        on the current plan, or goal changed: the caller's OR of them). pos, vel, acc
        (B, 3) m, m/s, m/s^2 the drones' states; t_ref (B,) s the time on each guide that
        corresponds to now; esdf the fleet's flat truncated ESDF (wp.array, or numpy
        (B, nx, ny, nz)); origins (B, 3) m the maps' lower corners. Returns numpy copies."""
        dev, B = self.device, self.batch

        def put(dst, x, dtype=np.float32, shape=None):
            if isinstance(x, wp.array):
                wp.copy(dst, x)
            else:
                dst.assign(np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype), shape or dst.shape)))

        put(self.mask, np.asarray(mask).astype(np.int32), np.int32)
        put(self.pos, pos, shape=(B, 3))
        put(self.vel, vel, shape=(B, 3))
        put(self.acc, acc, shape=(B, 3))
        put(self.t_ref, t_ref)
        put(self.origins, origins, shape=(B, 3))
        if isinstance(esdf, np.ndarray):
            esdf = wp.array(np.ascontiguousarray(esdf, np.float32).reshape(-1), dtype=float, device=dev)
        esdf = esdf.reshape((esdf.size,))
        self._run_step(esdf, use_graph)
        status = self.status.numpy().copy()
        flagged = np.flatnonzero(status == NEEDS_GLOBAL)
        requested = np.zeros(B, bool)
        requested[flagged] = True
        if len(flagged):
            self._global_pass(esdf, flagged)
        return LocalReplanResult(self.ctrl.numpy().copy(), self.status.numpy().copy(), self.costs.numpy().copy(),
                                 self.clearance.numpy().copy(), self.final_code.numpy().copy(), requested,
                                 self.opt.iters_out.numpy().copy(), self.dt)

    # ---- CPU fallback: kinodynamic A* on the flagged drones' local maps --------------------
    def _global_pass(self, esdf, flagged):
        from rapid_kernels.types import GridSpec

        from .bspline_opt import fit_kino
        from .esdf_map import EsdfMap
        from .kinodynamic import KinodynamicAstar, KinoParams

        V = int(np.prod(self.shape))
        origins = self.origins.numpy().copy()
        pos, vel, acc = (x.numpy().copy() for x in (self.pos, self.vel, self.acc))
        t_ref = self.t_ref.numpy().copy()
        extent = np.asarray(self.shape, np.float64) * self.res
        m = 0.5 * self.res + self.cfg.d_min
        cap = self.detour.shape[1]
        D = self.detour.numpy().copy()
        ND = self.n_detour.numpy().copy()
        sel = np.zeros(self.batch, np.int32)
        kp = KinoParams.from_config(self.cfg)
        kp.max_expansions = min(kp.max_expansions, 4000)
        for b in flagged:
            vals = esdf[int(b) * V:(int(b) + 1) * V].numpy().copy().reshape(self.shape)
            emap = EsdfMap(vals, GridSpec(tuple(origins[b]), self.res, self.shape))
            # the un-stretched local target on the guide, inside the map, out of obstacles
            th = np.array([t_ref[b] + (self.n - 3) * self.dt])
            tgt = bs.evaluate_reference(self._ref_host[b], th, self.dt)[0][0, 0]
            tgt = np.clip(tgt, origins[b] + m, origins[b] + extent - m)
            goal = _safe_goal(emap, tgt, self.cfg.d_min + 0.2)
            v0 = vel[b]
            sp = np.linalg.norm(v0)
            if sp > kp.v_max:
                v0 = v0 * (kp.v_max / sp)
            kino = KinodynamicAstar(emap, kp).search(pos[b], goal, v0)
            if not kino.ok or kino.duration <= 0:
                continue
            Q = fit_kino(kino, self.dt, a0=acc[b])[:cap]
            if len(Q) < 4:
                continue
            D[b, :len(Q)] = Q
            ND[b] = len(Q)
            sel[b] = 1
        if sel.any():
            self.detour.assign(D)
            self.n_detour.assign(ND)
            self._sel.assign(sel)
            wp.launch(lo._reactivate_kernel, dim=self.batch, inputs=[self._sel, self.lambda_obs, self._row],
                      outputs=[self.par, self.active], device=self.device)
            # the same Algorithm 8 retries, on the detour
            for k in range(self.attempts + 1):
                self._attempt(esdf, self.detour, self.n_detour, self._t_zero, GLOBAL_REPLAN, k == self.attempts,
                              EMERGENCY_STOP)
        self._final_gate(esdf, NEEDS_GLOBAL, EMERGENCY_STOP)


def _safe_goal(emap, goal, want: float, steps: int = 20):
    """Move ``goal`` up the ESDF gradient until its distance reaches ``want`` m (a local
    target on the old reference may sit in the obstacle that blocked it)."""
    g = np.asarray(goal, np.float64).copy()
    for _ in range(steps):
        d, grad = emap.distance_gradient(g[None])
        if d[0] >= want:
            break
        nrm = np.linalg.norm(grad[0])
        if nrm < 1e-9:
            break
        g = g + grad[0] / nrm * min(0.3, want - d[0] + 0.05)
    return g


def horizon_ctrl(cfg: PlannerConfig | None = None) -> int:
    """Control points of one local plan for this config: round(T_h / dt) + 3."""
    cfg = cfg or PlannerConfig()
    return int(round(cfg.horizon_s / cfg.knot_dt)) + 3


__all__ = ["LocalReplanner", "LocalReplanResult", "STATUS_NAMES", "OK", "RETRY_1", "RETRY_2", "RETRY_3",
           "GLOBAL_REPLAN", "EMERGENCY_STOP", "SKIPPED", "NEEDS_GLOBAL", "horizon_ctrl"]
