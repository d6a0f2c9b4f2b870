"""The batched local L-BFGS with a block of threads a drone (lanes = control points).

Same cost, gradient and L-BFGS as ``rapid_kernels.local_opt._lbfgs_kernel`` (see that
module for the cost J, its units and the parameter rows), laid out for a GPU: drone b is
one block of ``block_dim`` lanes (32: one warp, n_ctrl <= 32), lane i holds control point
q_i and its gradient, search direction, trial point and its part of every history pair
in registers. The difference terms read the neighbours' points through a shared tile,
each lane gathers its gradient from the neighbours' term gradients the same way, and the
cost totals are block reductions (``wp.tile_sum``).

The search direction -H g comes from the compact form of the same L-BFGS matrix (Byrd,
Nocedal & Schnabel 1994) rather than the two-loop recursion: the two loops are 2m
dependent dot products an iteration (12 block reductions at m = 6), the compact form
needs S^T g and Y^T g and the new pair's products, all independent, so an iteration
costs one batched reduction plus its cost evaluations. The m x m algebra (R = triu(S^T
Y), D, Y^T Y, two triangular solves) is done by every lane on its own copy.

Why: with a thread a drone, one thread walks all n points serially for each dot product
and cost evaluation, a chain of dependent memory accesses; 1024 drones are 1024 threads
on a GPU of 132 SMs, so nothing hides the latency (the 1024-drone replan step took 170 ms
on an H200 that way; 11.5 ms with a block a drone and the two-loop recursion).

Per point the gradient is summed in the thread kernel's order (velocity, acceleration,
jerk terms by increasing index, then collision and end point), so it matches that kernel
to rounding; the totals and the direction are computed in another order, so line-search
decisions can differ at rounding level and the two optimisers' results agree to a
tolerance, not bit for bit. On the CPU the block runs as cooperative fibers
(``wp.config.enable_cpu_blocks``, set only around this module's launches); the thread
kernel is the faster one there.
"""

from __future__ import annotations

import contextlib

import warp as wp

from .local_opt import (N_FIXED, NPAR, PAR_ALIM, PAR_DTHR, PAR_JLIM, PAR_VLIM, PAR_WC, PAR_WD, PAR_WE, PAR_WEV,
                        PAR_WS, PC_MAX, _hinge_grad, _Opt, _pc_band, _store_costs)
from .query import trilinear

wp.set_module_options({"enable_backward": False})

LANES = 32  # one warp a drone; n_ctrl above it takes 64, 96, ... lanes
MAX_MEMORY = 8  # L-BFGS history pairs (a lane keeps its part of each and the small matrices)
_vecm = wp.types.vector(length=MAX_MEMORY, dtype=float)
_matm = wp.types.matrix(shape=(MAX_MEMORY, MAX_MEMORY), dtype=float)
_hist = wp.types.matrix(shape=(MAX_MEMORY, 3), dtype=float)
_vpar = wp.types.vector(length=NPAR, dtype=float)
# One block reduction an iteration: s.y, y.w, g.g, s.g, w.g, g.h, h.h of the new pair and
# gradient (w = M^-1 y, h = M^-1 g; M = I unpreconditioned), then S_j.y, W_j.y, S_j.g,
# W_j.g over the held slots j.
_R_SY, _R_YY, _R_GG, _R_SG, _R_YG, _R_GH, _R_HH = range(7)
_R_SJY, _R_YJY, _R_SJG, _R_YJG = 7, 7 + MAX_MEMORY, 7 + 2 * MAX_MEMORY, 7 + 3 * MAX_MEMORY
_vecr = wp.types.vector(length=7 + 4 * MAX_MEMORY, dtype=float)
# The preconditioner (local_opt._pc_band) as lane i's row of the dense M^-1: n <= PC_MAX.
_vpc = wp.types.vector(length=PC_MAX, dtype=float)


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
def _pc_row(i: int, n: int, ws: float, we: float, wev: float, dt: float, mu: float) -> _vpc:
    # Row i of M^-1 (zero off the free points): every lane factors M (local_opt._pc_band,
    # no memory traffic) and solves M x = e_i.
    L = _pc_band(n, ws, we, wev, dt, mu)
    x = _vpc()
    if i >= N_FIXED and i < n:
        x[i] = 1.0
        for r in range(N_FIXED, n):
            val = x[r]
            for o in range(1, 4):
                if r - o >= N_FIXED:
                    val -= x[r - o] * L[o, r]
            x[r] = val / L[0, r]
        for rr in range(N_FIXED, n):
            r = n - 1 - (rr - N_FIXED)
            val = x[r]
            for o in range(1, 4):
                if r + o < n:
                    val -= x[r + o] * L[o, r + o]
            x[r] = val / L[0, r]
    return x


@wp.func
def _row(par: wp.array2d(dtype=float), b: int) -> _vpar:
    r = _vpar()
    for k in range(NPAR):
        r[k] = par[b, k]
    return r


@wp.func
def _cost_grad_lane(
    i: int, x: wp.vec3, n: int, b: int,
    par: _vpar, target: wp.vec3, target_v: wp.vec3,
    esdf: wp.array(dtype=float), origin: wp.vec3, res: float, dims: wp.vec3i, opt: _Opt,
):
    # Lane i of drone b holds q_i = x; par is the drone's row (read once a launch).
    # Returns (total, J_s, J_c, J_d, end term, dJ/dq_i), the costs the same on every lane,
    # the gradient zero on the fixed points and on lanes >= n. Every lane must call it.
    dt = opt.dt
    ws = par[PAR_WS]
    wc = par[PAR_WC]
    wd = par[PAR_WD]
    we = par[PAR_WE]
    wev = par[PAR_WEV]
    vlim = par[PAR_VLIM]
    alim = par[PAR_ALIM]
    jlim = par[PAR_JLIM]
    dthr = par[PAR_DTHR]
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
    f, js, jc, jd, je, g = _cost_grad_lane(i, x, n, b, _row(par_in, b), target_in[b], target_v_in[b], esdf,
                                           origins[b], res, dims, opt)
    if i < n:
        grad_out[b, i] = g
    if i == 0:
        _store_costs(js, jc, jd, je, f, b, cost_out)


@wp.func
def _hrow(H: _hist, j: int) -> wp.vec3:
    return wp.vec3(H[j, 0], H[j, 1], H[j, 2])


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
    # Out:
    ctrl_out: wp.array2d(dtype=wp.vec3),
    cost_out: wp.array2d(dtype=float),
    iters_out: wp.array(dtype=wp.int32),
):
    # _lbfgs_kernel's algorithm (same start step, Armijo search, curvature skip, restart,
    # stopping rules) with the direction -H g from the compact form of the same L-BFGS
    # matrix (Byrd, Nocedal & Schnabel 1994: H = gamma I + [S gamma Y] W [S gamma Y]^T,
    # W from R = triu(S^T Y), D = diag(S^T Y) and Y^T Y) instead of the two-loop recursion:
    # the two loops need 2m dependent block reductions an iteration, the compact form one
    # batched reduction (S^T g, Y^T g and the new pair's products, all independent). The
    # m x m algebra is done by every lane on its own copy (identical values). Every branch
    # depends on block-wide values only, so all lanes take it together. Preconditioned
    # (opt.precond > 0) gamma I becomes gamma M^-1: the history holds W = M^-1 Y in place
    # of Y, Y^T Y becomes Y^T M^-1 Y, and g is replaced by h = M^-1 g where H0 acts on it.
    b, i = wp.tid()
    if active_in[b] == 0:
        return
    n = ctrl_in.shape[1]
    m = opt.memory
    free = i >= N_FIXED and i < n
    tgt = target_in[b]
    tgv = target_v_in[b]
    org = origins[b]
    row = _row(par_in, b)
    zero = wp.vec3(0.0, 0.0, 0.0)
    x = zero
    if i < n:
        x = ctrl_in[b, i]
    f, js, jc, jd, je, g = _cost_grad_lane(i, x, n, b, row, tgt, tgv, esdf, org, res, dims, opt)
    pc = opt.precond > 0.0
    prow = _vpc()
    h = g          # M^-1 g (M = I unpreconditioned)
    # The products by M^-1 (lane i: sum_j M^-1[i, j] v_j) read the other lanes' v from
    # tiles made and indexed here, in the kernel, every lane running the loop: a tile made
    # in a wp.func is freed on return and the next tile, reusing its shared memory, is
    # written before any barrier; and Warp puts a tile in shared memory only when it
    # generates the code that indexes it, so a tile indexed inside a generic wp.func stays
    # a register tile if another specialisation was built first, and each read becomes
    # two barriers that lanes skipping the loop never reach.
    tg0 = wp.tile(g, preserve_type=True)
    if pc:
        prow = _pc_row(i, n, row[PAR_WS], row[PAR_WE], row[PAR_WEV], opt.dt, opt.precond)
        h = zero
        for j in range(N_FIXED, n):
            h = h + tg0[j] * prow[j]
        if not free:
            h = zero
    S = _hist()    # this lane's part of each held pair (s, w = M^-1 y), by slot
    Y = _hist()
    SY = _matm()   # SY[i, j] = s_i . y_j for slot i older than or equal to slot j (R, D)
    YY = _matm()   # y_i . M^-1 y_j
    u = _vecm()    # S_j . g of the current gradient
    v = _vecm()    # W_j . g
    w1 = _vecm()
    top = _vecm()
    gamma = float(1.0)
    gg = _bdot(g, g, i, n)
    gh = gg        # g . M^-1 g
    hh = gg        # |M^-1 g|^2
    if pc:
        gh = _bdot(g, h, i, n)
        hh = _bdot(h, h, i, n)
    nh = int(0)     # history pairs held
    it = int(0)
    while it < opt.iterations:
        if gg <= opt.gtol * opt.gtol:
            break
        s0 = opt.first_step / wp.sqrt(wp.max(hh, 1.0e-30))
        d = -h * s0
        gd = -gh * s0
        if nh > 0:
            # w1 = R^-1 u (back substitution), top = R^-T ((D + gamma Y^T M^-1 Y) w1 - gamma v).
            # Pairs are held oldest first (age c at index c), and every loop runs over the
            # compile-time MAX_MEMORY with the held ones masked: constant indices keep the
            # small matrices in registers (a runtime index puts them in local memory, and
            # these loops were a chain of dependent local loads every iteration).
            for cc in range(MAX_MEMORY):
                c = MAX_MEMORY - 1 - cc
                if c < nh:
                    acc = u[c]
                    for c2 in range(MAX_MEMORY):
                        if c2 > c and c2 < nh:
                            acc -= SY[c, c2] * w1[c2]
                    w1[c] = acc / SY[c, c]
            for c in range(MAX_MEMORY):
                if c < nh:
                    z = SY[c, c] * w1[c] - gamma * v[c]
                    for c2 in range(MAX_MEMORY):
                        if c2 < nh:
                            z += gamma * YY[c, c2] * w1[c2]
                        if c2 < c:
                            z -= SY[c2, c] * top[c2]
                    top[c] = z / SY[c, c]
            # H g = gamma M^-1 g + S top - gamma W w1; g^T H g from the same scalars
            hg = h * gamma
            ghg = gamma * gh
            for c in range(MAX_MEMORY):
                if c < nh:
                    hg = hg + _hrow(S, c) * top[c] - _hrow(Y, c) * (gamma * w1[c])
                    ghg += u[c] * top[c] - gamma * v[c] * w1[c]
            d = -hg
            gd = -ghg
            if gd >= 0.0:
                # not a descent direction (curvature broke down at a kink): restart from -M^-1 g
                nh = 0
                d = -h * s0
                gd = -gh * s0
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
            ft, js_t, jc_t, jd_t, je_t, gt = _cost_grad_lane(i, xt, n, b, row, tgt, tgv, esdf, org, res, dims, opt)
            if ft <= f + opt.armijo * t * gd:
                ok = 1
            elif wp.abs(ft - f) <= opt.f_eps * wp.abs(f):
                # the decrease is at rounding level: read the slope (LocalOptParams.f_eps;
                # ft and f are block sums, so every lane takes this branch and the reduction)
                if _bdot(gt, d, i, n) <= (2.0 * opt.armijo - 1.0) * gd:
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
        # the iteration's one reduction: the new pair's products and the new gradient's
        sv = xt - x
        yv = gt - g
        wv = yv
        ht = gt
        tyg = wp.tile(wp.matrix_from_rows(yv, gt), preserve_type=True)
        if pc:
            wv = zero
            ht = zero
            for j in range(N_FIXED, n):
                mj = tyg[j]
                wv = wv + mj[0] * prow[j]
                ht = ht + mj[1] * prow[j]
            if not free:
                wv = zero
                ht = zero
        r = _vecr()
        if free:
            r[_R_SY] = wp.dot(sv, yv)
            r[_R_YY] = wp.dot(yv, wv)
            r[_R_GG] = wp.dot(gt, gt)
            r[_R_SG] = wp.dot(sv, gt)
            r[_R_YG] = wp.dot(wv, gt)
            r[_R_GH] = wp.dot(gt, ht)
            r[_R_HH] = wp.dot(ht, ht)
            for j in range(MAX_MEMORY):  # (entries past the held pairs are never read)
                sj = _hrow(S, j)
                yj = _hrow(Y, j)
                r[_R_SJY + j] = wp.dot(sj, yv)
                r[_R_YJY + j] = wp.dot(yj, yv)  # w_j . y = y_j^T M^-1 y (M symmetric)
                r[_R_SJG + j] = wp.dot(sj, gt)
                r[_R_YJG + j] = wp.dot(yj, gt)
        r = wp.tile_sum(wp.tile(r, preserve_type=True))[0]
        for j in range(MAX_MEMORY):
            u[j] = r[_R_SJG + j]
            v[j] = r[_R_YJG + j]
        sy = r[_R_SY]
        if sy > opt.curvature_min:  # curvature condition: keep the pair as the newest
            full = nh == m
            if full:  # drop the oldest: every held pair moves one age down
                for c in range(MAX_MEMORY - 1):
                    if c < m - 1:
                        for k in range(3):
                            S[c, k] = S[c + 1, k]
                            Y[c, k] = Y[c + 1, k]
                        u[c] = u[c + 1]
                        v[c] = v[c + 1]
                        for c2 in range(MAX_MEMORY - 1):
                            if c2 < m - 1:
                                SY[c, c2] = SY[c + 1, c2 + 1]
                                YY[c, c2] = YY[c + 1, c2 + 1]
            pos = wp.where(full, m - 1, nh)  # the new pair's age
            for c in range(MAX_MEMORY):
                if c == pos:
                    for k in range(3):
                        S[c, k] = sv[k]
                        Y[c, k] = wv[k]
                    SY[c, c] = sy
                    YY[c, c] = r[_R_YY]
                    u[c] = r[_R_SG]
                    v[c] = r[_R_YG]
                    for c2 in range(MAX_MEMORY):
                        if c2 < c:
                            # the products were taken before the move: pair c2 was at c2 + 1
                            sjy = r[_R_SJY + c2]
                            yjy = r[_R_YJY + c2]
                            if full:
                                sjy = r[_R_SJY + wp.min(c2 + 1, MAX_MEMORY - 1)]
                                yjy = r[_R_YJY + wp.min(c2 + 1, MAX_MEMORY - 1)]
                            SY[c2, c] = sjy
                            YY[c2, c] = yjy
                            YY[c, c2] = yjy
            gamma = sy / wp.max(r[_R_YY], 1.0e-30)
            nh = wp.min(nh + 1, m)
        gg = r[_R_GG]
        gh = r[_R_GH]
        hh = r[_R_HH]
        x = xt
        g = gt
        h = ht
        f = ft
        it += 1
    if i < n:
        ctrl_out[b, i] = x
    if i == 0:
        _store_costs(js, jc, jd, je, f, b, cost_out)
        iters_out[b] = it
