"""Batched local B-spline optimisation on rolling local ESDFs (spec 2.1.4, eq. 10-13;
Algorithm 8 retry policy on the device).

B drones, each with its own local map: the fleet's truncated ESDF in one flat float32
array (B * nx * ny * nz, metres, C order, z fastest; map b's voxel (i, j, k) centre at
``origins[b] + ((i, j, k) + 0.5) * res``; rapid_app.mapping.local_map.LocalMapFleet).
Distance and gradient between centres are the trilinear interpolant of
``rapid_kernels.query.trilinear``. World frame ENU, SI units.

Each drone's local plan is a uniform cubic B-spline of ``n`` control points q_0 .. q_{n-1}
(knot span dt, ``rapid_kernels.bspline`` convention, domain [0, (n - 3) dt]: the receding
horizon). The first three control points fix the drone's state (p, v, a) at t = 0 and
never move; q_3 .. q_{n-1} are free. Per drone the cost is

    J = w_s J_s + w_c J_c + w_d J_d + w_e J_e + w_ev J_ev
    J_s  = sum_i |q_{i+3} - 3 q_{i+2} + 3 q_{i+1} - q_i|^2          control-point jerk (m^2)
    J_c  = sum_{i >= 3} max(0, d_thr - d(q_i))^2                      eq. 12 (m^2)
    J_d  = sum max(0, |dq| - v_lim dt)^2 + sum max(0, |d2q| - a_lim dt^2)^2
           + sum max(0, |d3q| - j_lim dt^3)^2                         eq. 13 + jerk (m^2)
    J_e  = |p(T) - p_target|^2,  p(T) = (q_{n-3} + 4 q_{n-2} + q_{n-1}) / 6   soft end point
    J_ev = |v(T) - v_target|^2,  v(T) = (q_{n-1} - q_{n-3}) / (2 dt)

J_d is eq. 13 times dt^(2k) for the k-th difference (control-point units, m^2): in
eq. 13's physical units at dt = 0.1 s a violated jerk term is 10^6 times stiffer than
the collision term, and a fixed-budget optimiser stalls on that (scipy's L-BFGS-B too:
its first line search fails on a straight guess through a pillar). J_s uses third differences (Fast-Planner's local smoothness, the brief's "jerk-squared of
control points") where eq. 11 has second ones; the jerk limit term is ours (the gate
checks 30 m/s^3). w_c = w_collision * lambda_obs of that drone (7.2.2). Every weight and
limit is per drone (one row of ``par``, columns ``PAR_*``) so the retry policy can change
them per drone on the device.

The optimiser is L-BFGS (memory m, Armijo backtracking) with a fixed iteration budget,
one thread per drone: the whole optimisation is one launch, with no host round trip, so
a replan step built from these kernels is capturable in a CUDA graph. Scratch is
preallocated and laid out (point, drone) so neighbouring threads touch neighbouring
addresses. A thread per drone leaves a 1024-drone launch with few threads, but each
iteration is ~100 vector operations and n trilinear lookups; the lookups, not arithmetic,
bound it.

Also here (the replan loop's device side, used by rapid_app.planning.local):
``guess`` builds the initial control points from a guide spline shifted in time,
``decide`` applies the gate's verdict (accept or change the drone's parameters by
violation type), ``emergency_stop`` writes a decelerate-at-a_max plan, and
``GateBuffers`` runs the feasibility gate's kernel on preallocated outputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .bspline import eval_at
from .query import trilinear

wp.set_module_options({"enable_backward": False})

# Columns of the per-drone parameter rows ``par`` (B, NPAR) float32.
PAR_WC, PAR_WS, PAR_WD, PAR_WE, PAR_WEV, PAR_VLIM, PAR_ALIM, PAR_JLIM, PAR_DTHR, PAR_VSCALE = range(10)
NPAR = 10
# Cost columns (B, NCOST): smoothness, collision, dynamics, end point (J_e + w_ev/w_e J_ev
# weighted), total; smoothness/collision/dynamics/end are the unweighted J_s, J_c, J_d and
# w_e J_e + w_ev J_ev.
COST_NAMES = ("smoothness", "collision", "dynamics", "endpoint", "total")
NCOST = 5
N_FIXED = 3  # control points fixed by the start state

# Replan status codes (rapid_app.planning.local): OK and RETRY_k come from attempt k.
OK, RETRY_1, RETRY_2, RETRY_3, GLOBAL_REPLAN, EMERGENCY_STOP, SKIPPED, PENDING, NEEDS_GLOBAL = range(9)
STATUS_NAMES = ("ok", "retry_1", "retry_2", "retry_3", "global_replan", "emergency_stop", "skipped", "pending",
                "needs_global")
_NONE = 2**31 - 1  # the gate's "no violation" (feasibility._NONE)
_BIG = 1.0e9


@dataclass(frozen=True)
class LocalOptParams:
    """Scalars of the optimiser and defaults of the per-drone rows (SI units).

    w_collision is multiplied by each drone's lambda_obs. v_lim, a_lim, j_lim are the
    control-point limits (set them below the gate's: 0.9 x, the convex hull property makes
    control-point velocity and acceleration bound the curve's). d_thr: eq. 12's threshold,
    d_min + margin. ``outside``: the distance the optimiser reads outside a map (the
    truncation: unknown space beyond the local map neither attracts nor repels; the gate
    reads -1 there, so plans must stay inside)."""

    dt: float = 0.1
    w_smooth: float = 10.0
    w_collision: float = 20.0
    w_feasibility: float = 300.0
    w_end: float = 0.5
    w_end_vel: float = 0.1
    v_lim: float = 7.2
    a_lim: float = 9.0
    j_lim: float = 27.0
    d_thr: float = 0.8
    outside: float = 2.0
    iterations: int = 200
    memory: int = 6
    line_search: int = 10
    armijo: float = 1.0e-4
    first_step: float = 0.2  # m: length of the first (steepest-descent) step
    gtol: float = 1.0e-6
    precond: float = 0.0  # mu of the quadratic-part preconditioner (_pc_band); 0: plain L-BFGS
    # a history pair is kept when s.y > curvature_min (the curvature condition). Then every
    # update keeps H positive definite and each direction is a descent one; the restart from
    # -M^-1 g is for rounding. Tests set it negative to keep negative-curvature pairs and
    # so reach the restart.
    curvature_min: float = 1.0e-12
    # Approximate Armijo (Hager & Zhang 2005, the approximate Wolfe conditions): where the
    # trial cost is within f_eps |f| of the current one, float32 rounding can hide the
    # decrease, so the step is taken when its slope passes phi'(t) <= (2 armijo - 1) phi'(0),
    # which is Armijo exactly on a quadratic. Without it an ill-conditioned quadratic (the
    # smoothness term's condition number is ~2e4) stalls 1e-5 to 1e-3 above its minimum.
    # 0 turns it off.
    f_eps: float = 1.0e-5

    def row(self, lambda_obs: float = 1.0) -> np.ndarray:
        """The default parameter row (NPAR,) for a drone with this lambda_obs."""
        r = np.zeros(NPAR, np.float32)
        r[PAR_WC] = self.w_collision * lambda_obs
        r[PAR_WS] = self.w_smooth
        r[PAR_WD] = self.w_feasibility
        r[PAR_WE] = self.w_end
        r[PAR_WEV] = self.w_end_vel
        r[PAR_VLIM] = self.v_lim
        r[PAR_ALIM] = self.a_lim
        r[PAR_JLIM] = self.j_lim
        r[PAR_DTHR] = self.d_thr
        r[PAR_VSCALE] = 1.0
        return r


@wp.struct
class _Opt:
    dt: float
    outside: float
    iterations: int
    memory: int
    line_search: int
    armijo: float
    first_step: float
    gtol: float
    precond: float
    curvature_min: float
    f_eps: float


def _opt_struct(p: LocalOptParams) -> _Opt:
    s = _Opt()
    s.dt = float(p.dt)
    s.outside = float(p.outside)
    s.iterations = int(p.iterations)
    s.memory = int(p.memory)
    s.line_search = int(p.line_search)
    s.armijo = float(p.armijo)
    s.first_step = float(p.first_step)
    s.gtol = float(p.gtol)
    s.precond = float(p.precond)
    s.curvature_min = float(p.curvature_min)
    s.f_eps = float(p.f_eps)
    return s


@wp.func
def _hinge_grad(D: wp.vec3, scale: float, lim: float):
    # max(0, |D| scale - lim)^2 and its gradient with respect to D.
    nrm = wp.length(D)
    e = nrm * scale - lim
    if e <= 0.0:
        return 0.0, wp.vec3(0.0, 0.0, 0.0)
    return e * e, D * (2.0 * e * scale / wp.max(nrm, 1.0e-12))


@wp.func
def _cost_grad(
    X: wp.array2d(dtype=wp.vec3), G: wp.array2d(dtype=wp.vec3), b: int, n: int,
    par: wp.array2d(dtype=float), target: wp.vec3, target_v: wp.vec3,
    esdf: wp.array(dtype=float), origin: wp.vec3, res: float, dims: wp.vec3i, opt: _Opt,
):
    # Cost parts of drone b at control points X[:, b] (point-major layout); writes dJ/dq
    # into G[:, b] (zero on the fixed points). Returns (total, J_s, J_c, J_d, end term).
    dt = opt.dt
    ws = par[b, PAR_WS]
    wc = par[b, PAR_WC]
    wd = par[b, PAR_WD]
    we = par[b, PAR_WE]
    wev = par[b, PAR_WEV]
    vlim = par[b, PAR_VLIM]
    alim = par[b, PAR_ALIM]
    jlim = par[b, PAR_JLIM]
    dthr = par[b, PAR_DTHR]
    zero = wp.vec3(0.0, 0.0, 0.0)
    for i in range(n):
        G[i, b] = zero
    js = float(0.0)
    jc = float(0.0)
    jd = float(0.0)
    # velocity: first differences
    for i in range(n - 1):
        D = X[i + 1, b] - X[i, b]
        h, dh = _hinge_grad(D, 1.0, vlim * dt)
        jd += h
        G[i + 1, b] = G[i + 1, b] + dh * wd
        G[i, b] = G[i, b] - dh * wd
    # acceleration: second differences
    for i in range(n - 2):
        D = X[i + 2, b] - X[i + 1, b] * 2.0 + X[i, b]
        h, dh = _hinge_grad(D, 1.0, alim * dt * dt)
        jd += h
        G[i + 2, b] = G[i + 2, b] + dh * wd
        G[i + 1, b] = G[i + 1, b] - dh * (2.0 * wd)
        G[i, b] = G[i, b] + dh * wd
    # jerk: third differences, both the smoothness and the limit term
    for i in range(n - 3):
        D = X[i + 3, b] - X[i + 2, b] * 3.0 + X[i + 1, b] * 3.0 - X[i, b]
        h, dh = _hinge_grad(D, 1.0, jlim * dt * dt * dt)
        jd += h
        js += wp.dot(D, D)
        g = D * (2.0 * ws) + dh * wd
        G[i + 3, b] = G[i + 3, b] + g
        G[i + 2, b] = G[i + 2, b] - g * 3.0
        G[i + 1, b] = G[i + 1, b] + g * 3.0
        G[i, b] = G[i, b] - g
    # collision (eq. 12) at the free control points, analytic trilinear gradient
    for i in range(N_FIXED, n):
        d, gd = trilinear(esdf, b, origin, res, dims, X[i, b], opt.outside)
        r = dthr - d
        if r > 0.0:
            jc += r * r
            G[i, b] = G[i, b] - gd * (2.0 * r * wc)
    # soft end point and end velocity towards the local target
    pe = (X[n - 3, b] + X[n - 2, b] * 4.0 + X[n - 1, b]) / 6.0 - target
    ve = (X[n - 1, b] - X[n - 3, b]) / (2.0 * dt) - target_v
    je = we * wp.dot(pe, pe) + wev * wp.dot(ve, ve)
    gp = pe * (2.0 * we / 6.0)
    gv = ve * (2.0 * wev / (2.0 * dt))
    G[n - 3, b] = G[n - 3, b] + gp - gv
    G[n - 2, b] = G[n - 2, b] + gp * 4.0
    G[n - 1, b] = G[n - 1, b] + gp + gv
    for i in range(N_FIXED):
        G[i, b] = zero
    total = ws * js + wc * jc + wd * jd + je
    return total, js, jc, jd, je


# ---- the quadratic-part preconditioner ---------------------------------------------------
# The smoothness term's Hessian 2 w_s D3^T D3 has a condition number that grows as n^6 and
# plain L-BFGS (first guess gamma I) spends most of its fixed budget on it. With mu > 0 the
# guess is gamma M^-1, M = the exact Hessian of the quadratic terms (2 w_s D3^T D3 and the
# end-point terms) + mu I over the free rows: band width 3, factored once per launch, an
# O(n) solve per use. L-BFGS in x = L^T q (spline_cost._pc_factor), except that the first
# step and a restart are first_step long in q (|M^-1 g|), not in x.
@wp.func
def _d3c(o: int) -> float:
    # Coefficient of q_{k+o} in the third difference q_{k+3} - 3 q_{k+2} + 3 q_{k+1} - q_k.
    if o == 0:
        return -1.0
    if o == 1:
        return 3.0
    if o == 2:
        return -3.0
    return 1.0


@wp.func
def _endp(o: int) -> float:
    # p(T) weights of q_{n-3+o}, times 6.
    if o == 1:
        return 4.0
    return 1.0


@wp.func
def _endv(o: int) -> float:
    # v(T) weights of q_{n-3+o}, times 2 dt.
    if o == 0:
        return -1.0
    if o == 2:
        return 1.0
    return 0.0


@wp.func
def _m_entry(n: int, i: int, j: int, ws: float, we: float, wev: float, dt: float, mu: float) -> float:
    # M[i, j] for |i - j| <= 3, both free (absolute control-point indices).
    s = float(0.0)
    lo = wp.max(wp.max(i, j) - 3, 0)
    hi = wp.min(wp.min(i, j), n - 4)
    for k in range(lo, hi + 1):
        s += _d3c(i - k) * _d3c(j - k)
    s = 2.0 * ws * s
    if i >= n - 3 and j >= n - 3:
        s += 2.0 * we * _endp(i - (n - 3)) * _endp(j - (n - 3)) / 36.0
        s += 2.0 * wev * _endv(i - (n - 3)) * _endv(j - (n - 3)) / (4.0 * dt * dt)
    if i == j:
        s += mu
    return s


PC_MAX = 64  # control points the preconditioner's band factor holds (a local matrix)
_band = wp.types.matrix(shape=(4, PC_MAX), dtype=float)


@wp.func
def _pc_band(n: int, ws: float, we: float, wev: float, dt: float, mu: float) -> _band:
    # Banded Cholesky M = L L^T over the free rows: L[o, i] = L_{i, i - o}, o = 0..3 (zero
    # where i - o is fixed). Local memory only, so both layouts' kernels can call it.
    L = _band()
    for i in range(N_FIXED, n):
        for o in range(3, 0, -1):
            j = i - o
            if j >= N_FIXED:
                v = _m_entry(n, i, j, ws, we, wev, dt, mu)
                for k in range(wp.max(i - 3, N_FIXED), j):
                    v -= L[i - k, i] * L[j - k, j]
                L[o, i] = v / L[0, j]
        d = _m_entry(n, i, i, ws, we, wev, dt, mu)
        for o in range(1, 4):
            d -= L[o, i] * L[o, i]
        L[0, i] = wp.sqrt(wp.max(d, 1.0e-20))
    return L


@wp.func
def _pc_solve(L: _band, b: int, n: int, D: wp.array2d(dtype=wp.vec3)):
    # D[free, b] <- M^-1 D[free, b] (each axis) by the factor of _pc_band.
    for i in range(N_FIXED, n):
        v = D[i, b]
        for o in range(1, 4):
            if i - o >= N_FIXED:
                v = v - D[i - o, b] * L[o, i]
        D[i, b] = v / L[0, i]
    for ii in range(N_FIXED, n):
        i = n - 1 - (ii - N_FIXED)
        v = D[i, b]
        for o in range(1, 4):
            if i + o < n:
                v = v - D[i + o, b] * L[o, i + o]
        D[i, b] = v / L[0, i]


@wp.func
def _dot_free(A: wp.array2d(dtype=wp.vec3), C: wp.array2d(dtype=wp.vec3), b: int, n: int) -> float:
    s = float(0.0)
    for i in range(N_FIXED, n):
        s += wp.dot(A[i, b], C[i, b])
    return s


@wp.func
def _dot_hist(H: wp.array3d(dtype=wp.vec3), h: int, C: wp.array2d(dtype=wp.vec3), b: int, n: int) -> float:
    s = float(0.0)
    for i in range(N_FIXED, n):
        s += wp.dot(H[h, i, b], C[i, b])
    return s


@wp.func
def _load(ctrl_in: wp.array2d(dtype=wp.vec3), b: int, n: int, X: wp.array2d(dtype=wp.vec3)):
    # Drone b's control points into the point-major scratch X[:, b].
    for i in range(n):
        X[i, b] = ctrl_in[b, i]


@wp.func
def _store_costs(js: float, jc: float, jd: float, je: float, f: float, b: int, cost_out: wp.array2d(dtype=float)):
    # Drone b's cost row in COST_NAMES order.
    cost_out[b, 0] = js
    cost_out[b, 1] = jc
    cost_out[b, 2] = jd
    cost_out[b, 3] = je
    cost_out[b, 4] = f


@wp.kernel
def _cost_grad_kernel(
    # Model:
    esdf: wp.array(dtype=float),
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    opt: _Opt,
    # Data in:
    ctrl_in: wp.array2d(dtype=wp.vec3),
    par_in: wp.array2d(dtype=float),
    target_in: wp.array(dtype=wp.vec3),
    target_v_in: wp.array(dtype=wp.vec3),
    X: wp.array2d(dtype=wp.vec3),
    # Out:
    grad_out: wp.array2d(dtype=wp.vec3),
    G: wp.array2d(dtype=wp.vec3),
    cost_out: wp.array2d(dtype=float),
):
    # One thread per drone: the cost and gradient alone (tests compare with the reference).
    b = wp.tid()
    n = ctrl_in.shape[1]
    _load(ctrl_in, b, n, X)
    f, js, jc, jd, je = _cost_grad(X, G, b, n, par_in, target_in[b], target_v_in[b], esdf, origins[b], res, dims, opt)
    for i in range(n):
        grad_out[b, i] = G[i, b]
    _store_costs(js, jc, jd, je, f, b, cost_out)


@wp.kernel
def _lbfgs_kernel(
    # Model:
    esdf: wp.array(dtype=float),
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    opt: _Opt,
    # Data in:
    active_in: wp.array(dtype=wp.int32),
    ctrl_in: wp.array2d(dtype=wp.vec3),
    par_in: wp.array2d(dtype=float),
    target_in: wp.array(dtype=wp.vec3),
    target_v_in: wp.array(dtype=wp.vec3),
    # Scratch (point-major: [point, drone]; history [slot, point, drone]):
    X: wp.array2d(dtype=wp.vec3),
    G: wp.array2d(dtype=wp.vec3),
    Xt: wp.array2d(dtype=wp.vec3),
    Gt: wp.array2d(dtype=wp.vec3),
    Dir: wp.array2d(dtype=wp.vec3),
    S: wp.array3d(dtype=wp.vec3),
    Y: wp.array3d(dtype=wp.vec3),
    rho: wp.array2d(dtype=float),
    alpha: wp.array2d(dtype=float),
    # Out:
    ctrl_out: wp.array2d(dtype=wp.vec3),
    cost_out: wp.array2d(dtype=float),
    iters_out: wp.array(dtype=wp.int32),
):
    # One thread per drone runs the whole L-BFGS; inactive drones return at once.
    b = wp.tid()
    if active_in[b] == 0:
        return
    n = ctrl_in.shape[1]
    m = opt.memory
    tgt = target_in[b]
    tgv = target_v_in[b]
    org = origins[b]
    _load(ctrl_in, b, n, X)
    f, js, jc, jd, je = _cost_grad(X, G, b, n, par_in, tgt, tgv, esdf, org, res, dims, opt)
    pc = opt.precond > 0.0
    PB = _band()
    if pc:
        PB = _pc_band(n, par_in[b, PAR_WS], par_in[b, PAR_WE], par_in[b, PAR_WEV], opt.dt, opt.precond)
    ymy = float(1.0)  # y^T M^-1 y of the newest pair (preconditioned)
    nh = int(0)     # history pairs held
    head = int(0)   # slot the next pair goes to
    it = int(0)
    while it < opt.iterations:
        gg = _dot_free(G, G, b, n)
        if gg <= opt.gtol * opt.gtol:
            break
        # two-loop recursion: Dir = -H G
        for i in range(n):
            Dir[i, b] = -G[i, b]
        for j in range(nh):
            h = (head - 1 - j + m) % m
            a = rho[h, b] * _dot_hist(S, h, Dir, b, n)
            alpha[h, b] = a
            for i in range(N_FIXED, n):
                Dir[i, b] = Dir[i, b] - Y[h, i, b] * a
        scale = float(0.0)
        if pc:
            _pc_solve(PB, b, n, Dir)
        if nh > 0:
            h0 = (head - 1 + m) % m
            yy = ymy
            if not pc:
                yy = float(0.0)
                for i in range(N_FIXED, n):
                    yy += wp.dot(Y[h0, i, b], Y[h0, i, b])
            scale = 1.0 / (rho[h0, b] * wp.max(yy, 1.0e-30))
        else:
            scale = opt.first_step / wp.sqrt(wp.max(_dot_free(Dir, Dir, b, n), 1.0e-30))
        for i in range(N_FIXED, n):
            Dir[i, b] = Dir[i, b] * scale
        for jj in range(nh):
            j = nh - 1 - jj
            h = (head - 1 - j + m) % m
            beta = rho[h, b] * _dot_hist(Y, h, Dir, b, n)
            for i in range(N_FIXED, n):
                Dir[i, b] = Dir[i, b] + S[h, i, b] * (alpha[h, b] - beta)
        gd = _dot_free(G, Dir, b, n)
        if gd >= 0.0:
            # not a descent direction (curvature broke down at a kink): restart from -M^-1 G (-G unpreconditioned)
            nh = 0
            for i in range(N_FIXED, n):
                Dir[i, b] = -G[i, b]
            if pc:
                _pc_solve(PB, b, n, Dir)
            s0 = opt.first_step / wp.sqrt(wp.max(_dot_free(Dir, Dir, b, n), 1.0e-30))
            for i in range(N_FIXED, n):
                Dir[i, b] = Dir[i, b] * s0
            gd = -gg * s0
            if pc:
                gd = _dot_free(G, Dir, b, n)
        # Armijo backtracking
        t = float(1.0)
        ok = int(0)
        ft = float(0.0)
        for ls in range(opt.line_search):
            for i in range(n):
                Xt[i, b] = X[i, b] + Dir[i, b] * t
            ft, js_t, jc_t, jd_t, je_t = _cost_grad(Xt, Gt, b, n, par_in, tgt, tgv, esdf, org, res, dims, opt)
            if ft <= f + opt.armijo * t * gd:
                ok = 1
            elif wp.abs(ft - f) <= opt.f_eps * wp.abs(f):
                # the decrease is at rounding level: read the slope (LocalOptParams.f_eps)
                if _dot_free(Gt, Dir, b, n) <= (2.0 * opt.armijo - 1.0) * gd:
                    ok = 1
            if ok == 1:
                js = js_t
                jc = jc_t
                jd = jd_t
                je = je_t
                break
            t = t * 0.5
        if ok == 0:
            break  # no decrease along the direction: as good as this budget gets
        # history pair (s, y); skipped when the curvature condition fails (then slot head,
        # the oldest pair when the memory is full, must keep its s and y)
        sy = float(0.0)
        for i in range(N_FIXED, n):
            sy += wp.dot(Xt[i, b] - X[i, b], Gt[i, b] - G[i, b])
        if sy > opt.curvature_min:
            for i in range(N_FIXED, n):
                S[head, i, b] = Xt[i, b] - X[i, b]
                Y[head, i, b] = Gt[i, b] - G[i, b]
            rho[head, b] = 1.0 / sy
            if pc:  # Dir is free until the next direction
                for i in range(N_FIXED, n):
                    Dir[i, b] = Y[head, i, b]
                _pc_solve(PB, b, n, Dir)
                ymy = _dot_hist(Y, head, Dir, b, n)
            head = (head + 1) % m
            nh = wp.min(nh + 1, m)
        for i in range(n):
            X[i, b] = Xt[i, b]
            G[i, b] = Gt[i, b]
        f = ft
        it += 1
    for i in range(n):
        ctrl_out[b, i] = X[i, b]
    _store_costs(js, jc, jd, je, f, b, cost_out)
    iters_out[b] = it


class LocalOptimizer:
    """Batched local B-spline optimiser for ``batch`` drones of ``n_ctrl`` control points,
    on maps of ``map_shape`` voxels at ``resolution`` m, on one device.

    Owns its scratch and outputs (allocated once): ``ctrl_out`` (B, n) vec3 m,
    ``cost_out`` (B, NCOST) float32 (COST_NAMES), ``iters_out`` (B,) int32. ``launch``
    only enqueues kernels (graph-capturable); ``optimize`` is the numpy convenience.
    """

    def __init__(self, batch: int, n_ctrl: int, *, map_shape, resolution: float, params: LocalOptParams | None = None,
                 device: str = "cpu", method: str = "auto"):
        if method not in ("auto", "thread", "block"):
            raise ValueError(f"LocalOptimizer: method {method!r} is not 'auto', 'thread' or 'block'")
        if method == "auto":  # a block a drone where latency must be hidden; the CPU runs threads faster
            method = "block" if wp.get_device(device).is_cuda else "thread"
        self.method = method
        if n_ctrl < N_FIXED + 2:
            raise ValueError(f"LocalOptimizer: n_ctrl {n_ctrl} must be >= {N_FIXED + 2} (3 fixed + free points)")
        self.batch = int(batch)
        self.n = int(n_ctrl)
        self.shape = tuple(int(s) for s in map_shape)
        self.dims = wp.vec3i(*self.shape)
        self.res = float(resolution)
        self.params = params or LocalOptParams()
        if self.params.memory < 1 or self.params.iterations < 0:
            raise ValueError("LocalOptimizer: memory must be >= 1 and iterations >= 0")
        if not self.params.precond >= 0.0:
            raise ValueError(f"LocalOptimizer: precond must be >= 0, got {self.params.precond}")
        if self.params.precond > 0.0 and self.n > PC_MAX:
            raise ValueError(f"LocalOptimizer: n_ctrl {self.n} > {PC_MAX} with precond > 0 (the band factor and a "
                             f"block lane's row of M^-1 hold {PC_MAX} points; use precond=0)")
        self.device = device
        B, n, m = self.batch, self.n, self.params.memory
        self._opt = _opt_struct(self.params)
        v3 = wp.vec3
        if method == "thread":  # the thread kernel's scratch (the block one keeps it in registers)
            self._X, self._G, self._Xt, self._Gt, self._D = (wp.zeros((n, B), dtype=v3, device=device)
                                                             for _ in range(5))
            self._S = wp.zeros((m, n, B), dtype=v3, device=device)
            self._Y = wp.zeros((m, n, B), dtype=v3, device=device)
            self._rho = wp.zeros((m, B), dtype=float, device=device)
            self._alpha = wp.zeros((m, B), dtype=float, device=device)
        self.ctrl_out = wp.zeros((B, n), dtype=v3, device=device)
        self.cost_out = wp.zeros((B, NCOST), dtype=float, device=device)
        self.iters_out = wp.zeros(B, dtype=wp.int32, device=device)
        self._grad = wp.zeros((B, n), dtype=v3, device=device)
        if method == "block":
            from . import local_opt_block as lob

            if m > lob.MAX_MEMORY:
                raise ValueError(f"LocalOptimizer: memory {m} > {lob.MAX_MEMORY}, the block method's most")
            self._lanes = lob.block_dim(n)

    def _check_map(self, esdf, origins):
        want = self.batch * int(np.prod(self.shape))
        if esdf.size != want:
            raise ValueError(f"LocalOptimizer: ESDF has {esdf.size} values, expected {self.batch} maps of {self.shape}")
        if origins.shape[0] != self.batch:
            raise ValueError(f"LocalOptimizer: {origins.shape[0]} origins for {self.batch} maps")

    def launch(self, esdf: wp.array, origins: wp.array, ctrl_in: wp.array, par: wp.array, target: wp.array,
               target_v: wp.array, active: wp.array, *, out: wp.array | None = None):
        """Enqueue the optimisation of the active drones (device arrays: esdf flat float,
        origins (B,) vec3, ctrl_in (B, n) vec3 initial guess, par (B, NPAR), target and
        target_v (B,) vec3, active (B,) int32). Results in ``out`` (default ctrl_out);
        inactive drones' rows are left as they were."""
        self._check_map(esdf, origins)
        out = self.ctrl_out if out is None else out
        if self.method == "block":
            from . import local_opt_block as lob

            with lob.cpu_blocks(self.device):
                wp.launch_tiled(lob._lbfgs_block_kernel, dim=self.batch, block_dim=self._lanes,
                                inputs=[esdf.reshape((esdf.size,)), origins, self.res, self.dims, self._opt, active,
                                        ctrl_in, par, target, target_v],
                                outputs=[out, self.cost_out, self.iters_out], device=self.device)
            return out
        wp.launch(_lbfgs_kernel, dim=self.batch,
                  inputs=[esdf.reshape((esdf.size,)), origins, self.res, self.dims, self._opt, active, ctrl_in, par,
                          target, target_v, self._X, self._G, self._Xt, self._Gt, self._D, self._S, self._Y,
                          self._rho, self._alpha],
                  outputs=[out, self.cost_out, self.iters_out], device=self.device)
        return out

    # ---- numpy conveniences (tests, offline use) -------------------------------------------
    def _upload(self, esdf, origins, ctrl, par, target, target_v):
        dev = self.device
        if isinstance(esdf, np.ndarray):
            esdf = wp.array(np.ascontiguousarray(esdf, np.float32).reshape(-1), dtype=float, device=dev)
        o = wp.array(np.asarray(origins, np.float32).reshape(-1, 3), dtype=wp.vec3, device=dev)
        c = np.asarray(ctrl, np.float32).reshape(self.batch, self.n, 3)
        p = np.asarray(par, np.float32).reshape(self.batch, NPAR)
        tg = np.asarray(target, np.float32).reshape(self.batch, 3)
        tv = np.asarray(target_v, np.float32).reshape(self.batch, 3)
        return (esdf, o, wp.array(c, dtype=wp.vec3, device=dev), wp.array(p, dtype=float, device=dev),
                wp.array(tg, dtype=wp.vec3, device=dev), wp.array(tv, dtype=wp.vec3, device=dev))

    def optimize(self, esdf, origins, ctrl, par, target, target_v):
        """numpy in, numpy out: (ctrl (B, n, 3) float32, costs (B, NCOST), iterations (B,)).
        Copies (on the CPU ``.numpy()`` aliases the device buffer)."""
        e, o, c, p, tg, tv = self._upload(esdf, origins, ctrl, par, target, target_v)
        act = wp.ones(self.batch, dtype=wp.int32, device=self.device)
        self.launch(e, o, c, p, tg, tv, act)
        return self.ctrl_out.numpy().copy(), self.cost_out.numpy().copy(), self.iters_out.numpy().copy()

    def cost_and_grad(self, esdf, origins, ctrl, par, target, target_v):
        """The kernel's cost and gradient: (costs (B, NCOST), grad (B, n, 3)) numpy copies."""
        e, o, c, p, tg, tv = self._upload(esdf, origins, ctrl, par, target, target_v)
        self._check_map(e, o)
        if self.method == "block":
            from . import local_opt_block as lob

            with lob.cpu_blocks(self.device):
                wp.launch_tiled(lob._cost_grad_block_kernel, dim=self.batch, block_dim=self._lanes,
                                inputs=[e.reshape((e.size,)), o, self.res, self.dims, self._opt, c, p, tg, tv],
                                outputs=[self._grad, self.cost_out], device=self.device)
            return self.cost_out.numpy().copy(), self._grad.numpy().copy()
        wp.launch(_cost_grad_kernel, dim=self.batch,
                  inputs=[e.reshape((e.size,)), o, self.res, self.dims, self._opt, c, p, tg, tv, self._X],
                  outputs=[self._grad, self._G, self.cost_out], device=self.device)
        return self.cost_out.numpy().copy(), self._grad.numpy().copy()


# ---- the replan loop's device side -----------------------------------------------------------
@wp.func
def _state_ctrl(p: wp.vec3, v: wp.vec3, a: wp.vec3, k: int, dt: float) -> wp.vec3:
    # Control point k (0, 1, 2) giving position p, velocity v, acceleration a at t = 0
    # (bspline_opt.end_control_points).
    q1 = p - a * (dt * dt / 6.0)
    s = a * (dt * dt) + q1 * 2.0
    if k == 0:
        return (s - v * (2.0 * dt)) * 0.5
    if k == 1:
        return q1
    return (s + v * (2.0 * dt)) * 0.5


@wp.func
def _clip_box(p: wp.vec3, lo: wp.vec3, hi: wp.vec3) -> wp.vec3:
    return wp.vec3(wp.clamp(p[0], lo[0], hi[0]), wp.clamp(p[1], lo[1], hi[1]), wp.clamp(p[2], lo[2], hi[2]))


@wp.func
def _default_row(row_in: wp.array(dtype=float), lambda_in: wp.array(dtype=float), b: int,
                 par_out: wp.array2d(dtype=float)):
    # Drone b's parameters: the default row, w_c scaled by its lambda_obs.
    for c in range(NPAR):
        par_out[b, c] = row_in[c]
    par_out[b, PAR_WC] = row_in[PAR_WC] * lambda_in[b]


@wp.kernel
def _init_kernel(
    # Data in:
    mask_in: wp.array(dtype=wp.int32),
    lambda_in: wp.array(dtype=float),
    row_in: wp.array(dtype=float),
    # Out:
    par_out: wp.array2d(dtype=float),
    active_out: wp.array(dtype=wp.int32),
    status_out: wp.array(dtype=wp.int32),
):
    # Per drone: default parameter row (w_c scaled by its lambda_obs), active = mask.
    b = wp.tid()
    _default_row(row_in, lambda_in, b, par_out)
    if mask_in[b] != 0:
        active_out[b] = 1
        status_out[b] = PENDING
    else:
        active_out[b] = 0
        status_out[b] = SKIPPED


@wp.kernel
def _reactivate_kernel(
    # Data in:
    sel_in: wp.array(dtype=wp.int32),
    lambda_in: wp.array(dtype=float),
    row_in: wp.array(dtype=float),
    # Out:
    par_out: wp.array2d(dtype=float),
    active_out: wp.array(dtype=wp.int32),
):
    # Drones with sel != 0 get a fresh parameter row and are active again (global-replan pass).
    b = wp.tid()
    if sel_in[b] == 0:
        active_out[b] = 0
        return
    _default_row(row_in, lambda_in, b, par_out)
    active_out[b] = 1


@wp.kernel
def _guess_kernel(
    # Model:
    dt: float,
    guide_dt: float,
    extent: wp.vec3,
    clip_margin: wp.vec3,
    # Data in:
    active_in: wp.array(dtype=wp.int32),
    guide_in: wp.array2d(dtype=wp.vec3),
    n_guide_in: wp.array(dtype=wp.int32),
    t_guide_in: wp.array(dtype=float),
    pos_in: wp.array(dtype=wp.vec3),
    vel_in: wp.array(dtype=wp.vec3),
    acc_in: wp.array(dtype=wp.vec3),
    origins: wp.array(dtype=wp.vec3),
    par_in: wp.array2d(dtype=float),
    # Out:
    ctrl_out: wp.array2d(dtype=wp.vec3),
    target_out: wp.array(dtype=wp.vec3),
    target_v_out: wp.array(dtype=wp.vec3),
):
    # One thread per (drone, control point). Control point k >= 3 sits at knot k - 1, local
    # time (k - 1) dt, which maps to guide time t_guide + s (k - 1) dt (s = PAR_VSCALE <= 1
    # slows the plan: time-stretch); q = p - a dt^2 / 6 is exact at the knots of a spline
    # with the same knots. The drone's offset from the guide fades out over the horizon.
    b, k = wp.tid()
    if active_in[b] == 0:
        return
    n = ctrl_out.shape[1]
    ng = n_guide_in[b]
    s = par_in[b, PAR_VSCALE]
    p0 = pos_in[b]
    lo = origins[b] + clip_margin
    hi = origins[b] + extent - clip_margin
    if k < N_FIXED:
        ctrl_out[b, k] = _state_ctrl(p0, vel_in[b], acc_in[b], k, dt)
    else:
        tg = t_guide_in[b]
        g0, gv0, ga0, gj0 = eval_at(guide_in, b, ng, tg, guide_dt)
        tk = tg + s * float(k - 1) * dt
        p, v, a, j = eval_at(guide_in, b, ng, tk, guide_dt)
        w = wp.max(0.0, 1.0 - float(k - 1) / float(n - 3))
        q = p - a * (s * s * dt * dt / 6.0) + (p0 - g0) * w
        ctrl_out[b, k] = _clip_box(q, lo, hi)
    if k == 0:
        th = t_guide_in[b] + s * float(n - 3) * dt
        pt, vt, at, jt = eval_at(guide_in, b, ng, th, guide_dt)
        c = _clip_box(pt, lo, hi)
        # a clipped target is nearer: ask for proportionally less speed there
        full = wp.length(pt - p0)
        ratio = float(1.0)
        if full > 1.0e-6:
            ratio = wp.min(1.0, wp.length(c - p0) / full)
        target_out[b] = c
        target_v_out[b] = vt * (s * ratio)


@wp.func
def _gate_code(first: int) -> int:
    # The violation code of the gate's first = sample * 8 + code (0 for _NONE: feasible).
    if first != _NONE:
        return first % 8
    return 0


@wp.func
def _slow_down(factor: float, b: int, par_out: wp.array2d(dtype=float)):
    # Time-stretch drone b's guide and lower its velocity limit by factor.
    par_out[b, PAR_VSCALE] = par_out[b, PAR_VSCALE] * factor
    par_out[b, PAR_VLIM] = par_out[b, PAR_VLIM] * factor


@wp.struct
class _Retry:
    factor: float       # v_max factor on velocity / acceleration / body-rate violations
    soften_ws: float    # smoothness weight factor when softening
    soften_we: float    # end-point weight factor when softening
    soften_lim: float   # acceleration / jerk limit factor when softening
    margin_step: float  # m added to d_thr on a clearance violation
    wc_factor: float    # collision weight factor on a clearance violation


@wp.kernel
def _decide_kernel(
    # Model:
    retry: _Retry,
    ok_status: int,
    final: int,
    fail_status: int,
    # Data in:
    first_in: wp.array(dtype=wp.int32),
    stats_in: wp.array2d(dtype=float),
    ctrl_in: wp.array2d(dtype=wp.vec3),
    cost_in: wp.array2d(dtype=float),
    # Out:
    par_out: wp.array2d(dtype=float),
    active_out: wp.array(dtype=wp.int32),
    status_out: wp.array(dtype=wp.int32),
    code_out: wp.array(dtype=wp.int32),
    ctrl_out: wp.array2d(dtype=wp.vec3),
    cost_out: wp.array2d(dtype=float),
    clear_out: wp.array(dtype=float),
):
    # Algorithm 8 per drone: a candidate that passed the gate is taken (status ok_status);
    # otherwise the drone's parameters change by violation type for the next attempt, or,
    # after the last one, the drone gets fail_status.
    b = wp.tid()
    if active_out[b] == 0:
        return
    code = _gate_code(first_in[b])
    code_out[b] = code
    if code == 0:
        for i in range(ctrl_in.shape[1]):
            ctrl_out[b, i] = ctrl_in[b, i]
        for c in range(NCOST):
            cost_out[b, c] = cost_in[b, c]
        clear_out[b] = stats_in[b, 6]
        status_out[b] = ok_status
        active_out[b] = 0
        return
    if final != 0:
        status_out[b] = fail_status
        active_out[b] = 0
        return
    if code == 1 or code == 2:
        # velocity / acceleration: reduce the speed (time-stretch the guide)
        _slow_down(retry.factor, b, par_out)
    elif code == 3 or code == 4 or code == 5:
        # jerk / thrust: "add waypoints" (Algorithm 8: N + 5 waypoints over the same path is
        # a time-stretch) and soften (more smoothing, looser end point, tighter acc, jerk)
        _slow_down(retry.factor, b, par_out)
        par_out[b, PAR_WS] = par_out[b, PAR_WS] * retry.soften_ws
        par_out[b, PAR_WE] = par_out[b, PAR_WE] * retry.soften_we
        par_out[b, PAR_WEV] = par_out[b, PAR_WEV] * retry.soften_we
        par_out[b, PAR_ALIM] = par_out[b, PAR_ALIM] * retry.soften_lim
        par_out[b, PAR_JLIM] = par_out[b, PAR_JLIM] * retry.soften_lim
    elif code == 6:
        # body rate: smooth the heading changes (more smoothing, slower)
        par_out[b, PAR_WS] = par_out[b, PAR_WS] * retry.soften_ws
        _slow_down(retry.factor, b, par_out)
    else:
        # clearance: a larger margin, a heavier collision weight
        par_out[b, PAR_DTHR] = par_out[b, PAR_DTHR] + retry.margin_step
        par_out[b, PAR_WC] = par_out[b, PAR_WC] * retry.wc_factor


@wp.kernel
def _estop_kernel(
    # Model:
    dt: float,
    a_stop: float,
    sel_status: int,
    # Data in:
    status_in: wp.array(dtype=wp.int32),
    pos_in: wp.array(dtype=wp.vec3),
    vel_in: wp.array(dtype=wp.vec3),
    # Out:
    ctrl_out: wp.array2d(dtype=wp.vec3),
    cost_out: wp.array2d(dtype=float),
):
    # EmergencyStop, one thread per drone: decelerate at a_stop along the current velocity,
    # then hover. Built on control-point differences: the first three points give (p, v,
    # -a_stop u) at t = 0, then each control-point velocity loses a_stop dt along u until
    # it reaches zero. Control-point accelerations are then <= a_stop and control-point
    # speeds fall monotonically, so by the convex hull property the spline's acceleration
    # stays <= a_stop and its speed <= |v| (sampling p - a dt^2 / 6 of the ideal profile
    # overshoots a_max where it stops).
    b = wp.tid()
    if status_in[b] != sel_status:
        return
    n = ctrl_out.shape[1]
    p0 = pos_in[b]
    v0 = vel_in[b]
    sp = wp.length(v0)
    u = wp.vec3(0.0, 0.0, 0.0)
    if sp > 1.0e-6:
        u = v0 / sp
    a0 = u * (-a_stop)
    for k in range(N_FIXED):
        ctrl_out[b, k] = _state_ctrl(p0, v0, a0, k, dt)
    w = wp.dot(ctrl_out[b, 2] - ctrl_out[b, 1], u) / dt
    for k in range(N_FIXED, n):
        w = wp.max(0.0, w - a_stop * dt)
        ctrl_out[b, k] = ctrl_out[b, k - 1] + u * (w * dt)
    for c in range(NCOST):
        cost_out[b, c] = 0.0


@wp.kernel
def _finalize_kernel(
    # Model:
    from_status: int,
    to_status: int,
    # Data in:
    first_in: wp.array(dtype=wp.int32),
    stats_in: wp.array2d(dtype=float),
    # Out:
    status_out: wp.array(dtype=wp.int32),
    final_code_out: wp.array(dtype=wp.int32),
    clear_out: wp.array(dtype=float),
):
    # The gate's verdict on the plan each drone ends with; from_status -> to_status (e.g.
    # drones still waiting for a global replan become emergency stops).
    b = wp.tid()
    code = _gate_code(first_in[b])
    final_code_out[b] = code
    clear_out[b] = stats_in[b, 6]
    if status_out[b] == from_status:
        status_out[b] = to_status


@wp.kernel
def _gate_reset_kernel(first_out: wp.array(dtype=wp.int32), stats_out: wp.array2d(dtype=float)):
    # The gate's initial values (feasibility.FeasibilityGate._outs), without an allocation.
    b = wp.tid()
    first_out[b] = _NONE
    for c in range(7):
        stats_out[b, c] = 0.0
    stats_out[b, 4] = _BIG
    stats_out[b, 6] = _BIG


class GateBuffers:
    """The feasibility gate (rapid_kernels.feasibility, same kernel and codes) on
    preallocated outputs, so a replan step can be captured in a CUDA graph
    (FeasibilityGate allocates per call). ``first`` (B,) int32 = sample * 8 + code or
    2^31 - 1; ``stats`` (B, 7) as GateResult.stats. Drone b is checked on map b."""

    def __init__(self, batch: int, n_ctrl: int, limits, *, map_shape, resolution: float, samples_per_span: int = 10,
                 outside: float = -1.0, device: str = "cpu"):
        from .feasibility import _lim

        self.batch, self.n = int(batch), int(n_ctrl)
        self.device = device
        self.limits = limits
        self._lim = _lim(limits)
        self.per_span = int(samples_per_span)
        self.res = float(resolution)
        self.dims = wp.vec3i(*[int(s) for s in map_shape])
        self.outside = float(outside)
        self.first = wp.zeros(self.batch, dtype=wp.int32, device=device)
        self.stats = wp.zeros((self.batch, 7), dtype=float, device=device)
        self._n = wp.full(self.batch, self.n, dtype=wp.int32, device=device)
        self._map = wp.array(np.arange(self.batch, dtype=np.int32), dtype=wp.int32, device=device)

    def launch(self, ctrl: wp.array, esdf: wp.array, origins: wp.array, dt: float):
        from .feasibility import _bspline_gate

        wp.launch(_gate_reset_kernel, dim=self.batch, inputs=[], outputs=[self.first, self.stats], device=self.device)
        S = (self.n - 3) * self.per_span + 1
        wp.launch(_bspline_gate, dim=(self.batch, S),
                  inputs=[self._lim, esdf.reshape((esdf.size,)), origins, self.res, self.dims, self.outside, 1, ctrl,
                          self._n, self._map, float(dt), self.per_span],
                  outputs=[self.first, self.stats], device=self.device)


# ---- numpy reference -----------------------------------------------------------------------
def cost_and_grad_reference(Q, par, target, target_v, esdf, origin, res: float, params: LocalOptParams | None = None):
    """float64 twin of the kernel's cost for one drone: Q (n, 3) m, par (NPAR,), target,
    target_v (3,), esdf (nx, ny, nz) m with lower corner ``origin``. Returns
    (costs (NCOST,) in COST_NAMES order, gradient (n, 3); zero rows on the fixed points)."""
    from .feasibility import trilinear_reference

    P = params or LocalOptParams()
    Q = np.asarray(Q, np.float64)
    par = np.asarray(par, np.float64)
    n, dt = len(Q), P.dt
    g = np.zeros_like(Q)
    ws, wc, wd, we, wev = (par[k] for k in (PAR_WS, PAR_WC, PAR_WD, PAR_WE, PAR_WEV))
    jd = 0.0
    js = 0.0
    for order, lim in ((1, par[PAR_VLIM]), (2, par[PAR_ALIM]), (3, par[PAR_JLIM])):
        coef = {1: [-1.0, 1.0], 2: [1.0, -2.0, 1.0], 3: [-1.0, 3.0, -3.0, 1.0]}[order]
        m = n - order
        D = sum(c * Q[k:k + m] for k, c in enumerate(coef))
        nrm = np.linalg.norm(D, axis=1)
        e = np.maximum(0.0, nrm - lim * dt ** order)
        jd += float((e * e).sum())
        dD = wd * (2 * e / np.maximum(nrm, 1e-12))[:, None] * D
        if order == 3:
            js = float((D * D).sum())
            dD = dD + 2 * ws * D
        for k, c in enumerate(coef):
            g[k:k + m] += c * dD
    q = Q[N_FIXED:]
    d, gd = trilinear_reference(esdf, origin, res, q, P.outside)
    r = np.maximum(0.0, par[PAR_DTHR] - d)
    jc = float((r * r).sum())
    g[N_FIXED:] -= (2 * wc * r)[:, None] * gd
    pe = (Q[-3] + 4 * Q[-2] + Q[-1]) / 6 - np.asarray(target, np.float64)
    ve = (Q[-1] - Q[-3]) / (2 * dt) - np.asarray(target_v, np.float64)
    je = we * float(pe @ pe) + wev * float(ve @ ve)
    gp, gv = 2 * we / 6 * pe, 2 * wev / (2 * dt) * ve
    g[-3] += gp - gv
    g[-2] += 4 * gp
    g[-1] += gp + gv
    g[:N_FIXED] = 0.0
    total = ws * js + wc * jc + wd * jd + je
    return np.array([js, jc, jd, je, total]), g


def quadratic_hessian_reference(n: int, ws: float, we: float, wev: float, dt: float = 0.1) -> np.ndarray:
    """numpy: the Hessian of the cost's quadratic terms (w_s J_s, the end point and end
    velocity terms) over the free points, (n - 3) x (n - 3), the same for each axis: the
    preconditioner's M less mu I."""
    D = np.zeros((n - 3, n))
    for k in range(n - 3):
        D[k, k:k + 4] = [-1.0, 3.0, -3.0, 1.0]
    a = np.zeros(n)
    a[-3:] = np.array([1.0, 4.0, 1.0]) / 6.0
    c = np.zeros(n)
    c[-3], c[-1] = -1.0 / (2 * dt), 1.0 / (2 * dt)
    H = 2 * ws * D.T @ D + 2 * we * np.outer(a, a) + 2 * wev * np.outer(c, c)
    return H[N_FIXED:, N_FIXED:]


def lbfgs_reference(Q0, par, target, target_v, esdf, origin, res: float, params: LocalOptParams | None = None):
    """float64 twin of the thread kernel's L-BFGS for one drone (same arguments as
    cost_and_grad_reference): the two-loop recursion with H0 = gamma M^-1 (gamma I when
    precond is 0), the first step and restarts first_step long, Armijo backtracking, the
    curvature skip. Returns (Q (n, 3), final cost, iterations, restarts)."""
    P = params or LocalOptParams()
    Q = np.asarray(Q0, np.float64).copy()
    par = np.asarray(par, np.float64)
    n, F = len(Q), N_FIXED

    def cg(X):
        return cost_and_grad_reference(X, par, target, target_v, esdf, origin, res, P)

    c, g = cg(Q)
    f = c[4]
    if P.precond > 0.0:
        M = quadratic_hessian_reference(n, par[PAR_WS], par[PAR_WE], par[PAR_WEV], P.dt) + P.precond * np.eye(n - F)

        def minv(v):
            return np.linalg.solve(M, v)
    else:
        def minv(v):
            return v
    S, Y, rho = [], [], []
    ymy, it, restarts = 1.0, 0, 0
    while it < P.iterations:
        if float((g[F:] ** 2).sum()) <= P.gtol ** 2:
            break
        q = -g[F:].copy()
        al = []
        for s, y, r in zip(reversed(S), reversed(Y), reversed(rho)):
            al.append(r * float((s * q).sum()))
            q -= al[-1] * y
        q = minv(q)
        if S:
            yy = ymy if P.precond > 0.0 else float((Y[-1] ** 2).sum())
            q *= 1.0 / (rho[-1] * max(yy, 1e-30))
        else:
            q *= P.first_step / np.sqrt(max(float((q ** 2).sum()), 1e-30))
        for (s, y, r), a in zip(zip(S, Y, rho), reversed(al)):
            q += s * (a - r * float((y * q).sum()))
        d = q
        gd = float((g[F:] * d).sum())
        if gd >= 0.0:
            S, Y, rho = [], [], []
            restarts += 1
            d = minv(-g[F:])
            d *= P.first_step / np.sqrt(max(float((d ** 2).sum()), 1e-30))
            gd = float((g[F:] * d).sum())
        t, ok = 1.0, False
        for _ in range(P.line_search):
            Xt = Q.copy()
            Xt[F:] += t * d
            ct, gt = cg(Xt)
            if ct[4] <= f + P.armijo * t * gd:
                ok = True
                break
            if abs(ct[4] - f) <= P.f_eps * abs(f) and float((gt[F:] * d).sum()) <= (2.0 * P.armijo - 1.0) * gd:
                ok = True
                break
            t *= 0.5
        if not ok:
            break
        s, y = Xt[F:] - Q[F:], gt[F:] - g[F:]
        sy = float((s * y).sum())
        if sy > P.curvature_min:
            S.append(s)
            Y.append(y)
            rho.append(1.0 / sy)
            if len(S) > P.memory:
                S.pop(0)
                Y.pop(0)
                rho.pop(0)
            ymy = float((y * minv(y)).sum())
        Q, g, f = Xt, gt, ct[4]
        it += 1
    return Q, f, it, restarts
