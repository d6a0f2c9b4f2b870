"""The global B-spline refinement's cost and gradient (spec eq. 10-13) as one Warp kernel.

``rapid_app.planning.bspline_opt.cost_and_grad`` is the numpy reference (float64): the
smoothness term on second differences, the collision term on the trilinear ESDF at the
free control points, and the velocity / acceleration / jerk / thrust-floor / tilt-rate
penalties. L-BFGS evaluates it a few hundred times per optimisation on 100-300 control
points; in numpy each evaluation is ~100 small array operations (about 2 ms on the
development CPU), most of a global plan's refinement time. Here it is one launch of a
single thread that walks the control points in float64: the same terms, in a different
summation order (equal to ~1e-12 relative; tested). The planner runs on the host, so the
kernel runs on the CPU device; nothing stops a CUDA launch, it just has no use there.

Frames and units: world ENU, metres; control points (n, 3) m at knot span dt s; ESDF
values (nx, ny, nz) m at voxel centres ``origin + (index + 0.5) * res`` (the semantics of
``rapid_kernels.feasibility.trilinear_reference``: outside the lattice of centres the
distance reads ``outside`` and the gradient is zero).
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

f64 = wp.float64
G_Z = 9.81  # m/s^2, as the numpy reference's thrust direction f = a + g z


@wp.func
def _trilinear64(E: wp.array3d(dtype=wp.float64), origin: wp.vec3d, res: wp.float64, outside: wp.float64,
                 p: wp.vec3d):
    """(distance m, gradient (3,) m/m) of the trilinear field at p."""
    nx = E.shape[0]
    ny = E.shape[1]
    nz = E.shape[2]
    half = f64(0.5)
    ux = (p[0] - origin[0]) / res - half
    uy = (p[1] - origin[1]) / res - half
    uz = (p[2] - origin[2]) / res - half
    zero = f64(0.0)
    one = f64(1.0)
    ok = ux >= zero and uy >= zero and uz >= zero and ux <= f64(nx - 1) and uy <= f64(ny - 1) and uz <= f64(nz - 1)
    ix = wp.clamp(int(wp.floor(ux)), 0, nx - 2)
    iy = wp.clamp(int(wp.floor(uy)), 0, ny - 2)
    iz = wp.clamp(int(wp.floor(uz)), 0, nz - 2)
    tx = wp.clamp(ux - f64(ix), zero, one)
    ty = wp.clamp(uy - f64(iy), zero, one)
    tz = wp.clamp(uz - f64(iz), zero, one)
    d = zero
    gx = zero
    gy = zero
    gz = zero
    for cx in range(2):
        for cy in range(2):
            for cz in range(2):
                val = E[wp.min(ix + cx, nx - 1), wp.min(iy + cy, ny - 1), wp.min(iz + cz, nz - 1)]
                wx = wp.where(cx == 1, tx, one - tx)
                wy = wp.where(cy == 1, ty, one - ty)
                wz = wp.where(cz == 1, tz, one - tz)
                sx = wp.where(cx == 1, one, -one)
                sy = wp.where(cy == 1, one, -one)
                sz = wp.where(cz == 1, one, -one)
                d += val * wx * wy * wz
                gx += val * sx * wy * wz
                gy += val * wx * sy * wz
                gz += val * wx * wy * sz
    if not ok:
        return outside, wp.vec3d(zero, zero, zero)
    return d, wp.vec3d(gx / res, gy / res, gz / res)


@wp.func
def _diff(Q: wp.array(dtype=wp.vec3d), i: int, order: int, dt: wp.float64) -> wp.vec3d:
    """order-th forward difference of the control points at i, divided by dt^order."""
    if order == 1:
        return (Q[i + 1] - Q[i]) / dt
    if order == 2:
        return (Q[i] - f64(2.0) * Q[i + 1] + Q[i + 2]) / (dt * dt)
    return (f64(3.0) * (Q[i + 1] - Q[i + 2]) + Q[i + 3] - Q[i]) / (dt * dt * dt)


@wp.func
def _coef(order: int, k: int) -> wp.float64:
    """Weight of Q[i + k] in _diff (order 1: -1 1; 2: 1 -2 1; 3: -1 3 -3 1)."""
    if order == 1:
        return wp.where(k == 0, f64(-1.0), f64(1.0))
    if order == 2:
        return wp.where(k == 1, f64(-2.0), f64(1.0))
    c = f64(-1.0)
    if k == 1:
        c = f64(3.0)
    elif k == 2:
        c = f64(-3.0)
    elif k == 3:
        c = f64(1.0)
    return c


@wp.func
def _eval(Q: wp.array(dtype=wp.vec3d), free_lo: int, free_hi: int, E: wp.array3d(dtype=wp.float64),
          origin: wp.vec3d, res: wp.float64, outside: wp.float64, w: wp.array(dtype=wp.float64), use_az: int,
          use_tilt: int, parts: wp.array(dtype=wp.float64), g: wp.array(dtype=wp.vec3d)) -> wp.float64:
    """Cost (returned, and in parts [J, smooth, collision, feasibility]) and gradient g of Q."""
    n = Q.shape[0]
    zero = f64(0.0)
    two = f64(2.0)
    w_s = w[0]
    w_c = w[1]
    w_f = w[2]
    d_thr = w[3]
    dt = w[4]
    for i in range(n):
        g[i] = wp.vec3d(zero, zero, zero)
    # eq. 11: smoothness on second differences
    smooth = zero
    for i in range(n - 2):
        d2 = Q[i + 2] - two * Q[i + 1] + Q[i]
        smooth += wp.dot(d2, d2)
        g[i + 2] += w_s * two * d2
        g[i + 1] -= w_s * f64(4.0) * d2
        g[i] += w_s * two * d2
    # eq. 12: collision at the free control points
    coll = zero
    for i in range(free_lo, free_hi):
        dist, grad = _trilinear64(E, origin, res, outside, Q[i])
        r = wp.max(zero, d_thr - dist)
        coll += r * r
        g[i] += w_c * (f64(-2.0) * r) * grad
    # eq. 13 (+ jerk): velocity, acceleration, jerk of the control points (+ thrust floor)
    feas = zero
    for order in range(1, 4):
        lim = w[4 + order]
        scale = f64(1.0)
        for _k in range(order):
            scale = scale * dt
        for i in range(n - order):
            D = _diff(Q, i, order, dt)
            nrm = wp.length(D)
            e = wp.max(zero, nrm - lim)
            feas += e * e
            dD = (two * e / wp.max(nrm, f64(1e-12))) * D / scale
            if order == 2 and use_az != 0:
                ez = wp.max(zero, w[8] - D[2])
                feas += ez * ez
                dD = dD - wp.vec3d(zero, zero, two * ez / scale)
            for k in range(order + 1):
                g[i + k] += w_f * _coef(order, k) * dD
    # tilt rate |j x f| / |f|^2 at both ends of every span (f = a + g z)
    if use_tilt != 0 and n >= 5:
        tilt = w[9]
        dt2 = dt * dt
        dt3 = dt2 * dt
        gz = wp.vec3d(zero, zero, f64(G_Z))
        for end in range(2):
            for s in range(n - 3):
                jk = _diff(Q, s, 3, dt)
                a = s + end
                f = _diff(Q, a, 2, dt) + gz
                u = wp.cross(jk, f)
                nu = wp.max(wp.length(u), f64(1e-12))
                nf = wp.max(wp.length(f), f64(1e-6))
                wr = nu / (nf * nf)
                e = wp.max(zero, wr - tilt)
                feas += e * e
                uh = u / nu
                dw_dj = wp.cross(f, uh) / (nf * nf)
                dw_df = wp.cross(uh, jk) / (nf * nf) - (two * nu / (nf * nf * nf * nf)) * f
                for k in range(4):
                    g[s + k] += w_f * _coef(3, k) * (two * e) * dw_dj / dt3
                for k in range(3):
                    g[a + k] += w_f * _coef(2, k) * (two * e) * dw_df / dt2
    parts[1] = smooth
    parts[2] = coll
    parts[3] = feas
    parts[0] = w_s * smooth + w_c * coll + w_f * feas
    return parts[0]


@wp.kernel
def _refine_cost(
    Q: wp.array(dtype=wp.vec3d),
    free_lo: int,
    free_hi: int,
    E: wp.array3d(dtype=wp.float64),
    origin: wp.vec3d,
    res: wp.float64,
    outside: wp.float64,
    # weights and limits: w_smooth, w_collision * lambda_obs, w_feasibility, d_min + margin,
    # dt, v_lim, a_lim, j_lim, a_z_min, tilt_lim, and whether the last two apply
    w: wp.array(dtype=wp.float64),
    use_az: int,
    use_tilt: int,
    # Out: [J, smooth, collision, feasibility] and dJ/dQ
    parts: wp.array(dtype=wp.float64),
    g: wp.array(dtype=wp.vec3d),
):
    _eval(Q, free_lo, free_hi, E, origin, res, outside, w, use_az, use_tilt, parts, g)


# ---- L-BFGS on the cost, one thread an optimisation ------------------------------------------
# A port of what scipy's L-BFGS-B does on an unbounded problem (Byrd, Lu, Nocedal & Zhu;
# scipy.optimize.minimize(method="L-BFGS-B") is the reference the tests compare with):
# the limited-memory direction (two-loop recursion: the same step as L-BFGS-B's Cauchy
# point + subspace minimisation when no bound is active), the first step 1 / |d| and then
# 1, the More-Thuente line search of MINPACK-2 (dcsrch / dcstep; ftol 1e-3, gtol 0.9, xtol
# 0.1, at most maxls evaluations, a warning ends it as accepted), a line-search failure
# that drops the memory once, the memory update skipped when s.y <= eps (-g.d) stp, and
# the stopping tests in L-BFGS-B's order (iterations, projected gradient <= gtol,
# relative decrease <= ftol). Rounding differs (no BLAS), so iterates agree closely, not
# bit for bit.

LB_RUNNING, LB_CONV_GRAD, LB_CONV_F, LB_MAXITER, LB_ABNORMAL = -1, 0, 1, 2, 3


@wp.func
def _dot_rows(A: wp.array(dtype=wp.vec3d), B: wp.array(dtype=wp.vec3d), lo: int, hi: int) -> wp.float64:
    acc = f64(0.0)
    for i in range(lo, hi):
        acc += wp.dot(A[i], B[i])
    return acc


@wp.func
def _dot_hist(H: wp.array2d(dtype=wp.vec3d), k: int, B: wp.array(dtype=wp.vec3d), lo: int, hi: int) -> wp.float64:
    acc = f64(0.0)
    for i in range(lo, hi):
        acc += wp.dot(H[k, i], B[i])
    return acc


@wp.func
def _dot_hh(H1: wp.array2d(dtype=wp.vec3d), H2: wp.array2d(dtype=wp.vec3d), k: int, lo: int, hi: int) -> wp.float64:
    acc = f64(0.0)
    for i in range(lo, hi):
        acc += wp.dot(H1[k, i], H2[k, i])
    return acc


@wp.func
def _sup_rows(A: wp.array(dtype=wp.vec3d), lo: int, hi: int) -> wp.float64:
    m = f64(0.0)
    for i in range(lo, hi):
        m = wp.max(m, wp.max(wp.abs(A[i][0]), wp.max(wp.abs(A[i][1]), wp.abs(A[i][2]))))
    return m


# ---- the smoothness preconditioner -----------------------------------------------------------
# L-BFGS's first guess of the inverse Hessian is a multiple of the identity; on a spline of
# 300 control points the smoothness term alone (second differences) has a Hessian whose
# condition number grows as n^4, and plain L-BFGS met its 200-iteration cap in most maze
# optimisations at costs 4-57x the optimum. With mu > 0 the guess is instead gamma M^-1,
# M = 2 w_s D2^T D2 + mu I over the free rows (pentadiagonal, factored once per launch),
# gamma = s.y / (y^T M^-1 y): exactly L-BFGS in the variables x = L^T q (M = L L^T), which
# is how optimize(method="scipy") runs the reference.


@wp.func
def _d2_gram(n: int, j: int, k: int) -> wp.float64:
    """(D2^T D2)[j, k] for the (n - 2) x n second-difference matrix (rows 1 -2 1)."""
    acc = f64(0.0)
    for i in range(j - 2, j + 1):
        if i >= 0 and i <= n - 3 and k - i >= 0 and k - i <= 2:
            cj = wp.where(j - i == 1, f64(-2.0), f64(1.0))
            ck = wp.where(k - i == 1, f64(-2.0), f64(1.0))
            acc += cj * ck
    return acc


@wp.func
def _pc_factor(PB: wp.array2d(dtype=wp.float64), n: int, lo: int, hi: int, w_s: wp.float64, mu: wp.float64):
    """Banded Cholesky M = L L^T of the free rows [lo, hi): PB[0, k] = L[k, k], PB[1, k] =
    L[k, k - 1], PB[2, k] = L[k, k - 2] (k = row - lo)."""
    two = f64(2.0)
    for k in range(hi - lo):
        j = lo + k
        l2 = f64(0.0)
        l1 = f64(0.0)
        if k >= 2:
            l2 = two * w_s * _d2_gram(n, j, j - 2) / PB[0, k - 2]
        if k >= 1:
            l1 = (two * w_s * _d2_gram(n, j, j - 1) - l2 * PB[1, k - 1]) / PB[0, k - 1]
        PB[0, k] = wp.sqrt(two * w_s * _d2_gram(n, j, j) + mu - l1 * l1 - l2 * l2)
        PB[1, k] = l1
        PB[2, k] = l2


@wp.func
def _pc_solve(PB: wp.array2d(dtype=wp.float64), D: wp.array(dtype=wp.vec3d), lo: int, hi: int):
    """D[lo:hi] <- M^-1 D[lo:hi] (each axis), by the factor of _pc_factor."""
    nf = hi - lo
    for k in range(nf):
        v = D[lo + k]
        if k >= 1:
            v = v - PB[1, k] * D[lo + k - 1]
        if k >= 2:
            v = v - PB[2, k] * D[lo + k - 2]
        D[lo + k] = v / PB[0, k]
    for kk in range(nf):
        k = nf - 1 - kk
        v = D[lo + k]
        if k + 1 < nf:
            v = v - PB[1, k + 1] * D[lo + k + 1]
        if k + 2 < nf:
            v = v - PB[2, k + 2] * D[lo + k + 2]
        D[lo + k] = v / PB[0, k]


@wp.func
def _dcstep(stx: wp.float64, fx: wp.float64, dx: wp.float64, sty: wp.float64, fy: wp.float64, dy: wp.float64,
            stp: wp.float64, fp: wp.float64, dp: wp.float64, brackt: bool, stpmin: wp.float64,
            stpmax: wp.float64):
    """MINPACK-2 dcstep: the safeguarded step of the More-Thuente search. Returns the
    updated (stx, fx, dx, sty, fy, dy, stp, brackt)."""
    zero = f64(0.0)
    three = f64(3.0)
    sgnd = dp * (dx / wp.abs(dx))
    stpf = stp
    if fp > fx:
        theta = three * (fx - fp) / (stp - stx) + dx + dp
        sm = wp.max(wp.abs(theta), wp.max(wp.abs(dx), wp.abs(dp)))
        gamma = sm * wp.sqrt((theta / sm) * (theta / sm) - (dx / sm) * (dp / sm))
        if stp < stx:
            gamma = -gamma
        p = (gamma - dx) + theta
        q = ((gamma - dx) + gamma) + dp
        r = p / q
        stpc = stx + r * (stp - stx)
        stpq = stx + ((dx / ((fx - fp) / (stp - stx) + dx)) / f64(2.0)) * (stp - stx)
        if wp.abs(stpc - stx) < wp.abs(stpq - stx):
            stpf = stpc
        else:
            stpf = stpc + (stpq - stpc) / f64(2.0)
        brackt = True
    elif sgnd < zero:
        theta = three * (fx - fp) / (stp - stx) + dx + dp
        sm = wp.max(wp.abs(theta), wp.max(wp.abs(dx), wp.abs(dp)))
        gamma = sm * wp.sqrt((theta / sm) * (theta / sm) - (dx / sm) * (dp / sm))
        if stp > stx:
            gamma = -gamma
        p = (gamma - dp) + theta
        q = ((gamma - dp) + gamma) + dx
        r = p / q
        stpc = stp + r * (stx - stp)
        stpq = stp + (dp / (dp - dx)) * (stx - stp)
        if wp.abs(stpc - stp) > wp.abs(stpq - stp):
            stpf = stpc
        else:
            stpf = stpq
        brackt = True
    elif wp.abs(dp) < wp.abs(dx):
        theta = three * (fx - fp) / (stp - stx) + dx + dp
        sm = wp.max(wp.abs(theta), wp.max(wp.abs(dx), wp.abs(dp)))
        gamma = sm * wp.sqrt(wp.max(zero, (theta / sm) * (theta / sm) - (dx / sm) * (dp / sm)))
        if stp > stx:
            gamma = -gamma
        p = (gamma - dp) + theta
        q = (gamma + (dx - dp)) + gamma
        r = p / q
        stpc = stpmin
        if r < zero and gamma != zero:
            stpc = stp + r * (stx - stp)
        elif stp > stx:
            stpc = stpmax
        stpq = stp + (dp / (dp - dx)) * (stx - stp)
        if brackt:
            if wp.abs(stpc - stp) < wp.abs(stpq - stp):
                stpf = stpc
            else:
                stpf = stpq
            if stp > stx:
                stpf = wp.min(stp + f64(0.66) * (sty - stp), stpf)
            else:
                stpf = wp.max(stp + f64(0.66) * (sty - stp), stpf)
        else:
            if wp.abs(stpc - stp) > wp.abs(stpq - stp):
                stpf = stpc
            else:
                stpf = stpq
            stpf = wp.min(stpmax, stpf)
            stpf = wp.max(stpmin, stpf)
    else:
        if brackt:
            theta = three * (fp - fy) / (sty - stp) + dy + dp
            sm = wp.max(wp.abs(theta), wp.max(wp.abs(dy), wp.abs(dp)))
            gamma = sm * wp.sqrt((theta / sm) * (theta / sm) - (dy / sm) * (dp / sm))
            if stp > sty:
                gamma = -gamma
            p = (gamma - dp) + theta
            q = ((gamma - dp) + gamma) + dy
            r = p / q
            stpf = stp + r * (sty - stp)
        elif stp > stx:
            stpf = stpmax
        else:
            stpf = stpmin
    if fp > fx:
        sty = stp
        fy = fp
        dy = dp
    else:
        if sgnd < zero:
            sty = stx
            fy = fx
            dy = dx
        stx = stp
        fx = fp
        dx = dp
    return stx, fx, dx, sty, fy, dy, stpf, brackt


@wp.kernel
def _lbfgs(
    Q: wp.array(dtype=wp.vec3d),          # in: start; out: the optimum (rows outside [lo, hi) stay)
    lo: int,
    hi: int,
    E: wp.array3d(dtype=wp.float64),
    origin: wp.vec3d,
    res: wp.float64,
    outside: wp.float64,
    w: wp.array(dtype=wp.float64),
    use_az: int,
    use_tilt: int,
    opts: wp.array(dtype=wp.float64),     # ftol, gtol, mu (the preconditioner's; 0: none)
    iopts: wp.array(dtype=wp.int32),      # maxiter, memory m, maxls
    parts: wp.array(dtype=wp.float64),
    G: wp.array(dtype=wp.vec3d),
    X0: wp.array(dtype=wp.vec3d),
    G0: wp.array(dtype=wp.vec3d),
    D: wp.array(dtype=wp.vec3d),
    S: wp.array2d(dtype=wp.vec3d),        # (m, n) steps
    Y: wp.array2d(dtype=wp.vec3d),        # (m, n) gradient changes
    rho: wp.array(dtype=wp.float64),      # (m,) 1 / s.y
    alpha: wp.array(dtype=wp.float64),    # (m,)
    ymy: wp.array(dtype=wp.float64),      # (m,) y^T M^-1 y (preconditioned only)
    PB: wp.array2d(dtype=wp.float64),     # (3, n) the preconditioner's band factor
    out: wp.array(dtype=wp.int32),        # status, iterations, evaluations
):
    ftol = opts[0]
    gtol = opts[1]
    mu = opts[2]
    pc = mu > f64(0.0)
    if pc:
        _pc_factor(PB, Q.shape[0], lo, hi, w[0], mu)
    maxiter = int(iopts[0])
    m = int(iopts[1])
    maxls = int(iopts[2])
    zero = f64(0.0)
    eps = f64(2.220446049250313e-16)
    f = _eval(Q, lo, hi, E, origin, res, outside, w, use_az, use_tilt, parts, G)
    nfev = int(1)
    iters = int(0)
    col = int(0)
    head = int(0)
    status = int(LB_RUNNING)
    if _sup_rows(G, lo, hi) <= gtol:
        status = LB_CONV_GRAD
    while status == LB_RUNNING:
        # direction: -H g by the two-loop recursion over the col newest pairs
        for i in range(lo, hi):
            D[i] = -G[i]
        if col > 0:
            for jj in range(col):
                k = (head + col - 1 - jj) % m
                a = rho[k] * _dot_hist(S, k, D, lo, hi)
                alpha[k] = a
                for i in range(lo, hi):
                    D[i] = D[i] - a * Y[k, i]
            kn = (head + col - 1) % m
            if pc:
                _pc_solve(PB, D, lo, hi)
                gam = (f64(1.0) / rho[kn]) / ymy[kn]
            else:
                gam = (f64(1.0) / rho[kn]) / _dot_hh(Y, Y, kn, lo, hi)
            for i in range(lo, hi):
                D[i] = gam * D[i]
            for jj in range(col):
                k = (head + jj) % m
                bb = rho[k] * _dot_hist(Y, k, D, lo, hi)
                for i in range(lo, hi):
                    D[i] = D[i] + (alpha[k] - bb) * S[k, i]
        elif pc:
            _pc_solve(PB, D, lo, hi)  # no memory: d = -M^-1 g (x-space steepest descent)
        gd = _dot_rows(G, D, lo, hi)
        if not (gd < zero):
            if col == 0:
                status = LB_ABNORMAL
                break
            col = 0  # not a descent direction: drop the memory (L-BFGS-B refreshes it)
            continue
        stpmx = f64(1.0e10)
        stp = f64(1.0)
        if iters == 0:
            # 1 / |d| in the variables L-BFGS runs in: |d_x|^2 = g^T M^-1 g = -g.d preconditioned
            dd = wp.where(pc, -gd, _dot_rows(D, D, lo, hi))
            stp = wp.min(f64(1.0) / wp.sqrt(dd), stpmx)
        f0 = f
        for i in range(lo, hi):
            X0[i] = Q[i]
            G0[i] = G[i]
        # More-Thuente (dcsrch), ftol 1e-3, gtol 0.9, xtol 0.1, on [0, stpmx]
        xtol = f64(0.1)
        gtest = f64(1e-3) * gd
        width = stpmx
        width1 = width / f64(0.5)
        brackt = bool(False)
        stage = int(1)
        stx = zero
        fx = f0
        gx = gd
        sty = zero
        fy = f0
        gy = gd
        stmin = zero
        stmax = stp + f64(4.0) * stp
        accepted = bool(False)
        for _ls in range(maxls):
            for i in range(lo, hi):
                Q[i] = X0[i] + stp * D[i]
            f = _eval(Q, lo, hi, E, origin, res, outside, w, use_az, use_tilt, parts, G)
            nfev = nfev + 1
            gs = _dot_rows(G, D, lo, hi)
            ftest = f0 + stp * gtest
            if stage == 1 and f <= ftest and gs >= zero:
                stage = 2
            warn = bool(False)
            if brackt and (stp <= stmin or stp >= stmax):
                warn = True
            if brackt and stmax - stmin <= xtol * stmax:
                warn = True
            if stp == stpmx and f <= ftest and gs <= gtest:
                warn = True
            if stp == zero and (f > ftest or gs >= gtest):
                warn = True
            if (f <= ftest and wp.abs(gs) <= f64(0.9) * (-gd)) or warn:
                accepted = True
                break
            if stage == 1 and f <= fx and f > ftest:
                fm = f - stp * gtest
                fxm = fx - stx * gtest
                fym = fy - sty * gtest
                gm = gs - gtest
                gxm = gx - gtest
                gym = gy - gtest
                stx, fxm, gxm, sty, fym, gym, stp, brackt = _dcstep(stx, fxm, gxm, sty, fym, gym, stp, fm, gm, brackt,
                                                                    stmin, stmax)
                fx = fxm + stx * gtest
                fy = fym + sty * gtest
                gx = gxm + gtest
                gy = gym + gtest
            else:
                stx, fx, gx, sty, fy, gy, stp, brackt = _dcstep(stx, fx, gx, sty, fy, gy, stp, f, gs, brackt,
                                                                stmin, stmax)
            if brackt:
                if wp.abs(sty - stx) >= f64(0.66) * width1:
                    stp = stx + f64(0.5) * (sty - stx)
                width1 = width
                width = wp.abs(sty - stx)
                stmin = wp.min(stx, sty)
                stmax = wp.max(stx, sty)
            else:
                stmin = stp + f64(1.1) * (stp - stx)
                stmax = stp + f64(4.0) * (stp - stx)
            stp = wp.max(stp, zero)
            stp = wp.min(stp, stpmx)
            if (brackt and (stp <= stmin or stp >= stmax)) or (brackt and stmax - stmin <= xtol * stmax):
                stp = stx
        if not accepted:
            for i in range(lo, hi):
                Q[i] = X0[i]
                G[i] = G0[i]
            f = f0
            if col == 0:
                status = LB_ABNORMAL
                break
            col = 0
            continue
        iters = iters + 1
        if iters >= maxiter:
            status = LB_MAXITER
            break
        if _sup_rows(G, lo, hi) <= gtol:
            status = LB_CONV_GRAD
            break
        if f0 - f <= ftol * wp.max(wp.abs(f0), wp.max(wp.abs(f), f64(1.0))):
            status = LB_CONV_F
            break
        # memory update with s = stp d, y = g - g_old (skipped when s.y <= eps (-g_old.d) stp)
        dr = (_dot_rows(G, D, lo, hi) - gd) * stp
        if dr > eps * (-gd * stp):
            k = (head + col) % m
            if col == m:
                k = head
                head = (head + 1) % m
            else:
                col = col + 1
            for i in range(lo, hi):
                S[k, i] = stp * D[i]
                Y[k, i] = G[i] - G0[i]
            rho[k] = f64(1.0) / dr  # L-BFGS-B keeps this s.y (theta = y.y / dr)
            if pc:  # X0 is free until the next iteration: M^-1 y for the scaling gamma
                for i in range(lo, hi):
                    X0[i] = Y[k, i]
                _pc_solve(PB, X0, lo, hi)
                ymy[k] = _dot_hist(Y, k, X0, lo, hi)
    _eval(Q, lo, hi, E, origin, res, outside, w, use_az, use_tilt, parts, G)  # parts of the result
    out[0] = status
    out[1] = iters
    out[2] = nfev


class SplineCost:
    """Cost and gradient of eq. 10 on one ESDF (values (nx, ny, nz) float64 m, origin (3,)
    m, res m, ``outside`` m), for control points of n rows with ``free`` rows in the
    collision term. ``set_params(P)`` takes the weights and limits of an
    :class:`rapid_app.planning.bspline_opt.OptParams`; ``__call__(Q (n, 3) m, free slice)``
    -> (J, grad (n, 3), parts dict). Buffers are reused while n stays."""

    def __init__(self, values, origin, res: float, outside: float = -1.0, *, device: str = "cpu"):
        self.device = device
        # On the CPU the kernel reads the map's own float64 values (no second copy per map).
        self.E = wp.array(np.ascontiguousarray(values, np.float64), dtype=wp.float64, device=device,
                          copy=not str(device).startswith("cpu"))
        self.origin = wp.vec3d(*(float(v) for v in np.asarray(origin, np.float64).reshape(3)))
        self.res = float(res)
        self.outside = float(outside)
        self.w = wp.zeros(10, dtype=wp.float64, device=device)
        self.parts = wp.zeros(4, dtype=wp.float64, device=device)
        self._n = -1
        self._flags = None

    def _buffers(self, n: int):
        if n != self._n:
            self.Q = wp.zeros(n, dtype=wp.vec3d, device=self.device)
            self.g = wp.zeros(n, dtype=wp.vec3d, device=self.device)
            self._n = n
            self._cmd = {}
            # Host views of the buffers (CPU arrays share their memory with numpy): no
            # per-call copies through Warp; a CUDA device copies instead.
            cpu = self.device == "cpu" or str(self.device).startswith("cpu")
            self._views = (self.Q.numpy(), self.g.numpy(), self.parts.numpy()) if cpu else None

    def set_params(self, P):
        """Weights and limits of an OptParams (call when they change)."""
        a_z = float(P.a_z_min) if np.isfinite(P.a_z_min) else 0.0
        tilt = float(P.tilt_lim) if np.isfinite(P.tilt_lim) else 0.0
        self.w.assign(np.array([P.w_smooth, P.w_collision * P.lambda_obs, P.w_feasibility, P.d_min + P.margin, P.dt,
                                P.v_lim, P.a_lim, P.j_lim, a_z, tilt], np.float64))
        self._flags = (int(np.isfinite(P.a_z_min)), int(np.isfinite(P.tilt_lim)))

    def minimize(self, Q: np.ndarray, free: slice, *, max_iter: int, ftol: float, gtol: float = 1e-8,
                 memory: int = 10, maxls: int = 20, precond: float = 0.0):
        """L-BFGS over the rows ``free`` of Q (n, 3) m from Q, in one launch (module notes
        above _lbfgs). ``precond`` mu > 0: preconditioned by M = 2 w_s D2^T D2 + mu I (notes
        above _pc_factor; the gradient test stays on the gradient in q). Returns (Q* (n, 3),
        J*, status LB_*, iterations, evaluations)."""
        if not precond >= 0.0:
            raise ValueError(f"SplineCost.minimize: precond must be >= 0, got {precond}")
        if self._flags is None:
            raise RuntimeError("SplineCost: call set_params(OptParams) before minimizing")
        Q = np.asarray(Q, np.float64).reshape(-1, 3)
        n = len(Q)
        self._buffers(n)
        lo, hi, _ = free.indices(n)
        if getattr(self, "_lb_n", None) != (n, memory):
            dev = self.device
            self._lb = (wp.zeros(n, dtype=wp.vec3d, device=dev), wp.zeros(n, dtype=wp.vec3d, device=dev),
                        wp.zeros(n, dtype=wp.vec3d, device=dev), wp.zeros((memory, n), dtype=wp.vec3d, device=dev),
                        wp.zeros((memory, n), dtype=wp.vec3d, device=dev), wp.zeros(memory, dtype=wp.float64, device=dev),
                        wp.zeros(memory, dtype=wp.float64, device=dev), wp.zeros(memory, dtype=wp.float64, device=dev),
                        wp.zeros((3, n), dtype=wp.float64, device=dev))
            self._lb_out = wp.zeros(3, dtype=wp.int32, device=dev)
            self._lb_n = (n, memory)
        self.Q.assign(Q)
        opts = wp.array(np.array([ftol, gtol, precond], np.float64), dtype=wp.float64, device=self.device)
        iopts = wp.array(np.array([max_iter, memory, maxls], np.int32), dtype=wp.int32, device=self.device)
        wp.launch(_lbfgs, dim=1, inputs=[self.Q, lo, hi, self.E, self.origin, f64(self.res), f64(self.outside), self.w,
                                         *self._flags, opts, iopts],
                  outputs=[self.parts, self.g, *self._lb, self._lb_out], device=self.device)
        o = self._lb_out.numpy()
        return self.Q.numpy().copy(), float(self.parts.numpy()[0]), int(o[0]), int(o[1]), int(o[2])

    def __call__(self, Q: np.ndarray, free: slice):
        if self._flags is None:
            raise RuntimeError("SplineCost: call set_params(OptParams) before evaluating")
        Q = np.asarray(Q, np.float64).reshape(-1, 3)
        n = len(Q)
        self._buffers(n)
        lo, hi, _ = free.indices(n)
        key = (lo, hi, self._flags)
        if key not in self._cmd:  # a recorded launch: Warp's argument packing once, not per call
            self._cmd[key] = wp.launch(
                _refine_cost, dim=1, inputs=[self.Q, lo, hi, self.E, self.origin, f64(self.res), f64(self.outside),
                                             self.w, *self._flags],
                outputs=[self.parts, self.g], device=self.device, record_cmd=True)
        if self._views is not None:
            self._views[0][:] = Q
        else:
            self.Q.assign(Q)
        self._cmd[key].launch()
        if self._views is not None:
            p, g = self._views[2], self._views[1].copy()
        else:
            p, g = self.parts.numpy(), self.g.numpy()
        return float(p[0]), g, {"smooth": float(p[1]), "collision": float(p[2]), "feasibility": float(p[3])}
