"""B-spline refinement of a kinodynamic path (spec 2.1.3, eq. 9-13; Algorithm 4 lines
19-26; 7.2.2).

World frame ENU, SI units; the spline convention is rapid_kernels.bspline's (uniform
cubic, knot span dt = 0.1 s, control points q_0 .. q_M).

1. Fit: the kinodynamic path is sampled at K + 1 evenly spaced times over its duration
   T (K = ceil(T / dt), so the spline's duration K dt >= T: the path is slowed by
   T / (K dt) <= 1) and fitted by least squares (bspline.fit). The first and last three
   control points are then set exactly from the start state (p0, v0, a0) and the goal at
   rest: they stay fixed during the optimisation.
2. Optimise, with L-BFGS (scipy's L-BFGS-B algorithm for an unbounded problem, ported to
   one kernel thread: rapid_kernels.spline_cost.SplineCost.minimize; scipy itself is the
   reference, optimize(method="scipy")), the inner control points on

       J = w_s J_s + w_c lambda_obs J_c + w_d J_d                          (eq. 10)
       J_s = sum |q_{i+1} - 2 q_i + q_{i-1}|^2                              (eq. 11)
       J_c = sum max(0, d_thr - d(q_i))^2, d_thr = d_min + margin          (eq. 12)
       J_d = sum max(0, |dq_i/dt| - v_lim)^2 + sum max(0, |d2q_i/dt^2| - a_lim)^2
             + sum max(0, |d3q_i/dt^3| - j_lim)^2                           (eq. 13 + jerk)
             + sum max(0, a_z_min - (d2q_i/dt^2)_z)^2                       (thrust floor)
             + sum max(0, |j_k x f_k| / |f_k|^2 - tilt_lim)^2                  (tilt rate)

   d is the trilinear ESDF with its analytic gradient. The jerk term is ours: eq. 13 has
   none, but the gate checks jerk (30 m/s^3) and a fitted kinodynamic path (acceleration
   jumps between primitives) violates it. By the convex hull property the spline's
   velocity and acceleration never exceed the largest control-point differences, so
   v_lim, a_lim below the gate's limits leave the whole curve feasible; jerk is exact
   (constant per span). The thrust floor is ours too: a path that accelerates down
   harder than f_min / m - g (-5.3 m/s^2 at 5 N, 1.1 kg; we keep 1 m/s^2 of margin) needs
   less than the motors' minimum thrust, which the gate rejects (thrust_low); before it,
   a third of first attempts failed so. The tilt-rate term is ours as well: the gate's
   body rate is mostly the thrust direction's turn rate |j x f| / |f|^2, which eq. 13
   does not see; penalised at both ends of every span (bound 0.9 omega_max) it cut the
   first-attempt body-rate failures by about a fifth; the rest is the yaw rate of a
   heading that follows the velocity at low horizontal speed. L-BFGS is preconditioned by
   the smoothness term's Hessian (``opt_precondition`` mu: M = 2 w_s D2^T D2 + mu I, its
   inverse the first guess of the inverse Hessian; rapid_kernels.spline_cost): on the
   300 control points of a maze path plain L-BFGS stopped at its 200-iteration cap in most
   optimisations at costs 4-57x the optimum; preconditioned it stops by ftol in 30-110
   iterations at 1-4x, and the refinement takes half the time. L-BFGS stops at a relative cost decrease of
   ``opt_ftol`` (1e-4) per iteration: running on to 200 iterations cost 4x the time and
   passed the gate less often (0.86 vs 0.95 on 22 classes of four families).
   Clearance between control points is not guaranteed by eq. 12:
   the margin buys it and the gate checks it. The margin is capped so that d_min +
   margin stays 5 cm below the clearance of the path's start and goal: a threshold the
   fixed end control points cannot meet made the optimiser swerve away from the wall
   next to the start, and the swerve failed the body rate.
3. Gate (rapid_kernels.feasibility, fine sampling) and retry (Algorithm 4 line 26): on a
   velocity, acceleration, jerk, thrust or body-rate violation the optimised spline is
   first re-timed (``retime``: the same curve 1 / 0.85 slower, up to
   ``opt_retime_steps`` times, a gate check each, no new optimisation; a re-timing is
   kept once it passes with the quantity that failed within ``opt_retime_margin`` = 0.9 of
   its limit: the local replanner follows the global plan, and one left at 3.65 of 4
   rad/s gave it no room, and is returned only when nothing else passes; every pass
   within 5 % of a limit is checked again at 5x the sampling); if none passes,
   v_max *= 0.85 and the kinodynamic path is re-fitted slower (stretched by 1 / 0.85:
   acceleration falls by 0.85^2, jerk by 0.85^3) and optimised again; on a clearance
   violation the margin grows by 0.1 m and w_c doubles. At most ``opt_retries``
   re-optimisations; the result says whether the last attempt passed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from rapid_kernels import bspline as bs
from rapid_kernels.feasibility import (ACCELERATION, BODY_RATE, CLEARANCE, JERK, OK, STAT_NAMES, THRUST_HIGH,
                                       THRUST_LOW, VELOCITY, VIOLATION_NAMES, FeasibilityGate, GateResult, Limits)

from ..config import PlannerConfig
from .esdf_map import EsdfMap
from .kinodynamic import KinoResult


@dataclass
class OptParams:
    dt: float = 0.1
    w_smooth: float = 1.0
    w_collision: float = 20.0
    w_feasibility: float = 0.1
    lambda_obs: float = 1.0
    d_min: float = 0.5
    margin: float = 0.3
    v_lim: float = 7.2
    a_lim: float = 9.0
    j_lim: float = 27.0
    a_z_min: float = -math.inf   # lower bound on the vertical acceleration (thrust floor), m/s^2
    tilt_lim: float = math.inf   # bound on the thrust direction's turn rate (rad/s)
    max_iter: int = 200
    ftol: float = 1e-4
    precond: float = 0.0         # mu of the smoothness preconditioner (optimize); 0: plain L-BFGS


def sample_lambda_obs(rng: np.random.Generator, cfg: PlannerConfig | None = None) -> float:
    """lambda_obs ~ U(lambda_obs range) (7.2.2), drawn once per episode from its rng."""
    lo, hi = (cfg or PlannerConfig()).lambda_obs
    return float(rng.uniform(lo, hi))


def end_control_points(p, v, a, dt: float) -> np.ndarray:
    """The 3 control points (3, 3) that give position p, velocity v, acceleration a at the
    spline's first knot (the same three, last, give them at its last knot)."""
    p, v, a = (np.asarray(x, np.float64) for x in (p, v, a))
    q1 = p - a * dt * dt / 6.0
    s = a * dt * dt + 2.0 * q1
    delta = 2.0 * dt * v
    return np.stack([(s - delta) / 2.0, q1, (s + delta) / 2.0])


def cost_and_grad(Q: np.ndarray, free: slice, esdf: EsdfMap, P: OptParams):
    """(J, dJ/dQ (n, 3), parts dict) of eq. 10 at control points Q (n, 3). Only the rows
    in ``free`` enter the collision term (the fixed ends are not moved)."""
    g = np.zeros_like(Q)
    parts = {}
    # eq. 11: smoothness on second differences
    d2 = Q[2:] - 2 * Q[1:-1] + Q[:-2]
    parts["smooth"] = float((d2 * d2).sum())
    gs = np.zeros_like(Q)
    gs[2:] += 2 * d2
    gs[1:-1] -= 4 * d2
    gs[:-2] += 2 * d2
    g += P.w_smooth * gs
    # eq. 12: collision at the free control points
    q = Q[free]
    dist, grad = esdf.distance_gradient(q)
    r = np.maximum(0.0, P.d_min + P.margin - dist)
    parts["collision"] = float((r * r).sum())
    gc = np.zeros_like(Q)
    gc[free] = -2 * r[:, None] * grad
    wc = P.w_collision * P.lambda_obs
    g += wc * gc
    # eq. 13 (+ jerk): penalties on control-point velocity, acceleration, jerk
    feas = 0.0
    gf = np.zeros_like(Q)
    for order, lim in ((1, P.v_lim), (2, P.a_lim), (3, P.j_lim)):
        coef = {1: [-1.0, 1.0], 2: [1.0, -2.0, 1.0], 3: [-1.0, 3.0, -3.0, 1.0]}[order]
        n = len(Q) - order
        D = sum(c * Q[k:k + n] for k, c in enumerate(coef)) / P.dt ** order
        nrm = np.linalg.norm(D, axis=1)
        e = np.maximum(0.0, nrm - lim)
        feas += float((e * e).sum())
        dD = (2 * e / np.maximum(nrm, 1e-12))[:, None] * D / P.dt ** order
        if order == 2 and np.isfinite(P.a_z_min):
            # Thrust floor: a_z >= f_min / m - g at every acceleration control point (the
            # convex hull then holds it on the curve), or the gate fails it as thrust_low.
            ez = np.maximum(0.0, P.a_z_min - D[:, 2])
            feas += float((ez * ez).sum())
            dD[:, 2] -= 2 * ez / P.dt ** order
        for k, c in enumerate(coef):
            gf[k:k + n] += c * dD
    if np.isfinite(P.tilt_lim) and len(Q) >= 5:
        # Tilt rate |j x f^| / |f| (f = a + g z: the thrust direction turns at this rate, the
        # roll/pitch part of the gate's body rate) at both ends of every span: jerk is
        # constant in a span, acceleration linear between the knots' second differences.
        dt = P.dt
        A = (Q[:-2] - 2 * Q[1:-1] + Q[2:]) / dt ** 2                        # (n-2, 3) at the knots
        Jk = (-Q[:-3] + 3 * Q[1:-2] - 3 * Q[2:-1] + Q[3:]) / dt ** 3         # (n-3, 3) per span
        gA = np.zeros_like(A)
        gJ = np.zeros_like(Jk)
        for end in (0, 1):
            f = A[end:end + len(Jk)] + np.array([0.0, 0.0, 9.81])
            u = np.cross(Jk, f)
            nu = np.maximum(np.linalg.norm(u, axis=1), 1e-12)
            nf = np.maximum(np.linalg.norm(f, axis=1), 1e-6)
            w = nu / nf ** 2
            e = np.maximum(0.0, w - P.tilt_lim)
            feas += float((e * e).sum())
            uh = u / nu[:, None]
            dw_dJ = np.cross(f, uh) / nf[:, None] ** 2
            dw_df = np.cross(uh, Jk) / nf[:, None] ** 2 - 2 * (nu / nf ** 4)[:, None] * f
            gJ += (2 * e)[:, None] * dw_dJ
            gA[end:end + len(Jk)] += (2 * e)[:, None] * dw_df
        for k, c in enumerate((-1.0, 3.0, -3.0, 1.0)):
            gf[k:k + len(Jk)] += c * gJ / dt ** 3
        for k, c in enumerate((1.0, -2.0, 1.0)):
            gf[k:k + len(A)] += c * gA / dt ** 2
    parts["feasibility"] = feas
    g += P.w_feasibility * gf
    J = P.w_smooth * parts["smooth"] + wc * parts["collision"] + P.w_feasibility * feas
    return J, g, parts


def optimize(Q0: np.ndarray, esdf: EsdfMap, P: OptParams, method: str = "kernel"):
    """L-BFGS over the inner control points (the first and last 3 stay). Returns
    (Q (n, 3), scipy OptimizeResult with fun, nit, nfev, status, message).

    method "kernel": the whole optimisation in one launch (SplineCost.minimize: L-BFGS-B's
    unbounded algorithm ported to a float64 kernel thread; ~5x faster, no Python per
    evaluation); "scipy": scipy's L-BFGS-B on the same cost kernel, the reference it is
    tested against (same iterates up to rounding)."""
    from scipy.optimize import OptimizeResult, minimize  # scipy is a core dependency; import lazily
    from scipy.linalg import solve_triangular

    if method not in ("kernel", "scipy"):
        raise ValueError(f"optimize: method {method!r} is not 'kernel' or 'scipy'")
    n = len(Q0)
    free = slice(3, n - 3)
    if n <= 6:
        return Q0.copy(), None
    # The Warp kernel of cost_and_grad (rapid_kernels.spline_cost; ~18x faster on the CPU,
    # equal to 1e-11 relative, tested against it).
    cost = esdf.spline_cost()
    cost.set_params(P)
    if method == "kernel":
        Q, J, st, nit, nfev = cost.minimize(Q0, free, max_iter=int(P.max_iter), ftol=float(P.ftol), gtol=1e-8,
                                            memory=10, maxls=20, precond=float(P.precond))
        msg = ("CONVERGENCE: NORM OF PROJECTED GRADIENT <= PGTOL", "CONVERGENCE: RELATIVE REDUCTION OF F <= FACTR*EPSMCH",
               "STOP: TOTAL NO. OF ITERATIONS REACHED LIMIT", "ABNORMAL: LINE SEARCH FAILED")[st]
        # status and success as scipy's L-BFGS-B reports them; kernel_status: the LB_* code
        return Q, OptimizeResult(fun=J, nit=nit, nfev=nfev, status={0: 0, 1: 0, 2: 1, 3: 2}[st], message=msg,
                                 success=st in (0, 1), kernel_status=st)
    Q = Q0.copy()
    # Preconditioned: L-BFGS-B in x = L^T q, M = L L^T = 2 w_s D2^T D2 + mu I over the free
    # rows (dense here: this is the reference). Unpreconditioned: L = I.
    nf = n - 6
    if P.precond > 0:
        D2 = np.zeros((n - 2, n))
        for i in range(n - 2):
            D2[i, i:i + 3] = (1.0, -2.0, 1.0)
        L = np.linalg.cholesky(2.0 * P.w_smooth * (D2.T @ D2)[free, free] + P.precond * np.eye(nf))
    else:
        L = np.eye(nf)

    def fun(x):
        Q[free] = solve_triangular(L, x.reshape(nf, 3), lower=True, trans="T")
        J, g, _ = cost(Q, free)
        return J, solve_triangular(L, g[free], lower=True).reshape(-1)

    res = minimize(fun, (L.T @ Q0[free]).reshape(-1), jac=True, method="L-BFGS-B",
                   options={"maxiter": int(P.max_iter), "maxcor": 10, "gtol": 1e-8, "ftol": float(P.ftol)})
    Q[free] = solve_triangular(L, res.x.reshape(nf, 3), lower=True, trans="T")
    return Q, res


@dataclass
class BsplineResult:
    """ok: the last attempt passed the gate. ctrl (n, 3) m, dt s; gate: that attempt's
    GateResult (one candidate); attempts: list of (v_scale, margin, violation name)."""

    ok: bool
    ctrl: np.ndarray
    dt: float
    gate: GateResult | None
    lambda_obs: float
    attempts: list = field(default_factory=list)
    time_s: float = 0.0
    reason: str = ""

    @property
    def duration(self) -> float:
        return (len(self.ctrl) - 3) * self.dt

    def evaluate(self, t):
        """(p, v, a, j) (M, 3) at times t (M,) s."""
        return tuple(x[0] for x in bs.evaluate_reference(self.ctrl, np.atleast_1d(t), self.dt))


def fit_kino(kino: KinoResult, dt: float, *, a0=None, stretch: float = 1.0) -> np.ndarray:
    """Control points of the kinodynamic path slowed by ``stretch`` >= 1, ends exact."""
    T = kino.duration
    K = max(1, int(math.ceil(T * stretch / dt - 1e-9)))
    s = (K * dt) / T  # actual time scale: spline time = s * path time
    t = np.linspace(0.0, T, K + 1)
    p, v, a = kino.state_at(t)
    a_start = a[0] if a0 is None else np.asarray(a0, np.float64)
    Q = bs.fit(p, dt, start_vel=v[0] / s, start_acc=a_start / s ** 2, end_vel=np.zeros(3), end_acc=np.zeros(3))
    Q[:3] = end_control_points(p[0], v[0] / s, a_start / s ** 2, dt)
    Q[-3:] = end_control_points(p[-1], np.zeros(3), np.zeros(3), dt)
    return Q


def _within(stats, code: int, lim: Limits, share: float) -> bool:
    """The quantity violation ``code`` names, from gate stats (STAT_NAMES order), within
    ``share`` of its limit (thrust_low: above f_min / share)."""
    if code == THRUST_LOW:
        return float(stats[STAT_NAMES.index("min_thrust")]) >= lim.f_min / share
    bound = {VELOCITY: ("max_speed", lim.v_max), ACCELERATION: ("max_acc", lim.a_max), JERK: ("max_jerk", lim.j_max),
             THRUST_HIGH: ("max_thrust", lim.f_max), BODY_RATE: ("max_body_rate", lim.omega_max)}
    if code in bound:
        name, b = bound[code]
        return float(stats[STAT_NAMES.index(name)]) <= share * b
    return True



def retime(Q: np.ndarray, dt: float, stretch: float) -> np.ndarray:
    """Control points (K' + 3, 3) on the same knot span dt of the spline Q (n, 3) run
    ``stretch`` >= 1 times slower: the same curve (refitted at every new knot, ends exact),
    so its clearance is kept while speed falls by s, acceleration by s^2 and jerk by s^3
    (s = K' / (n - 3) >= stretch, the duration rounded up to whole knot spans)."""
    n = len(Q)
    K = max(1, int(math.ceil((n - 3) * stretch - 1e-9)))
    s = K / (n - 3)
    p, v, a, _ = bs.evaluate_reference(Q, np.linspace(0.0, (n - 3) * dt, K + 1), dt)
    p, v, a = p[0], v[0] / s, a[0] / s ** 2
    R = bs.fit(p, dt, start_vel=v[0], start_acc=a[0], end_vel=v[-1], end_acc=a[-1])
    R[:3] = end_control_points(p[0], v[0], a[0], dt)
    R[-3:] = end_control_points(p[-1], v[-1], a[-1], dt)
    return R


def refine(kino: KinoResult, esdf: EsdfMap, cfg: PlannerConfig | None = None, *, lambda_obs: float = 1.0,
           mass: float = 1.1, a0=None, device: str = "cpu", gate: FeasibilityGate | None = None) -> BsplineResult:
    """Fit, optimise, gate and retry (module docstring). Returns a BsplineResult; never
    raises for an infeasible case (ok is False and reason says why)."""
    t0 = time.perf_counter()
    cfg = cfg or PlannerConfig()
    dt = cfg.knot_dt
    if not kino.ok or kino.duration <= 0:
        return BsplineResult(False, np.zeros((0, 3)), dt, None, lambda_obs, reason=f"no kinodynamic path: {kino.reason}")
    limits = Limits(v_max=cfg.v_max, a_max=cfg.a_max, j_max=cfg.j_max, f_max=cfg.f_max, f_min=cfg.f_min, mass=mass,
                    omega_max=cfg.omega_max, d_min=cfg.d_min, heading_speed_min=cfg.heading_speed_min)
    gate = gate or FeasibilityGate(limits, device=device, samples_per_span=cfg.gate_samples_per_span)
    grids = esdf.gate_grids(gate.device)
    v_scale, margin, wc = 1.0, cfg.opt_clearance_margin, cfg.opt_w_collision
    # The collision threshold d_min + margin never exceeds the clearance of the path's own
    # ends (less 5 cm): a start 0.71 m from a wall under a 0.8 m threshold had the optimiser
    # bend the path away right after the fixed start control points, an S-bend at ~1 m/s
    # whose heading turned faster than the 4 rad/s body rate (office and maze classes).
    ends = kino.state_at(np.array([0.0, kino.duration]))[0]
    margin = float(np.clip(esdf.distance(ends).min() - cfg.d_min - 0.05, 0.0, margin))
    # Start no faster than the kinodynamic path allows, and slower when it exceeds the
    # optimiser's limits (v_lim = 0.9 v_max): the retries then have less to do.
    stretch = 1.0
    attempts = []
    Q, r = None, None
    marginal = None  # the first re-timing that passed the gate without the margin: the last resort
    fine = None      # the gate at 5x the sampling, built when first needed

    def check(C):
        """(code, gate result) of control points C; a pass is checked again at 5x the
        sampling, and that check decides: the gate's samples can straddle a peak above a
        limit (a forest and a jungle plan of the bench passed at 10 a span with body rates
        4.014 and 4.033 rad/s at 50), and the body rate's heading term switches on as the
        horizontal speed passes heading_speed_min, a peak a few ms wide that samples 10 ms
        apart can miss with every sample well below the limit (a ruins plan: 4.22 rad/s
        over 3 ms, 2.4 and 2.6 at the samples either side)."""
        nonlocal fine
        res = gate.check_bspline(C[None], dt, esdf=grids)
        c = int(res.code[0])
        if c == OK:
            fine = fine or FeasibilityGate(gate.limits, device=gate.device, samples_per_span=5 * gate.samples_per_span,
                                           clearance_substeps=gate.clearance_substeps)
            res = fine.check_bspline(C[None], dt, esdf=grids)
            c = int(res.code[0])
        return c, res
    for attempt in range(cfg.opt_retries + 1):
        P = OptParams(dt=dt, w_smooth=cfg.opt_w_smooth, w_collision=wc, w_feasibility=cfg.opt_w_feasibility,
                      lambda_obs=lambda_obs, d_min=cfg.d_min, margin=margin, v_lim=0.9 * cfg.v_max * v_scale,
                      a_lim=0.9 * cfg.a_max, j_lim=0.9 * cfg.j_max, max_iter=cfg.opt_max_iter, ftol=cfg.opt_ftol,
                      a_z_min=cfg.f_min / mass - 9.81 + 1.0, tilt_lim=0.9 * cfg.omega_max,
                      precond=cfg.opt_precondition)
        Q0 = fit_kino(kino, dt, a0=a0, stretch=stretch)
        Q, _ = optimize(Q0, esdf, P)
        code, r = check(Q)
        attempts.append((v_scale, margin, VIOLATION_NAMES[code]))
        if code == OK:
            return BsplineResult(True, Q, dt, r, lambda_obs, attempts, time.perf_counter() - t0, "feasible")
        if code != CLEARANCE and cfg.opt_retime_steps > 0:
            # Time reallocation first (Algorithm 4 line 26): the optimised curve, slower, with
            # no new optimisation; its clearance is the one the gate just passed up to here.
            for k in range(1, cfg.opt_retime_steps + 1):
                R = retime(Q, dt, cfg.opt_retry_factor ** -k)
                c2, rr = check(R)  # at the limit, checked at 5x the sampling too
                if c2 == OK and not _within(rr.stats[0], code, gate.limits, cfg.opt_retime_margin):
                    marginal = marginal or (R, rr, len(attempts) + 1)
                    c2 = code  # feasible, but still at the limit it broke: one more step
                attempts.append((v_scale * cfg.opt_retry_factor ** k, margin, "retimed: " + VIOLATION_NAMES[c2]))
                if c2 == OK:
                    return BsplineResult(True, R, dt, rr, lambda_obs, attempts, time.perf_counter() - t0,
                                         "feasible (retimed)")
                if c2 == CLEARANCE:
                    break
        if code == CLEARANCE:
            margin += 0.1
            wc *= 2.0
        else:
            v_scale *= cfg.opt_retry_factor
            stretch /= cfg.opt_retry_factor
    if marginal is not None:
        R, rr, k = marginal
        attempts[k - 1] = attempts[k - 1][:2] + ("retimed: ok, at the limit",)
        return BsplineResult(True, R, dt, rr, lambda_obs, attempts, time.perf_counter() - t0,
                             "feasible (retimed, within the limits but not the margin)")
    return BsplineResult(False, Q, dt, r, lambda_obs, attempts, time.perf_counter() - t0,
                         f"infeasible after {len(attempts)} attempts: {attempts[-1][2]} at t = {float(r.time[0]):.2f} s")
