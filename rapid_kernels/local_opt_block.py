"""The batched local L-BFGS with a block of threads a drone (lanes = control points).

Same cost, gradient and L-BFGS as ``rapid_kernels.local_opt._lbfgs_kernel`` (see that
module for the cost J, its units and the parameter rows), laid out for a GPU: drone b is
one block of ``block_dim`` lanes (32: one warp, n_ctrl <= 32), lane i holds control point
q_i and its gradient, search direction, trial point and history in registers. The
difference terms read the neighbours' points through a shared tile, each lane gathers its
gradient from the neighbours' term gradients the same way, and every dot product of the
two-loop recursion and every cost total is a block reduction (``wp.tile_sum``).

Why: with a thread a drone, one thread walks all n points serially for each of the
~20 dot products and two cost evaluations of an iteration, a chain of dependent memory
accesses; 1024 drones are 1024 threads on a GPU of 132 SMs, so nothing hides the latency
(169 ms for a 1024-drone replan on an H100). Here the per-point work of an iteration is
one step a lane, and the serial part is ~20 block reductions.

Per point the gradient is summed in the thread kernel's order (velocity, acceleration,
jerk terms by increasing index, then collision and end point), so it matches that kernel
to rounding; the cost totals are block sums (another order), so line-search decisions
can differ at rounding level and the two optimisers' results agree to a tolerance, not
bit for bit. On the CPU the block runs as cooperative fibers (``wp.config.
enable_cpu_blocks``, set only around this module's launches); the thread kernel is the
faster one there.
"""

from __future__ import annotations

import contextlib

import warp as wp

from .local_opt import (N_FIXED, PAR_ALIM, PAR_DTHR, PAR_JLIM, PAR_VLIM, PAR_WC, PAR_WD, PAR_WE, PAR_WEV, PAR_WS,
                        _hinge_grad, _Opt, _store_costs)
from .query import trilinear

wp.set_module_options({"enable_backward": False})

LANES = 32  # one warp a drone; n_ctrl above it takes 64, 96, ... lanes
MAX_MEMORY = 16  # L-BFGS history pairs a lane keeps rho and alpha of in registers
_vecm = wp.types.vector(length=MAX_MEMORY, dtype=float)


def block_dim(n_ctrl: int) -> int:
    """Lanes a drone for n_ctrl control points: a whole number of warps >= n_ctrl."""
    return LANES * ((int(n_ctrl) + LANES - 1) // LANES)


@contextlib.contextmanager
def cpu_blocks(device: str):
    """Honour block_dim on the CPU for the launches inside (Warp runs one thread a block
    there unless ``enable_cpu_blocks``; switching it on for every launch would make
    each plain launch a 256-fiber block)."""
    if not wp.get_device(device).is_cpu:
        yield
        return
    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    try:
        yield
    finally:
        wp.config.enable_cpu_blocks = old


@wp.func
def _bsum(x: float) -> float:
    # Sum over the block's lanes, the same value on every lane.
    return wp.tile_sum(wp.tile(x))[0]


@wp.func
def _bsum3(x: wp.vec3) -> wp.vec3:
    return wp.tile_sum(wp.tile(x, preserve_type=True))[0]


@wp.func
def _bdot(a: wp.vec3, c: wp.vec3, i: int, n: int) -> float:
    # Dot product over the free points (lanes N_FIXED .. n-1).
    v = float(0.0)
    if i >= N_FIXED and i < n:
        v = wp.dot(a, c)
    return _bsum(v)


@wp.func
def _cost_grad_lane(
    i: int, x: wp.vec3, n: int, b: int,
    par: wp.array2d(dtype=float), target: wp.vec3, target_v: wp.vec3,
    esdf: wp.array(dtype=float), origin: wp.vec3, res: float, dims: wp.vec3i, opt: _Opt,
):
    # Lane i of drone b holds q_i = x. Returns (total, J_s, J_c, J_d, end term, dJ/dq_i),
    # the costs the same on every lane, the gradient zero on the fixed points and on
    # lanes >= n. Every lane of the block must call it.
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
    tx = wp.tile(x, preserve_type=True)
    x1 = zero
    x2 = zero
    x3 = zero
    if i + 1 < n:
        x1 = tx[i + 1]
    if i + 2 < n:
        x2 = tx[i + 2]
    if i + 3 < n:
        x3 = tx[i + 3]
    # the terms that start at point i: velocity i (points i, i+1), acceleration i
    # (i .. i+2), jerk i (i .. i+3); their gradients, shared below
    hsum = float(0.0)
    js = float(0.0)
    jc = float(0.0)
    dv = zero
    da = zero
    gj = zero
    if i < n - 1:
        h, dh = _hinge_grad(x1 - x, 1.0, vlim * dt)
        hsum += h
        dv = dh
    if i < n - 2:
        h, dh = _hinge_grad(x2 - x1 * 2.0 + x, 1.0, alim * dt * dt)
        hsum += h
        da = dh
    if i < n - 3:
        D = x3 - x2 * 3.0 + x1 * 3.0 - x
        h, dh = _hinge_grad(D, 1.0, jlim * dt * dt * dt)
        hsum += h
        js = wp.dot(D, D)
        gj = D * (2.0 * ws) + dh * wd
    gc = zero
    if i >= N_FIXED and i < n:
        d, gd = trilinear(esdf, b, origin, res, dims, x, opt.outside)
        r = dthr - d
        if r > 0.0:
            jc = r * r
            gc = gd * (2.0 * r * wc)
    # one shared tile of the three term gradients (rows), one exchange
    tt = wp.tile(wp.matrix_from_rows(dv, da, gj), preserve_type=True)
    m1 = wp.mat33()
    m2 = wp.mat33()
    m3 = wp.mat33()
    if i >= 1:
        m1 = tt[i - 1]
    if i >= 2:
        m2 = tt[i - 2]
    if i >= 3:
        m3 = tt[i - 3]
    # gather dJ/dq_i in the thread kernel's order
    g = zero
    if i >= 1:
        g = g + m1[0] * wd
    g = g - dv * wd
    if i >= 2:
        g = g + m2[1] * wd
    if i >= 1:
        g = g - m1[1] * (2.0 * wd)
    g = g + da * wd
    if i >= 3:
        g = g + m3[2]
    if i >= 2:
        g = g - m2[2] * 3.0
    if i >= 1:
        g = g + m1[2] * 3.0
    g = g - gj
    g = g - gc
    # soft end point and end velocity (every lane computes them; three lanes use them)
    qa = tx[n - 3]
    qb = tx[n - 2]
    qc = tx[n - 1]
    pe = (qa + qb * 4.0 + qc) / 6.0 - target
    ve = (qc - qa) / (2.0 * dt) - target_v
    je = we * wp.dot(pe, pe) + wev * wp.dot(ve, ve)
    gp = pe * (2.0 * we / 6.0)
    gv = ve * (2.0 * wev / (2.0 * dt))
    if i == n - 3:
        g = g + (gp - gv)
    if i == n - 2:
        g = g + gp * 4.0
    if i == n - 1:
        g = g + (gp + gv)
    if i < N_FIXED or i >= n:
        g = zero
    sums = _bsum3(wp.vec3(hsum, js, jc))
    total = ws * sums[1] + wc * sums[2] + wd * sums[0] + je
    return total, sums[1], sums[2], sums[0], je, g


@wp.kernel
def _cost_grad_block_kernel(
    esdf: wp.array(dtype=float),
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    opt: _Opt,
    ctrl_in: wp.array2d(dtype=wp.vec3),
    par_in: wp.array2d(dtype=float),
    target_in: wp.array(dtype=wp.vec3),
    target_v_in: wp.array(dtype=wp.vec3),
    grad_out: wp.array2d(dtype=wp.vec3),
    cost_out: wp.array2d(dtype=float),
):
    # A block a drone: the cost and gradient alone (tests compare with the thread kernel).
    b, i = wp.tid()
    n = ctrl_in.shape[1]
    x = wp.vec3(0.0, 0.0, 0.0)
    if i < n:
        x = ctrl_in[b, i]
    f, js, jc, jd, je, g = _cost_grad_lane(i, x, n, b, par_in, target_in[b], target_v_in[b], esdf, origins[b], res,
                                           dims, opt)
    if i < n:
        grad_out[b, i] = g
    if i == 0:
        _store_costs(js, jc, jd, je, f, b, cost_out)


@wp.kernel
def _lbfgs_block_kernel(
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
    # Scratch (history [slot, drone, lane]: a lane's slots are its own, coalesced):
    S: wp.array3d(dtype=wp.vec3),
    Y: wp.array3d(dtype=wp.vec3),
    # Out:
    ctrl_out: wp.array2d(dtype=wp.vec3),
    cost_out: wp.array2d(dtype=float),
    iters_out: wp.array(dtype=wp.int32),
):
    # _lbfgs_kernel's algorithm step for step; every branch below depends on block-wide
    # values only (reductions, the drone's flags), so all lanes take it together.
    b, i = wp.tid()
    if active_in[b] == 0:
        return
    n = ctrl_in.shape[1]
    m = opt.memory
    free = i >= N_FIXED and i < n
    tgt = target_in[b]
    tgv = target_v_in[b]
    org = origins[b]
    zero = wp.vec3(0.0, 0.0, 0.0)
    x = zero
    if i < n:
        x = ctrl_in[b, i]
    f, js, jc, jd, je, g = _cost_grad_lane(i, x, n, b, par_in, tgt, tgv, esdf, org, res, dims, opt)
    nh = int(0)     # history pairs held
    head = int(0)   # slot the next pair goes to
    it = int(0)
    rho = _vecm()    # 1 / s.y of each slot and the two-loop's alphas: block-wide values,
    alpha = _vecm()  # every lane keeps its own copy
    while it < opt.iterations:
        gg = _bdot(g, g, i, n)
        if gg <= opt.gtol * opt.gtol:
            break
        # two-loop recursion: d = -H g
        d = -g
        for j in range(nh):
            h = (head - 1 - j + m) % m
            a = rho[h] * _bdot(S[h, b, i], d, i, n)
            alpha[h] = a
            if free:
                d = d - Y[h, b, i] * a
        scale = float(0.0)
        if nh > 0:
            h0 = (head - 1 + m) % m
            yy = _bdot(Y[h0, b, i], Y[h0, b, i], i, n)
            scale = 1.0 / (rho[h0] * wp.max(yy, 1.0e-30))
        else:
            scale = opt.first_step / wp.sqrt(gg)
        if free:
            d = d * scale
        for jj in range(nh):
            j = nh - 1 - jj
            h = (head - 1 - j + m) % m
            beta = rho[h] * _bdot(Y[h, b, i], d, i, n)
            if free:
                d = d + S[h, b, i] * (alpha[h] - beta)
        gd = _bdot(g, d, i, n)
        if gd >= 0.0:
            # not a descent direction (curvature broke down at a kink): restart from -g
            nh = 0
            s0 = opt.first_step / wp.sqrt(gg)
            d = -g * s0
            gd = -gg * s0
        if not free:
            d = zero
        # Armijo backtracking
        t = float(1.0)
        ok = int(0)
        ft = float(0.0)
        xt = x
        gt = g
        for ls in range(opt.line_search):
            xt = x + d * t
            ft, js_t, jc_t, jd_t, je_t, gt = _cost_grad_lane(i, xt, n, b, par_in, tgt, tgv, esdf, org, res, dims, opt)
            if ft <= f + opt.armijo * t * gd:
                ok = 1
                js = js_t
                jc = jc_t
                jd = jd_t
                je = je_t
                break
            t = t * 0.5
        if ok == 0:
            break  # no decrease along the direction: as good as this budget gets
        # history pair (s, y); skipped when the curvature condition fails
        sv = xt - x
        yv = gt - g
        if free:
            S[head, b, i] = sv
            Y[head, b, i] = yv
        sy = _bdot(sv, yv, i, n)
        if sy > 1.0e-12:
            rho[head] = 1.0 / sy
            head = (head + 1) % m
            nh = wp.min(nh + 1, m)
        x = xt
        g = gt
        f = ft
        it += 1
    if i < n:
        ctrl_out[b, i] = x
    if i == 0:
        _store_costs(js, jc, jd, je, f, b, cost_out)
        iters_out[b] = it

