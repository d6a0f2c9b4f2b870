"""The whole kinodynamic A* (rapid_app.planning.kinodynamic) as one Warp kernel: a thread
runs one search from its first pop to its last, so a search costs no Python per node.

Per node the Python search paid a launch of the expansion kernel and ~40 small numpy and
dict operations (~0.3 ms a node on the development CPU, most of a forest query's time).
Here the heap (binary, ordered by (f, node index) as Python's heapq of (f, index) tuples),
the closed set and the best cost per cell (one open-addressing hash table), the node pool,
the children (the functions ``kino_expand._child`` is made of, the expansion kernel's) and the
analytic shot with its two-sided guide-tube test are all in the kernel, in float64, with
the rules of KinodynamicAstar.search in the same order. The Python search stays as the
reference the tests compare against (same expansions, same path).

Batched: thread b runs search b with its own start, v0, goal, guide and geodesic steps,
in its own slice of the pools (``cap`` nodes). A search whose nodes would overflow its
pool stops with status POOL (the caller reruns it in Python). Host planner: the CPU.

World frame ENU, metres, seconds; grids follow EsdfMap (lattice cells between voxel
centres ``origin + (index + 0.5) * res``).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .kino_expand import (_cell, _child_motion, _geo_bound, _guide_near, _key_cell, _motion_safe, _piece, _safe_skip,
                          _shot_yaw_ok, _yaw_rate_ok, heuristic_at)

wp.set_module_options({"enable_backward": False})

f64 = wp.float64

# out status
FOUND_SHOT = 0      # ended by an analytic shot from end_node
FOUND_GOAL = 1      # end_node within the goal tolerance
EXHAUSTED = 2       # heap empty
BUDGET = 3          # max_expansions reached
POOL = 4            # node pool full: rerun on the host

_HASH_MUL = wp.constant(wp.uint64(0x9E3779B97F4A7C15))


@wp.func
def _cell_key(i: wp.vec3i) -> wp.int64:
    # rapid_app.planning.kinodynamic._cell_key
    return (wp.int64(i[0]) * wp.int64(1000003) + wp.int64(i[1])) * wp.int64(1000003) + wp.int64(i[2])


@wp.func
def _slot(keys: wp.array(dtype=wp.int64), base: int, mask: int, key: wp.int64) -> int:
    """Slot of ``key`` in the table slice [base, base + mask], or of the empty slot where it
    would go (stored keys are key + 1: 0 marks empty)."""
    h = int((wp.uint64(key) * _HASH_MUL) >> wp.uint64(33)) & mask
    while True:
        k = keys[base + h]
        if k == wp.int64(0) or k == key + wp.int64(1):
            return base + h
        h = (h + 1) & mask
    return base


@wp.func
def _search_left(gs: wp.array(dtype=wp.float64), g0: int, ng: int, value: wp.float64) -> int:
    """numpy.searchsorted(gs[g0:g0 + ng], value, side="left") (a linear walk: the guide's
    arc lengths are sorted)."""
    i = int(0)
    while i < ng and gs[g0 + i] < value:
        i = i + 1
    return i


@wp.func
def _near_point_from(q: wp.vec3d, pts: wp.array(dtype=wp.vec3d), i0: int, i1: int, h: int, tube: wp.float64) -> int:
    """Index of a point of pts[i0:i1] within tube of q, -1 if none: scanned from h up, then
    from i0 to h. Consecutive shot samples match guide points in order, so starting at the
    last match finds the next in a few steps instead of a walk from i0 (the answer, some
    point or none, does not depend on where the scan starts)."""
    for i in range(h, i1):
        if wp.length(q - pts[i]) <= tube:
            return i
    for i in range(i0, wp.min(h, i1)):
        if wp.length(q - pts[i]) <= tube:
            return i
    return -1


@wp.func
def _near_shot_from(g: wp.vec3d, p: wp.vec3d, v: wp.vec3d, c2: wp.vec3d, c3: wp.vec3d, ns: int, T: wp.float64,
                    h: int, tube: wp.float64) -> int:
    """Index of one of the shot's ns samples within tube of g, -1 if none: scanned from
    sample h up, then from 0 to h (as _near_point_from)."""
    for k in range(h, ns):
        if wp.length(_shot_pos(p, v, c2, c3, _sample_t(k, ns, T)) - g) <= tube:
            return k
    for k in range(0, wp.min(h, ns)):
        if wp.length(_shot_pos(p, v, c2, c3, _sample_t(k, ns, T)) - g) <= tube:
            return k
    return -1


@wp.func
def _less(fa: wp.float64, ia: int, fb: wp.float64, ib: int) -> bool:
    return fa < fb or (fa == fb and ia < ib)


@wp.func
def _heap_push(hf: wp.array(dtype=wp.float64), hi: wp.array(dtype=wp.int32), base: int, n: int,
               f: wp.float64, idx: int):
    j = int(n)
    while j > 0:
        par = (j - 1) / 2
        if _less(f, idx, hf[base + par], int(hi[base + par])):
            hf[base + j] = hf[base + par]
            hi[base + j] = hi[base + par]
            j = par
        else:
            break
    hf[base + j] = f
    hi[base + j] = wp.int32(idx)


@wp.func
def _heap_pop(hf: wp.array(dtype=wp.float64), hi: wp.array(dtype=wp.int32), base: int, n: int) -> int:
    """Remove the least (f, index) of a heap of n > 0 entries; returns its node index."""
    top = int(hi[base])
    m = n - 1
    f = hf[base + m]
    idx = int(hi[base + m])
    j = int(0)
    while True:
        c = 2 * j + 1
        if c >= m:
            break
        if c + 1 < m and _less(hf[base + c + 1], int(hi[base + c + 1]), hf[base + c], int(hi[base + c])):
            c = c + 1
        if _less(hf[base + c], int(hi[base + c]), f, idx):
            hf[base + j] = hf[base + c]
            hi[base + j] = hi[base + c]
            j = c
        else:
            break
    if m > 0:
        hf[base + j] = f
        hi[base + j] = wp.int32(idx)
    return top


@wp.func
def _q(T: wp.float64, a: wp.float64, b: wp.float64, c: wp.float64, d: wp.float64) -> wp.float64:
    T2 = T * T
    return a * T2 * T2 + b * T2 + c * T + d


@wp.func
def _dq(T: wp.float64, a: wp.float64, b: wp.float64, c: wp.float64) -> wp.float64:
    return f64(4.0) * a * T * T * T + f64(2.0) * b * T + c


@wp.func
def _bisect(lo: wp.float64, hi: wp.float64, a: wp.float64, b: wp.float64, c: wp.float64, d: wp.float64,
            deriv: int) -> wp.float64:
    flo = wp.where(deriv == 0, _q(lo, a, b, c, d), _dq(lo, a, b, c))
    for _it in range(200):
        mid = f64(0.5) * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        fm = wp.where(deriv == 0, _q(mid, a, b, c, d), _dq(mid, a, b, c))
        if (fm < f64(0.0)) == (flo < f64(0.0)):
            lo = mid
            flo = fm
        else:
            hi = mid
    return f64(0.5) * (lo + hi)


@wp.func
def _shot_J(T: wp.float64, dd: wp.float64, dv: wp.float64, vv: wp.float64, rho: wp.float64) -> wp.float64:
    return f64(12.0) * dd / (T * T * T) - f64(12.0) * dv / (T * T) + f64(4.0) * vv / T + rho * T


@wp.func
def _shot_time(d: wp.vec3d, v0: wp.vec3d, rho: wp.float64, t_lb: wp.float64) -> wp.float64:
    """kinodynamic._shot_time: the positive real roots of rho T^4 - 4 vv T^2 + 24 dv T -
    36 dd (raised to t_lb), and t_lb itself, the one of least J. The quartic's f'' has one
    positive zero, so f' has at most two positive roots and f at most one root on each of
    the three monotone pieces between 0, them, and a Cauchy bound: bisection finds them."""
    dd = wp.dot(d, d)
    dv = wp.dot(d, v0)
    vv = wp.dot(v0, v0)
    zero = f64(0.0)
    a = rho
    b = f64(-4.0) * vv
    c = f64(24.0) * dv
    e = f64(-36.0) * dd
    best_t = f64(-1.0)
    best_j = f64(0.0)
    if t_lb > zero:
        best_t = t_lb
        best_j = _shot_J(t_lb, dd, dv, vv, rho)
    bf = f64(1.0) + wp.max(wp.abs(b), wp.max(wp.abs(c), wp.abs(e))) / a
    ti = wp.sqrt(-b / (f64(6.0) * a))  # f'' = 12 a T^2 + 2 b
    a1 = zero
    a2 = zero
    if _dq(ti, a, b, c) < zero:
        bd = f64(1.0) + wp.max(f64(2.0) * wp.abs(b), wp.abs(c)) / (f64(4.0) * a)
        a2 = _bisect(ti, wp.max(bd, ti), a, b, c, e, 1)
        if _dq(zero, a, b, c) > zero:
            a1 = _bisect(zero, ti, a, b, c, e, 1)
    for piece in range(3):
        lo, hi = _piece(piece, a1, a2, bf)
        if hi > lo:
            flo = _q(lo, a, b, c, e)
            fhi = _q(hi, a, b, c, e)
            if (flo < zero) != (fhi < zero):
                r = _bisect(lo, hi, a, b, c, e, 0)
                if r > zero:
                    t = wp.max(r, t_lb)
                    j = _shot_J(t, dd, dv, vv, rho)
                    if best_t < zero or j < best_j:
                        best_t = t
                        best_j = j
    if best_t < zero:
        best_t = wp.max(t_lb, f64(1e-3))
    return best_t


@wp.func
def _shot_pos(p: wp.vec3d, c1: wp.vec3d, c2: wp.vec3d, c3: wp.vec3d, t: wp.float64) -> wp.vec3d:
    # numpy's p + c1 t + c2 t**2 + c3 t**3, left to right
    return ((p + c1 * t) + c2 * (t * t)) + c3 * wp.pow(t, f64(3.0))


@wp.func
def _sample_t(k: int, n: int, T: wp.float64) -> wp.float64:
    # numpy.linspace(0, T, n)[k]
    if k == n - 1:
        return T
    return f64(k) * (T / f64(n - 1))


@wp.kernel
def _search(
    starts: wp.array(dtype=wp.vec3d),     # (B,) m
    v0s: wp.array(dtype=wp.vec3d),        # (B,) m/s
    goals: wp.array(dtype=wp.vec3d),      # (B,) m
    h0s: wp.array(dtype=wp.float64),      # (B,) unweighted heuristic at the start
    s0s: wp.array(dtype=wp.float64),      # (B,) guide progress of the start
    gofs: wp.array(dtype=wp.int32),       # (B + 1,) guide offsets into gpts/gs (empty: no guide)
    gpts: wp.array(dtype=wp.vec3d),
    gs: wp.array(dtype=wp.float64),
    geo: wp.array4d(dtype=wp.int32),      # (B, cx, cy, cz) geodesic steps, or (B, 1, 1, 1) unused
    use_geo: int,
    coarse: int,
    cm: wp.float64,
    U: wp.array(dtype=wp.vec3d),
    tau: wp.array(dtype=wp.float64),
    ucost: wp.array(dtype=wp.float64),    # (|u|^2 + rho) tau per primitive
    nmax: int,                            # clearance samples a primitive at most
    origin: wp.vec3d,
    res: wp.float64,
    grid: wp.vec3i,
    safe: wp.array3d(dtype=wp.uint8),
    prm: wp.array(dtype=wp.float64),      # v_max, a_max, rho, key res, weight, goal tol, shot radius, tube, ahead,
    # heading speed min, yaw rate limit
    iprm: wp.array(dtype=wp.int32),       # max expansions, shot_every, cap, hash mask
    # work and out
    node_p: wp.array(dtype=wp.vec3d),
    node_v: wp.array(dtype=wp.vec3d),
    node_g: wp.array(dtype=wp.float64),
    node_s: wp.array(dtype=wp.float64),
    node_par: wp.array(dtype=wp.int32),
    node_c: wp.array(dtype=wp.int32),
    heap_f: wp.array(dtype=wp.float64),
    heap_i: wp.array(dtype=wp.int32),
    hkeys: wp.array(dtype=wp.int64),
    hbest: wp.array(dtype=wp.float64),
    hclosed: wp.array(dtype=wp.uint8),
    out_i: wp.array2d(dtype=wp.int32),    # (B, 4): status, end node, expansions, node count
    out_shot: wp.array2d(dtype=wp.float64),  # (B, 13): c1 (3), c2 (3), c3 (3), T, guide read whole (1 / 0), -, -
):
    b = wp.tid()
    v_max = prm[0]
    a_max = prm[1]
    rho = prm[2]
    kres = prm[3]
    w = prm[4]
    goal_tol = prm[5]
    shot_radius = prm[6]
    tube = prm[7]
    ahead = prm[8]
    hsm = prm[9]
    wlim = prm[10]
    max_exp = int(iprm[0])
    shot_every = int(iprm[1])
    cap = int(iprm[2])
    mask = int(iprm[3])
    nb = b * cap
    hb = b * (mask + 1)
    nx = grid[0]
    ny = grid[1]
    nz = grid[2]
    goal = goals[b]
    g0 = int(gofs[b])
    g1 = int(gofs[b + 1])
    ng = g1 - g0
    use_guide = ng > 0
    for i in range(mask + 1):
        hkeys[hb + i] = wp.int64(0)
        hclosed[hb + i] = wp.uint8(0)
    start = starts[b]
    node_p[nb] = start
    node_v[nb] = v0s[b]
    node_g[nb] = f64(0.0)
    node_s[nb] = s0s[b]
    node_par[nb] = -1
    node_c[nb] = -1
    nn = int(1)
    k0 = _cell_key(wp.vec3i(int(wp.floor((start[0] - origin[0]) / kres)), int(wp.floor((start[1] - origin[1]) / kres)),
                             int(wp.floor((start[2] - origin[2]) / kres))))
    sl = _slot(hkeys, hb, mask, k0)
    hkeys[sl] = k0 + wp.int64(1)
    hbest[sl] = f64(0.0)
    heap_f[nb] = w * h0s[b]
    heap_i[nb] = 0
    nh = int(1)
    status = int(EXHAUSTED)
    end_node = int(-1)
    expansions = int(0)
    shots = int(0)
    C = U.shape[0]
    while nh > 0:
        n = _heap_pop(heap_f, heap_i, nb, nh)
        nh = nh - 1
        p = node_p[nb + n]
        v = node_v[nb + n]
        kn = _cell_key(wp.vec3i(int(wp.floor((p[0] - origin[0]) / kres)), int(wp.floor((p[1] - origin[1]) / kres)),
                                int(wp.floor((p[2] - origin[2]) / kres))))
        sl = _slot(hkeys, hb, mask, kn)
        if hkeys[sl] != wp.int64(0) and hclosed[sl] != wp.uint8(0):
            continue
        if hkeys[sl] == wp.int64(0):
            hkeys[sl] = kn + wp.int64(1)
            hbest[sl] = f64(1.0e300)
        hclosed[sl] = wp.uint8(1)
        dist = wp.length(goal - p)
        if dist <= shot_radius or n == 0:
            shots = shots + 1
            if n == 0 or dist <= f64(2.0) or shots % shot_every == 1 or shot_every <= 1:
                # ---- analytic shot (kinodynamic._try_shot) ----
                d = goal - p
                t0 = _shot_time(d, v, rho, dist / v_max)
                found = bool(False)
                for m in range(3):
                    T = f64(t0)
                    if m == 1:
                        T = f64(1.5) * t0
                    elif m == 2:
                        T = f64(2.0) * t0
                    c2 = (f64(3.0) * d - f64(2.0) * v * T) / (T * T)
                    c3 = (v * T - f64(2.0) * d) / wp.pow(T, f64(3.0))
                    acc0 = f64(2.0) * c2
                    acc1 = f64(2.0) * c2 + f64(6.0) * c3 * T
                    if wp.max(wp.length(acc0), wp.length(acc1)) > a_max * f64(1.0 + 1e-9):
                        continue
                    # path length bound (kinodynamic._try_shot): the speed is within the
                    # tent min(|v| + a_max t, a_max (T - t)), so its peak is (|v| + a_max T) / 2
                    bound = f64(0.5) * (wp.length(v) + a_max * T) * T
                    ns = int(wp.ceil(bound / (f64(0.5) * res))) + 2
                    ok = bool(True)
                    for k in range(ns):
                        t = _sample_t(k, ns, T)
                        vel = (v + f64(2.0) * c2 * t) + f64(3.0) * c3 * (t * t)
                        if wp.length(vel) > v_max * f64(1.0 + 1e-9):
                            ok = False
                            break
                        if not _shot_yaw_ok(vel, f64(2.0) * c2 + f64(6.0) * c3 * t, hsm, wlim):
                            ok = False
                            break
                    if not ok:
                        continue
                    # the speed peak bounds the way between samples: skip those a safe
                    # distance proves (kino_expand._safe_skip)
                    step_len = f64(0.5) * (wp.length(v) + a_max * T) * (T / f64(ns - 1))
                    # (a counted loop, as kino_expand._motion_safe)
                    nxt = int(0)
                    for k in range(ns):
                        if k >= nxt:
                            q = _shot_pos(p, v, c2, c3, _sample_t(k, ns, T))
                            idx, inside = _cell(q, origin, res, nx, ny, nz)
                            sd = wp.uint8(0)
                            if inside:
                                sd = safe[idx[0], idx[1], idx[2]]
                            if sd == wp.uint8(0):
                                ok = False
                                break
                            nxt = k + _safe_skip(sd, res, step_len, ns - k)
                    if not ok:
                        continue
                    if use_guide:
                        # two-sided tube (kinodynamic._shot_in_tube); it reads the guide past the
                        # expansion windows, so a failed search's result then depends on all of it
                        out_shot[b, 10] = f64(1.0)
                        s_par = node_s[nb + n]
                        i0 = wp.min(_search_left(gs, g0, ng, s_par - tube), ng - 1)
                        hint = g0 + i0
                        for k in range(ns):
                            hint = _near_point_from(_shot_pos(p, v, c2, c3, _sample_t(k, ns, T)), gpts, g0 + i0,
                                                    g0 + ng, hint, tube)
                            if hint < 0:
                                ok = False
                                break
                        if ok:
                            hi_s = s_par + tube
                            kh = int(0)
                            for gi in range(ng):
                                if gs[g0 + gi] >= hi_s:
                                    kh = _near_shot_from(gpts[g0 + gi], p, v, c2, c3, ns, T, kh, tube)
                                    if kh < 0:
                                        ok = False
                                        break
                    if not ok:
                        continue
                    out_shot[b, 0] = v[0]
                    out_shot[b, 1] = v[1]
                    out_shot[b, 2] = v[2]
                    out_shot[b, 3] = c2[0]
                    out_shot[b, 4] = c2[1]
                    out_shot[b, 5] = c2[2]
                    out_shot[b, 6] = c3[0]
                    out_shot[b, 7] = c3[1]
                    out_shot[b, 8] = c3[2]
                    out_shot[b, 9] = T
                    found = True
                    break
                if found:
                    status = FOUND_SHOT
                    end_node = n
                    break
        if dist <= goal_tol:
            status = FOUND_GOAL
            end_node = n
            break
        if expansions >= max_exp:
            status = BUDGET
            break
        expansions = expansions + 1
        w0 = int(0)
        w1 = int(0)
        s_n = node_s[nb + n]
        if use_guide:
            # _Guide.window(s - tube, s + ahead): searchsorted left / right, at least one point
            hi_s = s_n + ahead
            i0 = _search_left(gs, g0, ng, s_n - tube)
            i1 = int(i0)
            while i1 < ng and gs[g0 + i1] <= hi_s:
                i1 = i1 + 1
            i1 = wp.max(i1, i0 + 1)
            w0 = wp.min(i0, ng - 1)
            w1 = wp.min(i1, ng)
        gn = node_g[nb + n]
        pool_full = bool(False)
        for c in range(C):
            # kino_expand._child's values (its parts), each computed only once the child has passed
            # the tests before it, so rejected children cost little. A child is kept when it
            # passes them all and no test writes anything, so their order (cheapest first:
            # speed, closed, cost, reach, tube, then the clearance samples) changes no result;
            # against the Python search's order (speed, closed, safe, tube, reach, cost) the
            # kernel time on the replayed searches fell 18-26 % (interleaved, medians of 4).
            p1, v1 = _child_motion(p, v, U[c], tau[c])
            if not (wp.length(v1) <= v_max * f64(1.0 + 1e-9)) or not _yaw_rate_ok(v, U[c], tau[c], hsm, wlim):
                continue
            kc = _cell_key(_key_cell(p1, origin, kres))
            sc = _slot(hkeys, hb, mask, kc)
            present = hkeys[sc] != wp.int64(0)
            if present and hclosed[sc] != wp.uint8(0):
                continue
            g1c = gn + ucost[c]
            if present and g1c >= hbest[sc]:
                continue
            lb = f64(0.0)
            if use_geo != 0:
                reach, lb = _geo_bound(p1, origin, res, grid, coarse, cm, geo, b)
                if not reach:
                    continue
            s1 = f64(0.0)
            if use_guide:
                dg, s1 = _guide_near(p1, w0 + g0, w1 + g0, gpts, gs)
                if not (dg <= tube):
                    continue
            if not _motion_safe(p, v, U[c], tau[c], nmax, origin, res, grid, safe):
                continue
            if nn >= cap:
                pool_full = True
                break
            h1 = heuristic_at(goal - p1, v1, rho, v_max, lb)
            hkeys[sc] = kc + wp.int64(1)
            hbest[sc] = g1c
            hclosed[sc] = wp.uint8(0)
            node_p[nb + nn] = p1
            node_v[nb + nn] = v1
            node_g[nb + nn] = g1c
            node_s[nb + nn] = s1
            node_par[nb + nn] = wp.int32(n)
            node_c[nb + nn] = wp.int32(c)
            _heap_push(heap_f, heap_i, nb, nh, g1c + w * h1, nn)
            nh = nh + 1
            nn = nn + 1
        if pool_full:
            status = POOL
            break
    out_i[b, 0] = status
    out_i[b, 1] = end_node
    out_i[b, 2] = expansions
    out_i[b, 3] = nn


class SearchKernel:
    """Buffers of _search for one KinodynamicAstar (one map, one set of primitives): U
    (C, 3) m/s^2, tau (C,) s, nmax clearance samples a primitive at most, the map's origin (3,) m, res m,
    value grid shape and safe cells (a uint8 Warp array on the CPU), the search
    parameters ``prm`` (v_max, a_max, lambda_time, key resolution, heuristic weight,
    goal tolerance, shot radius, guide tube, guide look-ahead, heading speed floor, yaw
    rate limit: kino_expand._yaw_rate_ok, a large number for none) and ``iprm`` (max
    expansions, shot_every). ``cap``: nodes a search may hold before it stops with POOL."""

    def __init__(self, U, tau, nmax: int, origin, res: float, shape, safe, *, prm, iprm, cap: int):
        dev = "cpu"
        U = np.asarray(U, np.float64)
        tau = np.asarray(tau, np.float64)
        self.U = wp.array(U, dtype=wp.vec3d, device=dev)
        self.tau = wp.array(tau, dtype=wp.float64, device=dev)
        # the Python search's g increment, ((U * U).sum(1) + rho) * tau, bit for bit
        self.ucost = wp.array(((U * U).sum(1) + float(prm[2])) * tau, dtype=wp.float64, device=dev)
        self.nmax = int(nmax)
        self.origin = wp.vec3d(*(float(x) for x in np.asarray(origin, np.float64)))
        self.res = float(res)
        self.grid = wp.vec3i(*(int(x) for x in shape))
        self.safe = safe
        self.cap = int(cap)
        hcap = 1
        while hcap < 2 * self.cap:
            hcap *= 2
        self.hcap = hcap
        self.prm = wp.array(np.asarray(prm, np.float64), dtype=wp.float64, device=dev)
        self.iprm = wp.array(np.array([int(iprm[0]), int(iprm[1]), self.cap, hcap - 1], np.int32), dtype=wp.int32,
                             device=dev)
        self._B = 0

    def _buffers(self, B: int):
        if B <= self._B:
            return
        dev, n, h = "cpu", B * self.cap, B * self.hcap
        self.node = (wp.empty(n, dtype=wp.vec3d, device=dev), wp.empty(n, dtype=wp.vec3d, device=dev),
                     wp.empty(n, dtype=wp.float64, device=dev), wp.empty(n, dtype=wp.float64, device=dev),
                     wp.empty(n, dtype=wp.int32, device=dev), wp.empty(n, dtype=wp.int32, device=dev),
                     wp.empty(n, dtype=wp.float64, device=dev), wp.empty(n, dtype=wp.int32, device=dev),
                     wp.empty(h, dtype=wp.int64, device=dev), wp.empty(h, dtype=wp.float64, device=dev),
                     wp.empty(h, dtype=wp.uint8, device=dev))
        self._B = B

    def run(self, starts, v0s, goals, h0s, s0s, guides, geo, cm: float, coarse: int):
        """B searches in one launch. starts, v0s, goals (B, 3); h0s, s0s (B,); guides: B
        entries of (dense points (G, 3), arc length (G,)) or None; geo: (B, cx, cy, cz)
        int32 geodesic steps or None, with coarse cell cm m of ``coarse`` lattice cells.
        Returns a list of B dicts: status, end (node index), expansions, nodes, host
        copies of the search's nodes (p, v, g, guide progress s, par, prim) and shot (v, c2,
        c3, T), and ``guide_whole``: a shot's tube test read the guide beyond the windows of
        the expanded nodes (which read it only up to their progress + look-ahead)."""
        dev = "cpu"
        starts = np.asarray(starts, np.float64).reshape(-1, 3)
        B = len(starts)
        self._buffers(B)
        offs = [0]
        pts, ss = [], []
        for g in guides:
            if g is not None:
                pts.append(np.asarray(g[0], np.float64).reshape(-1, 3))
                ss.append(np.asarray(g[1], np.float64).reshape(-1))
            offs.append(offs[-1] + (0 if g is None else len(g[1])))
        gp = np.concatenate(pts) if pts else np.zeros((1, 3))
        gs = np.concatenate(ss) if ss else np.zeros(1)
        use_geo = geo is not None
        geo_a = np.ascontiguousarray(geo if use_geo else np.zeros((B, 1, 1, 1)), np.int32)
        out_i = wp.zeros((B, 4), dtype=wp.int32, device=dev)
        out_shot = wp.zeros((B, 13), dtype=wp.float64, device=dev)
        wp.launch(_search, dim=B, inputs=[
            wp.array(starts, dtype=wp.vec3d, device=dev),
            wp.array(np.asarray(v0s, np.float64).reshape(-1, 3), dtype=wp.vec3d, device=dev),
            wp.array(np.asarray(goals, np.float64).reshape(-1, 3), dtype=wp.vec3d, device=dev),
            wp.array(np.asarray(h0s, np.float64).reshape(-1), dtype=wp.float64, device=dev),
            wp.array(np.asarray(s0s, np.float64).reshape(-1), dtype=wp.float64, device=dev),
            wp.array(np.asarray(offs, np.int32), dtype=wp.int32, device=dev),
            wp.array(gp, dtype=wp.vec3d, device=dev), wp.array(gs, dtype=wp.float64, device=dev),
            wp.array(geo_a, dtype=wp.int32, device=dev), int(use_geo), int(coarse), f64(cm),
            self.U, self.tau, self.ucost, self.nmax, self.origin, f64(self.res), self.grid, self.safe,
            self.prm, self.iprm], outputs=[*self.node, out_i, out_shot], device=dev)
        oi, osh = out_i.numpy(), out_shot.numpy()
        p, v, g, s, par, prim = (a.numpy() for a in self.node[:6])
        res = []
        for b in range(B):
            n = int(oi[b, 3])
            sl = slice(b * self.cap, b * self.cap + n)
            res.append(dict(status=int(oi[b, 0]), end=int(oi[b, 1]), expansions=int(oi[b, 2]), nodes=n,
                            p=p[sl].copy(), v=v[sl].copy(), g=g[sl].copy(), s=s[sl].copy(), par=par[sl].copy(),
                            prim=prim[sl].copy(), shot=osh[b, :10].copy(), guide_whole=bool(osh[b, 10] != 0)))
        return res
