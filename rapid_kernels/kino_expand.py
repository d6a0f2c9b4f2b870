"""Host-planner kernels (CPU device): the kinodynamic A*'s children, and the topological
planner's line of sight, VD test and geodesic breadth-first search.

A node (p, v) expands into C children, one per motion primitive (input u m/s^2 for tau
s): p' = p + v tau + u tau^2 / 2, v' = v + u tau. Per child the search needs: the speed
limit at the end, the closed-set cell key, the clearance of every sample along the
primitive (the lattice-cell test of EsdfMap.is_safe), the progress along the guide and
its distance from it, the geodesic lower bound on the remaining length, and the
admissible heuristic (``heuristic_at``: the numpy reference's minimum, from the roots of
a quartic on its monotone pieces by bracketed Newton steps instead of companion-matrix
eigenvalues; tested against it). The functions here (``_child_motion``, ``_motion_safe``,
``_guide_near``, ``_geo_bound``, ``heuristic_at``) are shared by ``_expand`` (one launch
of C threads a node: the Python search, method="python", the reference) and by
rapid_kernels.kino_search (the whole search in one thread, the default).

Also here: ``LineOfSight`` (segments in safe cells, a thread a segment), ``VdTest`` (VD
equivalence, a thread a pair) and ``bfs_steps`` (one-thread BFS), each with buffers or
recorded launches kept between the planner's many small calls.

World frame ENU, metres, seconds. Grids follow EsdfMap: lattice cells between voxel
centres ``origin + (index + 0.5) * res``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

f64 = wp.float64

# out_flags bits
V_OK = 1       # |v'| <= v_max and the heading's turn rate within its limit (_yaw_rate_ok)
SAFE = 2       # every sample in a safe lattice cell
IN_TUBE = 4    # within guide_tube of the guide window (always set without a guide)
REACH = 8      # the geodesic steps reach the end point's coarse cell (always set without)


@wp.func
def _cell(p: wp.vec3d, origin: wp.vec3d, res: wp.float64, nx: int, ny: int, nz: int):
    """EsdfMap.cell_of: (lattice cell index, inside) of p; (nx, ny, nz) the value grid."""
    half = f64(0.5)
    ux = (p[0] - origin[0]) / res - half
    uy = (p[1] - origin[1]) / res - half
    uz = (p[2] - origin[2]) / res - half
    zero = f64(0.0)
    inside = ux >= zero and uy >= zero and uz >= zero and ux <= f64(nx - 1) and uy <= f64(ny - 1) and \
        uz <= f64(nz - 1)
    return wp.vec3i(wp.clamp(int(wp.floor(ux)), 0, nx - 2), wp.clamp(int(wp.floor(uy)), 0, ny - 2),
                    wp.clamp(int(wp.floor(uz)), 0, nz - 2)), inside


@wp.func
def _quartic(T: wp.float64, lam: wp.float64, vv: wp.float64, dv: wp.float64, dd: wp.float64) -> wp.float64:
    """f(T) = lam T^4 - 3 vv T^2 + 12 dv T - 9 dd, T^4 times dJ/dT (see heuristic)."""
    T2 = T * T
    return lam * T2 * T2 - f64(3.0) * vv * T2 + f64(12.0) * dv * T - f64(9.0) * dd


@wp.func
def _dquartic(T: wp.float64, lam: wp.float64, vv: wp.float64, dv: wp.float64) -> wp.float64:
    return f64(4.0) * lam * T * T * T - f64(6.0) * vv * T + f64(12.0) * dv


@wp.func
def _root_f(lo: wp.float64, hi: wp.float64, lam: wp.float64, vv: wp.float64, dv: wp.float64, dd: wp.float64,
            deriv: int) -> wp.float64:
    """The root of f (deriv 0) or f' (deriv 1) in [lo, hi], where it is monotone and changes
    sign: Newton steps kept inside a shrinking bracket (a bisection step where Newton would
    leave it), to the float64 limit. Plain bisection took ~60 steps a root, most of the
    search kernel's time (5 roots a child); this takes ~5-8."""
    zero = f64(0.0)
    flo = f64(0.0)
    if deriv == 0:
        flo = _quartic(lo, lam, vv, dv, dd)
    else:
        flo = _dquartic(lo, lam, vv, dv)
    x = f64(0.5) * (lo + hi)
    for _it in range(100):
        fx = f64(0.0)
        dfx = f64(0.0)
        if deriv == 0:
            fx = _quartic(x, lam, vv, dv, dd)
            dfx = _dquartic(x, lam, vv, dv)
        else:
            fx = _dquartic(x, lam, vv, dv)
            dfx = f64(12.0) * lam * x * x - f64(6.0) * vv
        if fx == zero:
            return x
        if (fx < zero) == (flo < zero):
            lo = x
            flo = fx
        else:
            hi = x
        xn = f64(0.5) * (lo + hi)
        if dfx != zero:
            xt = x - fx / dfx
            if xt > lo and xt < hi:
                xn = xt
        if xn <= lo or xn >= hi or wp.abs(xn - x) <= f64(1e-15) * wp.abs(x):
            return xn
        x = xn
    return x


@wp.func
def _cost_to_go(d: wp.vec3d, v: wp.vec3d, T: wp.float64, rho: wp.float64) -> wp.float64:
    e = d - v * T
    return f64(3.0) * wp.dot(e, e) / (T * T * T) + rho * T


@wp.func
def _piece(piece: int, a1: wp.float64, a2: wp.float64, bf: wp.float64):
    """[lo, hi] of monotone piece 0, 1 or 2 of a quartic whose derivative's positive roots
    are a1 < a2 (0: none) below the root bound bf: [0, a1 or a2 or bf], [a1, a2] (empty
    without a1), [a2 or bf, bf]."""
    zero = f64(0.0)
    lo = zero
    hi = bf
    if piece == 0:
        hi = wp.where(a1 > zero, a1, wp.where(a2 > zero, a2, bf))
    elif piece == 1:
        lo = a1
        hi = a2
        if a1 <= zero:
            lo = hi  # no middle piece without a1
    else:
        lo = wp.where(a2 > zero, a2, bf)
    return lo, hi


@wp.func
def heuristic_at(d: wp.vec3d, v: wp.vec3d, rho: wp.float64, v_max: wp.float64, length_lb: wp.float64) -> wp.float64:
    """rapid_app.planning.kinodynamic.heuristic for one (d, v): min over T >= t_lb of
    J(T) = 3 |d - v T|^2 / T^3 + rho T, t_lb = max(|d|, length_lb) / v_max. The minimum is
    at t_lb or at a root of f = T^4 J' where f turns from - to + (a local minimum of J).
    f(0) = -9 |d|^2 <= 0 and f'' vanishes once on T > 0 (at Ti = sqrt(vv / (2 rho))), so
    f' has at most two positive roots a1 < Ti < a2 and f is monotone between them: each
    of the (at most three) pieces holds at most one root, found by _root_f (Newton steps
    inside the piece's bracket). numpy finds
    the same roots as eigenvalues of the companion matrix."""
    dd = wp.dot(d, d)
    dv = wp.dot(d, v)
    vv = wp.dot(v, v)
    zero = f64(0.0)
    if dd < f64(1e-18):
        return wp.sqrt(f64(3.0) * rho * vv) * f64(2.0)
    t_lb = wp.max(wp.sqrt(dd), length_lb) / v_max
    best = f64(1.0e300)
    if t_lb > zero:
        best = _cost_to_go(d, v, t_lb, rho)
    # Bounds on every positive root (Cauchy): of f and of f'.
    bf = f64(1.0) + wp.max(f64(3.0) * vv, wp.max(f64(12.0) * wp.abs(dv), f64(9.0) * dd)) / rho
    ti = wp.sqrt(vv / (f64(2.0) * rho))
    # Break points of f's monotone pieces: 0, a1, a2, bf.
    a1 = zero
    a2 = zero
    if _dquartic(ti, rho, vv, dv) < zero:
        bd = f64(1.0) + wp.max(f64(6.0) * vv, f64(12.0) * wp.abs(dv)) / (f64(4.0) * rho)
        a2 = _root_f(ti, wp.max(bd, ti), rho, vv, dv, dd, 1)
        if dv > zero:
            a1 = _root_f(zero, ti, rho, vv, dv, dd, 1)
    for piece in range(3):
        lo, hi = _piece(piece, a1, a2, bf)
        if hi > lo:
            flo = _quartic(lo, rho, vv, dv, dd)
            fhi = _quartic(hi, rho, vv, dv, dd)
            if flo < zero and fhi >= zero:  # f turns - to +: a local minimum of J
                r = _root_f(lo, hi, rho, vv, dv, dd, 0)
                if r >= t_lb and r > zero:
                    best = wp.min(best, _cost_to_go(d, v, r, rho))
    return best


@wp.func
def _child_motion(p: wp.vec3d, v: wp.vec3d, u: wp.vec3d, t: wp.float64):
    """(p', v') after input u (m/s^2) for t s from (p, v)."""
    return p + v * t + (f64(0.5) * u) * (t * t), v + u * t


@wp.func
def _yaw_rate_ok(v: wp.vec3d, u: wp.vec3d, t: wp.float64, hsm: wp.float64, wlim: wp.float64) -> bool:
    """The heading's turn rate along the primitive (input u for t s from velocity v) within
    wlim rad/s, as the feasibility gate defines it (rapid_kernels.feasibility.body_rate):
    the heading follows the horizontal velocity where |v_xy| >= hsm and is held below.
    psi_dot = (v x u)_z / |v_xy(t)|^2 and the numerator is constant (v' = u), so the largest
    rate is at the smallest |v_xy(t)|^2 >= hsm^2 on [0, t]: exact, by the quadratic's
    minimum. The gate's body rate is mostly this yaw rate where fitted kinodynamic paths
    fail it (office and maze corners at 1-3 m/s)."""
    cr = wp.abs(v[0] * u[1] - v[1] * u[0])
    if cr == f64(0.0):
        return True
    a0 = v[0] * v[0] + v[1] * v[1]
    ex = v[0] + u[0] * t
    ey = v[1] + u[1] * t
    a1 = ex * ex + ey * ey
    h2 = hsm * hsm
    if wp.max(a0, a1) < h2:
        return True  # heading held all along
    uu = u[0] * u[0] + u[1] * u[1]
    s = wp.clamp(-(v[0] * u[0] + v[1] * u[1]) / uu, f64(0.0), t)
    qx = v[0] + u[0] * s
    qy = v[1] + u[1] * s
    m = wp.max(qx * qx + qy * qy, h2)
    return cr <= wlim * m * f64(1.0 + 1e-9)


@wp.func
def _shot_yaw_ok(vel: wp.vec3d, acc: wp.vec3d, hsm: wp.float64, wlim: wp.float64) -> bool:
    """The heading's turn rate (vel x acc)_z / |vel_xy|^2 within wlim at one sample of a
    shot (held heading below |vel_xy| = hsm)."""
    vxy2 = vel[0] * vel[0] + vel[1] * vel[1]
    if vxy2 < hsm * hsm or vxy2 == f64(0.0):
        return True
    return wp.abs(vel[0] * acc[1] - vel[1] * acc[0]) <= wlim * vxy2 * f64(1.0 + 1e-9)


@wp.func
def _key_cell(p1: wp.vec3d, key_origin: wp.vec3d, kres: wp.float64) -> wp.vec3i:
    """Closed-set cell of p1 (cells of kres m from key_origin)."""
    return wp.vec3i(int(wp.floor((p1[0] - key_origin[0]) / kres)), int(wp.floor((p1[1] - key_origin[1]) / kres)),
                    int(wp.floor((p1[2] - key_origin[2]) / kres)))


@wp.func
def _safe_skip(dist: wp.uint8, res: wp.float64, step_len: wp.float64, left: int) -> int:
    """Samples to advance after one in a cell of safe distance ``dist`` >= 1
    (EsdfMap.safe_distance: chessboard cells to the nearest cell not safe or outside),
    ``left`` the samples from this one to the last, inclusive. The j-th sample ahead lies
    at most j step_len m from this one, so those with j step_len <= (dist - 1) res are in
    cells within dist - 1 of this one on every axis: safe and inside the map, no lookup
    needed. Returns 1 + the most such j (the next sample to test), or ``left`` when they
    reach the last. The 1e-9 keeps a rounding from skipping a sample on the bound."""
    if dist <= wp.uint8(1):
        return 1
    reach = f64(int(dist) - 1) * res * f64(1.0 - 1e-9)
    if step_len * f64(left - 1) <= reach:
        return left
    return int(reach / step_len) + 1


@wp.func
def _motion_safe(p: wp.vec3d, v: wp.vec3d, u: wp.vec3d, t: wp.float64, nmax: int,
                 origin: wp.vec3d, res: wp.float64, grid: wp.vec3i, safe: wp.array3d(dtype=wp.uint8)) -> bool:
    """Every sample along the primitive lies in a safe lattice cell: n samples at t k / n,
    k = 1..n, n = ceil(s_max t / (res / 2)) + 1 at most nmax = K (the count for
    v_max and the longest duration), s_max = max(|v|, |v + u t|) the primitive's top speed
    (the velocity is linear in time, so its norm peaks at an end): consecutive samples
    stay within res / 2 as with K, and a slow or short primitive tests fewer (a 0.25 s
    primitive at 4 m/s: 11 instead of 41). ``safe`` holds safe distances
    (EsdfMap.safe_distance): the last sample is tested first, then samples that a
    looked-up one proves safe are skipped (_safe_skip), the same answer as testing each."""
    half = f64(0.5)
    smax = wp.max(wp.length(v), wp.length(v + u * t))
    n = wp.min(int(wp.ceil(smax * t / (half * res))) + 1, nmax)
    dt = t / f64(n)
    step_len = smax * dt  # the most any sample lies from the one before
    # The last sample first (the same point as the loop's k = n, so the same answer): a
    # child that runs into an obstacle mostly ends in it, and the walk from the start
    # reaches it last. Kernel time on the 741 replayed searches, interleaved, medians of 3:
    # jungle -25 %, maze -22 %, office -14 %, forest -10 %, industrial -8 %.
    s = dt * f64(n)
    idx, inside = _cell(p + v * s + (half * u) * (s * s), origin, res, grid[0], grid[1], grid[2])
    if not inside:
        return False
    if safe[idx[0], idx[1], idx[2]] == wp.uint8(0):
        return False
    # A counted loop that passes over skipped samples (a while loop that jumped k was
    # 5-20 % slower on the replayed searches: it chains each lookup to the one before).
    nxt = int(1)
    for k in range(1, n):
        if k >= nxt:
            s = dt * f64(k)
            q = p + v * s + (half * u) * (s * s)
            idx, inside = _cell(q, origin, res, grid[0], grid[1], grid[2])
            if not inside:
                return False
            dist = safe[idx[0], idx[1], idx[2]]
            if dist == wp.uint8(0):
                return False
            nxt = k + _safe_skip(dist, res, step_len, n - k + 1)
    return True


@wp.func
def _guide_near(p1: wp.vec3d, gi0: int, gi1: int, guide_pts: wp.array(dtype=wp.vec3d),
                guide_s: wp.array(dtype=wp.float64)):
    """(distance m, arc length m) of the nearest guide point of [gi0, gi1) to p1."""
    best = f64(1.0e300)
    s1 = f64(0.0)
    for g in range(gi0, gi1):
        d = p1 - guide_pts[g]
        d2 = wp.dot(d, d)
        if d2 < best:
            best = d2
            s1 = guide_s[g]
    return wp.sqrt(best), s1


@wp.func
def _geo_bound(p1: wp.vec3d, origin: wp.vec3d, res: wp.float64, grid: wp.vec3i, coarse: int, cm: wp.float64,
               geo: wp.array4d(dtype=wp.int32), b: int):
    """(reachable, lower bound m on the remaining length) from search b's geodesic steps."""
    idx, inside = _cell(p1, origin, res, grid[0], grid[1], grid[2])
    st = geo[b, idx[0] / coarse, idx[1] / coarse, idx[2] / coarse]
    return inside and st >= 0, f64(wp.max(st - 2, 0)) * cm


@wp.func
def _child(p: wp.vec3d, v: wp.vec3d, u: wp.vec3d, t: wp.float64, nmax: int,
           v_max: wp.float64, kres: wp.float64, tube: wp.float64, cm: wp.float64, goal: wp.vec3d, rho: wp.float64,
           hsm: wp.float64, wlim: wp.float64, key_origin: wp.vec3d, origin: wp.vec3d, res: wp.float64, grid: wp.vec3i,
           safe: wp.array3d(dtype=wp.uint8),
           gi0: int, gi1: int, use_guide: bool, guide_pts: wp.array(dtype=wp.vec3d),
           guide_s: wp.array(dtype=wp.float64), use_geo: int, coarse: int, geo: wp.array4d(dtype=wp.int32), b: int):
    """One child of node (p, v) by primitive (u, tau = t): (p', v', closed-set key cell,
    guide progress, geodesic length bound, unweighted heuristic, flags). Guide points
    [gi0, gi1) are its window; geo[b] the search's geodesic steps."""
    p1, v1 = _child_motion(p, v, u, t)
    flags = int(0)
    if wp.length(v1) <= v_max * f64(1.0 + 1e-9) and _yaw_rate_ok(v, u, t, hsm, wlim):
        flags = flags | V_OK
    key = _key_cell(p1, key_origin, kres)
    if _motion_safe(p, v, u, t, nmax, origin, res, grid, safe):
        flags = flags | SAFE
    s1 = f64(0.0)
    if use_guide:
        dg, s1 = _guide_near(p1, gi0, gi1, guide_pts, guide_s)
        if dg <= tube:
            flags = flags | IN_TUBE
    else:
        flags = flags | IN_TUBE
    lb = f64(0.0)
    if use_geo != 0:
        reach, lb = _geo_bound(p1, origin, res, grid, coarse, cm, geo, b)
        if reach:
            flags = flags | REACH
    else:
        flags = flags | REACH
    h = heuristic_at(goal - p1, v1, rho, v_max, lb)
    return p1, v1, key, s1, lb, h, flags


@wp.kernel
def _expand(
    node: wp.array(dtype=wp.float64),  # p (3), v (3), v_max, key resolution, guide tube, geo coarse cell m,
    # goal (3), lambda_time, heading speed min, yaw rate limit
    window: wp.array(dtype=wp.int32),  # guide window [i0, i1) of the dense points, use_guide, use_geo, coarse
    U: wp.array(dtype=wp.vec3d),
    tau: wp.array(dtype=wp.float64),
    nmax: int,  # clearance samples a primitive at most (K: v_max over the longest duration)
    key_origin: wp.vec3d,
    origin: wp.vec3d,
    res: wp.float64,
    grid: wp.vec3i,  # value grid (nx, ny, nz); safe cells are (nx-1, ny-1, nz-1)
    safe: wp.array3d(dtype=wp.uint8),
    guide_pts: wp.array(dtype=wp.vec3d),
    guide_s: wp.array(dtype=wp.float64),
    geo: wp.array4d(dtype=wp.int32),  # (1, cx, cy, cz)
    # Out: per child
    out_p: wp.array(dtype=wp.vec3d),
    out_v: wp.array(dtype=wp.vec3d),
    out_key: wp.array(dtype=wp.vec3i),
    out_s: wp.array(dtype=wp.float64),
    out_lb: wp.array(dtype=wp.float64),
    out_h: wp.array(dtype=wp.float64),
    out_flags: wp.array(dtype=wp.int32),
):
    c = wp.tid()
    p = wp.vec3d(node[0], node[1], node[2])
    v = wp.vec3d(node[3], node[4], node[5])
    goal = wp.vec3d(node[10], node[11], node[12])
    p1, v1, key, s1, lb, h, flags = _child(p, v, U[c], tau[c], nmax, node[6], node[7], node[8], node[9], goal,
                                           node[13], node[14], node[15], key_origin, origin, res, grid, safe,
                                           window[0], window[1], window[2] != 0, guide_pts, guide_s, window[3],
                                           window[4], geo, 0)
    out_p[c] = p1
    out_v[c] = v1
    out_key[c] = key
    out_s[c] = s1
    out_lb[c] = lb
    # The admissible heuristic (unweighted) at the child, with the geodesic bound if any.
    out_h[c] = h
    out_flags[c] = flags


ALL_OK = V_OK | SAFE | IN_TUBE | REACH


LOS_STRIDE = wp.constant(8)  # _segment_free's first sweep takes every 8th sample


@wp.func
def _segment_free(a: wp.vec3d, b: wp.vec3d, step: wp.float64, origin: wp.vec3d, res: wp.float64, grid: wp.vec3i,
                  safe: wp.array3d(dtype=wp.uint8)) -> bool:
    # Segment a -> b at n = ceil(|d| / step) + 1 samples, both ends included, each in a safe
    # lattice cell (the rule of rapid_app.planning.topo.TopoPlanner.visible). Every sample
    # is looked up: skipping those a safe distance proves (_safe_skip) made the topological
    # query slower, not faster (jungle's median 50-59 -> 75-101 ms): the skip's division
    # chains each lookup to the one before, where independent lookups overlap.
    # The samples are visited LOS_STRIDE apart first (k = 0, 8, 16, ..., then 1, 9, ...):
    # the same samples, so the same answer, but most tested segments are blocked, and the
    # unsafe band round a wall at the roadmap clearance (~1 m and more) holds a sample of
    # the first sweep (0.8 m apart at 0.2 m cells), so a blocked segment is found ~8x
    # sooner than by walking from its end. Topological query, the 9 queries of
    # topo_ab, 2 interleaved runs each (CPU): office 2.41/2.76 -> 1.69/1.70 s, maze
    # 1.54/1.35 -> 1.11/1.03 s, jungle 0.93/1.01 -> 0.74/0.54 s, industrial 0.75/0.72 ->
    # 0.52/0.57 s; forest's mostly free segments within the noise; same roadmaps and classes.
    d = b - a
    n = int(wp.ceil(wp.length(d) / step)) + 1
    den = f64(wp.max(n - 1, 1))
    for s in range(LOS_STRIDE):
        for k in range(s, n, LOS_STRIDE):
            t = f64(k) / den
            idx, inside = _cell(a + t * d, origin, res, grid[0], grid[1], grid[2])
            if not inside or safe[idx[0], idx[1], idx[2]] == wp.uint8(0):
                return False
    return True


@wp.kernel
def _visible(
    a: wp.array(dtype=wp.vec3d),
    b: wp.array(dtype=wp.vec3d),
    step: wp.float64,
    origin: wp.vec3d,
    res: wp.float64,
    grid: wp.vec3i,
    safe: wp.array3d(dtype=wp.uint8),
    out: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    out[i] = wp.where(_segment_free(a[i], b[i], step, origin, res, grid, safe), 1, 0)


@wp.func
def _resample_point(P: wp.array(dtype=wp.vec3d), C: wp.array(dtype=wp.float64), i0: int, i1: int, N: int,
                    k: int) -> wp.vec3d:
    """Point k of numpy's resampling of the polyline P[i0:i1] (cumulative arc length
    C[i0:i1]) at N uniform parameters: np.interp at np.linspace(0, L, N)[k] per axis."""
    L = C[i1 - 1]
    if L <= f64(0.0):
        return P[i0]
    s = L
    if k < N - 1:
        s = f64(k) * (L / f64(N - 1))
    # largest j with C[j] <= s (numpy's search); s >= C[i0] = 0
    lo = i0
    hi = i1 - 1
    while lo < hi:
        mid = (lo + hi + 1) / 2
        if C[mid] <= s:
            lo = mid
        else:
            hi = mid - 1
    j = lo
    if j == i1 - 1 or C[j] == s:
        return P[j]
    dc = C[j + 1] - C[j]
    out = wp.vec3d()
    for ax in range(3):
        slope = (P[j + 1][ax] - P[j][ax]) / dc
        out[ax] = slope * (s - C[j]) + P[j][ax]
    return out


@wp.func
def vd_equivalent(pa: wp.array(dtype=wp.vec3d), ca: wp.array(dtype=wp.float64), a0: int, a1: int,
                  pb: wp.array(dtype=wp.vec3d), cb: wp.array(dtype=wp.float64), b0: int, b1: int, N: int,
                  step: wp.float64, origin: wp.vec3d, res: wp.float64, grid: wp.vec3i,
                  safe: wp.array3d(dtype=wp.uint8)) -> bool:
    """Paths pa[a0:a1] and pb[b0:b1] (cumulative arc lengths from 0 in ca, cb) resampled at
    N uniform parameters are VD-equivalent when every pair of corresponding points sees
    each other (topo.TopoPlanner.equivalent). A spread subset first: inequivalent paths
    fail at many pairs."""
    stride = wp.max(N / 8, 1)
    for pas in range(2):
        k = int(0)
        while k < N:
            if pas == 0 or (k % stride) != 0:
                if not _segment_free(_resample_point(pa, ca, a0, a1, N, k), _resample_point(pb, cb, b0, b1, N, k),
                                     step, origin, res, grid, safe):
                    return False
            k = k + wp.where(pas == 0, stride, 1)
    return True


@wp.kernel
def _vd_pairs(
    pa: wp.array(dtype=wp.vec3d), ca: wp.array(dtype=wp.float64),   # path A's points and arc length
    na: int,                                                          # points of path A
    pb: wp.array(dtype=wp.vec3d), cb: wp.array(dtype=wp.float64),   # paths B, concatenated
    ob: wp.array(dtype=wp.int32),                                     # (M + 1,) offsets of the B paths
    n: wp.array(dtype=wp.int32),                                      # (M,) resampling points per pair
    step: wp.float64, origin: wp.vec3d, res: wp.float64, grid: wp.vec3i, safe: wp.array3d(dtype=wp.uint8),
    out: wp.array(dtype=wp.int32),
):
    # Pair i: A against B_i (vd_equivalent).
    i = wp.tid()
    out[i] = wp.where(vd_equivalent(pa, ca, 0, na, pb, cb, int(ob[i]), int(ob[i + 1]), int(n[i]), step, origin, res,
                                    grid, safe), 1, 0)


@wp.kernel
def _bfs26(free: wp.array3d(dtype=wp.uint8), start: wp.vec3i, faces: int, stop: int,
           steps: wp.array3d(dtype=wp.int32), queue: wp.array(dtype=wp.int32)):
    # One thread: breadth-first 26-neighbour (faces != 0: 6-neighbour) step counts from
    # start over free cells (steps filled with -1 by the caller; queue holds every cell once).
    # stop >= 0: the flat index of a cell at which to end, once it has its count (every
    # cell nearer than it has its count then).
    nx = free.shape[0]
    ny = free.shape[1]
    nz = free.shape[2]
    steps[start[0], start[1], start[2]] = 0
    queue[0] = (start[0] * ny + start[1]) * nz + start[2]
    head = int(0)
    tail = int(1)
    while head < tail:
        f = int(queue[head])
        head = head + 1
        i = f / (ny * nz)
        j = (f / nz) % ny
        k = f % nz
        s = steps[i, j, k] + 1
        for di in range(-1, 2):
            for dj in range(-1, 2):
                for dk in range(-1, 2):
                    a = i + di
                    b = j + dj
                    c = k + dk
                    face = wp.abs(di) + wp.abs(dj) + wp.abs(dk) == 1
                    if a >= 0 and a < nx and b >= 0 and b < ny and c >= 0 and c < nz and (faces == 0 or face):
                        if free[a, b, c] != wp.uint8(0) and steps[a, b, c] < 0:
                            steps[a, b, c] = s
                            queue[tail] = (a * ny + b) * nz + c
                            tail = tail + 1
                            if queue[tail - 1] == stop:
                                return


def bfs_steps(free: np.ndarray, start, *, faces: bool = False, stop=None) -> np.ndarray:
    """(cx, cy, cz) int32: 26-connected (``faces``: 6-connected) breadth-first step counts
    from cell ``start`` over the True cells of ``free`` (-1: not reached; all -1 when start
    is not free). ``stop``: a cell at which the search ends once it is reached; then only
    the cells nearer than it are sure to have their counts (enough to walk down from it).
    One thread on the CPU: the numpy frontier walk it replaced took ~0.3 s a forest goal."""
    free = np.ascontiguousarray(free, np.uint8)
    steps = wp.full(free.shape, -1, dtype=wp.int32, device="cpu")
    st = -1 if stop is None else int(np.ravel_multi_index(tuple(int(v) for v in stop), free.shape))
    if free[tuple(start)]:
        wp.launch(_bfs26, dim=1, inputs=[wp.array(free, dtype=wp.uint8, device="cpu"), wp.vec3i(*(int(v) for v in start)),
                                         int(bool(faces)), st],
                  outputs=[steps, wp.empty(free.size, dtype=wp.int32, device="cpu")], device="cpu")
    return steps.numpy()


class LineOfSight:
    """Line of sight of segments a[i] -> b[i] sampled at most ``step`` m apart, ends
    included, in safe lattice cells (the topological planner's rule; a thread a segment),
    for one map, clearance and step, with its buffers and a recorded
    launch kept between calls: the topological planner tests ~3000 small batches of
    segments a query, and building the arrays and the launch each time cost ~0.4 ms a call
    (most of the roadmap's and the VD test's time). ``safe``: the safe cells (uint8 Warp
    array on the CPU) at the clearance; call with a, b (M, 3) m -> (M,) bool."""

    def __init__(self, step: float, origin, res: float, shape, safe):
        self.args = (f64(step), wp.vec3d(*(float(x) for x in origin)), f64(res), wp.vec3i(*(int(x) for x in shape)),
                     safe)
        self._cap = 0

    def _grow(self, m: int):
        cap = max(64, 2 * m)
        self.a = wp.empty(cap, dtype=wp.vec3d, device="cpu")
        self.b = wp.empty(cap, dtype=wp.vec3d, device="cpu")
        self.out = wp.empty(cap, dtype=wp.int32, device="cpu")
        self.a_np, self.b_np, self.out_np = self.a.numpy(), self.b.numpy(), self.out.numpy()  # CPU: views
        self._cmd = wp.launch(_visible, dim=cap, inputs=[self.a, self.b, *self.args], outputs=[self.out],
                              device="cpu", record_cmd=True)
        self._cap = cap

    def __call__(self, a, b) -> np.ndarray:
        m = len(a)
        if m == 0:
            return np.zeros(0, bool)
        if m > self._cap:
            self._grow(m)
        self.a_np[:m] = a
        self.b_np[:m] = b
        self._cmd.set_dim(m)
        self._cmd.launch()
        return self.out_np[:m].astype(bool)


class Expander:
    """Buffers and a recorded launch of _expand for one KinodynamicAstar: the C primitives
    U (C, 3) m/s^2, tau (C,) s, at most nmax clearance samples a primitive; the map's origin (3,) m, res m,
    value grid shape and safe cells (nx-1, ny-1, nz-1) at d_min (bool numpy, or a uint8
    Warp array on the CPU, used in place); the closed set's
    key resolution m, v_max m/s, guide tube m, and the heading's speed floor m/s and turn
    rate limit rad/s (_yaw_rate_ok; inf: none). ``set_search(guide, geo)`` per search
    (guide: (dense points (G, 3), arc length (G,)) or None; geo: (steps int32, coarse
    cell m) or None), then ``expand(p, v, window)`` per node -> (flags (C,), key cells
    (C, 3), p' (C, 3), v' (C, 3), guide progress (C,), length bound (C,), unweighted
    heuristic (C,)): host views, valid until the next call."""

    def __init__(self, U, tau, nmax: int, origin, res: float, shape, safe, *, key_res: float, v_max: float,
                 tube: float, heading_speed_min: float = 0.5, yaw_rate_max: float = float("inf"),
                 device: str = "cpu"):
        if not str(device).startswith("cpu"):
            # The search fills the node buffers through host views, which only CPU arrays share.
            raise ValueError(f"Expander: device {device!r}: the kinodynamic search's kernel runs on the CPU only")
        self.device = device
        C = len(U)
        self.U = wp.array(np.asarray(U, np.float64), dtype=wp.vec3d, device=device)
        self.tau = wp.array(np.asarray(tau, np.float64), dtype=wp.float64, device=device)
        self.nmax = int(nmax)
        self.origin = wp.vec3d(*(float(x) for x in np.asarray(origin, np.float64)))
        self.res = float(res)
        self.grid = wp.vec3i(*(int(x) for x in shape))
        self.safe = safe if isinstance(safe, wp.array) else \
            wp.array(np.ascontiguousarray(safe, np.uint8), dtype=wp.uint8, device=device)
        self.node = wp.array(np.r_[np.zeros(14), heading_speed_min, min(yaw_rate_max, 1e300)], dtype=wp.float64,
                             device=device)
        self.win = wp.zeros(5, dtype=wp.int32, device=device)
        self.out = (wp.zeros(C, dtype=wp.vec3d, device=device), wp.zeros(C, dtype=wp.vec3d, device=device),
                    wp.zeros(C, dtype=wp.vec3i, device=device), wp.zeros(C, dtype=wp.float64, device=device),
                    wp.zeros(C, dtype=wp.float64, device=device), wp.zeros(C, dtype=wp.float64, device=device),
                    wp.zeros(C, dtype=wp.int32, device=device))
        self.node_np, self.win_np = self.node.numpy(), self.win.numpy()  # CPU: views of the buffers
        p1, v1, k3, s1, lb, h, fl = (a.numpy() for a in self.out)
        self.views = (fl, k3, p1, v1, s1, lb, h)
        self.key_res, self.v_max, self.tube = float(key_res), float(v_max), float(tube)
        self._empty3 = wp.zeros(1, dtype=wp.vec3d, device=device)
        self._empty1 = wp.zeros(1, dtype=wp.float64, device=device)
        self._empty_geo = wp.zeros((1, 1, 1, 1), dtype=wp.int32, device=device)
        self._geo_key = None
        self._cmd = None

    def set_search(self, guide, geo, goal, rho: float, yaw_rate_max: float | None = None):
        """goal (3,) m and lambda_time rho of the heuristic; guide and geo as the class says;
        yaw_rate_max rad/s (inf: none) for this search, else the constructor's."""
        self.node_np[10:13] = np.asarray(goal, np.float64).reshape(3)
        self.node_np[13] = float(rho)
        if yaw_rate_max is not None:
            self.node_np[15] = min(float(yaw_rate_max), 1e300)
        if guide is None:
            gp, gs, use_g = self._empty3, self._empty1, 0
        else:
            gp = wp.array(np.ascontiguousarray(guide[0], np.float64), dtype=wp.vec3d, device=self.device)
            gs = wp.array(np.ascontiguousarray(guide[1], np.float64), dtype=wp.float64, device=self.device)
            use_g = 1
        if geo is None:
            g, cm, use_geo = self._empty_geo, 0.0, 0
        else:
            if self._geo_key is None or self._geo_key[0] is not geo[0]:  # one upload per goal
                self._geo_key = (geo[0], wp.array(np.ascontiguousarray(geo[0], np.int32)[None], dtype=wp.int32,
                                                  device=self.device))
            g, cm, use_geo = self._geo_key[1], float(geo[1]), 1
        coarse = int(round(cm / self.res)) if use_geo else 1
        self.node_np[6:10] = (self.v_max, self.key_res, self.tube, cm)
        self.win_np[2:5] = (use_g, use_geo, max(coarse, 1))
        self._n_guide = 0 if guide is None else len(guide[1])
        self._cmd = wp.launch(_expand, dim=self.U.shape[0],
                              inputs=[self.node, self.win, self.U, self.tau, self.nmax, self.origin, self.origin,
                                      f64(self.res), self.grid, self.safe, gp, gs, g],
                              outputs=list(self.out), device=self.device, record_cmd=True)

    def expand(self, p, v, window):
        self.node_np[0:3] = p
        self.node_np[3:6] = v
        self.win_np[0] = window[0]
        self.win_np[1] = min(window[1], self._n_guide) if self._n_guide else 0
        self._cmd.launch()
        return self.views


class VdTest:
    """The VD equivalence test of one map, clearance and step (_vd_pairs): path A against
    many paths B in one launch, a thread a pair. ``first(a, bs, ns)`` -> index of the first
    B equivalent to A, or -1; a and each b are (points (P, 3) m, cumulative arc length
    (P,) m), ns the resampling points per pair. Buffers and a recorded launch are kept
    between calls (~1500 calls a forest query: building arrays was most of their cost)."""

    def __init__(self, step: float, origin, res: float, shape, safe):
        self.args = (f64(step), wp.vec3d(*(float(x) for x in origin)), f64(res), wp.vec3i(*(int(x) for x in shape)),
                     safe)
        self._caps = (0, 0, 0)

    def _grow(self, na: int, nb: int, m: int):
        dev = "cpu"
        ca_, cb_, cm_ = (max(c, 2 * x, 64) for c, x in zip(self._caps, (na, nb, m)))
        self.bufs = (wp.empty(ca_, dtype=wp.vec3d, device=dev), wp.empty(ca_, dtype=wp.float64, device=dev),
                     wp.empty(cb_, dtype=wp.vec3d, device=dev), wp.empty(cb_, dtype=wp.float64, device=dev),
                     wp.empty(cm_ + 1, dtype=wp.int32, device=dev), wp.empty(cm_, dtype=wp.int32, device=dev),
                     wp.empty(cm_, dtype=wp.int32, device=dev))
        self.views = [b.numpy() for b in self.bufs]  # CPU arrays: host views
        pa, ca, pb, cb, ob, n, out = self.bufs
        self._cmd = wp.launch(_vd_pairs, dim=cm_, inputs=[pa, ca, 0, pb, cb, ob, n, *self.args], outputs=[out],
                              device=dev, record_cmd=True)
        self._caps = (ca_, cb_, cm_)

    def first(self, a, bs, ns) -> int:
        m = len(bs)
        if m == 0:
            return -1
        na = len(a[1])
        lens = [len(b[1]) for b in bs]
        nb = int(sum(lens))
        if na > self._caps[0] or nb > self._caps[1] or m > self._caps[2]:
            self._grow(na, nb, m)
        pa, ca, pb, cb, ob, n, out = self.views
        pa[:na] = a[0]
        ca[:na] = a[1]
        o = 0
        ob[0] = 0
        for i, b in enumerate(bs):
            pb[o:o + lens[i]] = b[0]
            cb[o:o + lens[i]] = b[1]
            o += lens[i]
            ob[i + 1] = o
        n[:m] = ns
        self._cmd.set_param_by_name("na", na)
        self._cmd.set_dim(m)
        self._cmd.launch()
        hit = np.flatnonzero(out[:m])
        return int(hit[0]) if hit.size else -1
