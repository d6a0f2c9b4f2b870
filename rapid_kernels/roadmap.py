"""The topological planner's visibility-deformation roadmap (rapid_app.planning.topo,
``TopoPlanner.build_roadmap``) as one Warp thread: the sample loop, its lines of sight to
the guards and the VD test of each new connector against those of its guard pair, with
no Python per sample.

Per sample q, in order (Algorithm 2, Fast-Planner's createGraph): find the first two
guards q sees (segments q -> guard, the planner's line of sight); none: q becomes a
guard; one: q is dropped; two (g1, g2): the connector path (g1, q, g2) is compared with
the connectors of the same pair in creation order, and the first VD-equivalent one keeps
the shorter of the two paths; with none equivalent, q is a new connector. The same rules
as the Python loop, which stays as the tests' reference (same guards and connectors).
Host planner: the CPU. World frame, metres; grids follow EsdfMap.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .kino_expand import _segment_free, vd_equivalent

wp.set_module_options({"enable_backward": False})

f64 = wp.float64


@wp.func
def _set_path(p: wp.array(dtype=wp.vec3d), c: wp.array(dtype=wp.float64), o: int, a: wp.vec3d, q: wp.vec3d,
              b: wp.vec3d):
    # Points (a, q, b) at p[o:o + 3] and their cumulative arc length (topo._profile's).
    p[o] = a
    p[o + 1] = q
    p[o + 2] = b
    l1 = wp.length(q - a)
    c[o] = f64(0.0)
    c[o + 1] = l1
    c[o + 2] = l1 + wp.length(b - q)


@wp.kernel
def _build_roadmap(
    pts: wp.array(dtype=wp.vec3d),       # (n, 3) free samples, in order
    step: wp.float64, origin: wp.vec3d, res: wp.float64, grid: wp.vec3i,
    safe_los: wp.array3d(dtype=wp.uint8),  # safe cells at the roadmap clearance
    safe_vd: wp.array3d(dtype=wp.uint8),   # safe cells at the VD clearance
    vd_points: int,                        # resampling points of the VD test (0: by length)
    # In / out (counts[0] guards, counts[1] connectors):
    counts: wp.array(dtype=wp.int32),
    guards: wp.array(dtype=wp.vec3d),
    cpts: wp.array(dtype=wp.vec3d),        # connector c's path at [3c, 3c + 3)
    ccum: wp.array(dtype=wp.float64),
    cg1: wp.array(dtype=wp.int32),
    cg2: wp.array(dtype=wp.int32),
    # Scratch (3,): the candidate path
    newp: wp.array(dtype=wp.vec3d),
    newc: wp.array(dtype=wp.float64),
):
    ng = int(counts[0])
    nc = int(counts[1])
    two_res = f64(2.0) * res
    for i in range(pts.shape[0]):
        q = pts[i]
        g1 = int(-1)
        g2 = int(-1)
        for j in range(ng):
            if _segment_free(q, guards[j], step, origin, res, grid, safe_los):
                if g1 < 0:
                    g1 = j
                else:
                    g2 = j
                    break
        if g1 < 0:
            guards[ng] = q
            ng = ng + 1
            continue
        if g2 < 0:
            continue
        _set_path(newp, newc, 0, guards[g1], q, guards[g2])
        la = newc[2]
        hit = int(-1)
        for c in range(nc):
            if cg1[c] == g1 and cg2[c] == g2:
                N = vd_points
                if N <= 0:
                    N = wp.max(10, int(wp.ceil(wp.max(la, ccum[3 * c + 2]) / two_res)))
                if vd_equivalent(newp, newc, 0, 3, cpts, ccum, 3 * c, 3 * c + 3, N, step, origin, res, grid,
                                 safe_vd):
                    hit = c
                    break
        if hit >= 0:
            if la < ccum[3 * hit + 2]:
                _set_path(cpts, ccum, 3 * hit, guards[g1], q, guards[g2])
        else:
            _set_path(cpts, ccum, 3 * nc, guards[g1], q, guards[g2])
            cg1[nc] = wp.int32(g1)
            cg2[nc] = wp.int32(g2)
            nc = nc + 1
    counts[0] = wp.int32(ng)
    counts[1] = wp.int32(nc)


class RoadmapKernel:
    """A roadmap being built on one map (the CPU): guards and connectors kept in Warp
    arrays between calls, so a retry adds its samples to the roadmap so far. ``step`` m,
    the map's origin (3,) m, res m and value grid shape, the safe cells (uint8 Warp arrays
    on the CPU) at the roadmap and the VD clearances, ``vd_points`` (0: by length).
    ``add(pts)`` runs the sample loop over pts (n, 3) m; ``guards`` (G, 3) and
    ``connectors`` [[position (3,), g1, g2], ...] read the result."""

    def __init__(self, start, goal, *, step: float, origin, res: float, shape, safe_los, safe_vd, vd_points: int):
        self.args = (f64(step), wp.vec3d(*(float(x) for x in origin)), f64(res), wp.vec3i(*(int(x) for x in shape)),
                     safe_los, safe_vd, int(vd_points))
        self.counts = wp.array(np.array([2, 0], np.int32), dtype=wp.int32, device="cpu")
        self._alloc(64, np.stack([np.asarray(start, np.float64), np.asarray(goal, np.float64)]))
        self.newp = wp.zeros(3, dtype=wp.vec3d, device="cpu")
        self.newc = wp.zeros(3, dtype=wp.float64, device="cpu")

    def _alloc(self, cap: int, guards=None):
        dev = "cpu"
        old = None if guards is not None else (self.guards.numpy(), self.cpts.numpy(), self.ccum.numpy(),
                                               self.cg1.numpy(), self.cg2.numpy())
        self.cap = cap
        self.guards = wp.zeros(cap, dtype=wp.vec3d, device=dev)
        self.cpts = wp.zeros(3 * cap, dtype=wp.vec3d, device=dev)
        self.ccum = wp.zeros(3 * cap, dtype=wp.float64, device=dev)
        self.cg1 = wp.zeros(cap, dtype=wp.int32, device=dev)
        self.cg2 = wp.zeros(cap, dtype=wp.int32, device=dev)
        if guards is not None:
            self.guards.numpy()[: len(guards)] = guards
        else:
            for dst, src in zip((self.guards, self.cpts, self.ccum, self.cg1, self.cg2), old):
                dst.numpy()[: len(src)] = src  # CPU arrays: numpy() is a view

    def add(self, pts):
        pts = np.ascontiguousarray(np.asarray(pts, np.float64).reshape(-1, 3))
        ng, nc = (int(x) for x in self.counts.numpy())
        need = max(ng, nc) + len(pts) + 1
        if need > self.cap:
            self._alloc(max(2 * self.cap, need))
        if len(pts) == 0:
            return
        wp.launch(_build_roadmap, dim=1, inputs=[wp.array(pts, dtype=wp.vec3d, device="cpu"), *self.args],
                  outputs=[self.counts, self.guards, self.cpts, self.ccum, self.cg1, self.cg2, self.newp, self.newc],
                  device="cpu")

    @property
    def guards_np(self) -> np.ndarray:
        return self.guards.numpy()[: int(self.counts.numpy()[0])].copy()

    @property
    def connectors(self) -> list:
        nc = int(self.counts.numpy()[1])
        p = self.cpts.numpy()[: 3 * nc].reshape(nc, 3, 3)
        g1, g2 = self.cg1.numpy()[:nc], self.cg2.numpy()[:nc]
        return [[p[c, 1].copy(), int(g1[c]), int(g2[c])] for c in range(nc)]


@wp.kernel
def _shorten_paths(
    pts: wp.array(dtype=wp.vec3d),        # the paths' points, concatenated
    offs: wp.array(dtype=wp.int32),       # (P + 1,) path p is pts[offs[p]:offs[p + 1]]
    soff: wp.array(dtype=wp.int32),       # (P + 1,) path p's scratch slice (3 buffers of that size)
    passes: int,
    step: wp.float64, origin: wp.vec3d, res: wp.float64, grid: wp.vec3i,
    safe: wp.array3d(dtype=wp.uint8),
    # Scratch / out: buffer A holds the result, (n_out[p],) points
    buf_a: wp.array(dtype=wp.vec3d),
    buf_b: wp.array(dtype=wp.vec3d),
    buf_d: wp.array(dtype=wp.vec3d),
    n_out: wp.array(dtype=wp.int32),
):
    # Thread per path: TopoPlanner.shorten (densify at the map resolution, then from each
    # kept point the farthest dense point it still sees), ``passes`` times or until a pass
    # changes nothing.
    p = wp.tid()
    s0 = int(soff[p])
    cap = int(soff[p + 1]) - s0
    m = int(offs[p + 1]) - int(offs[p])
    for k in range(m):
        buf_a[s0 + k] = pts[int(offs[p]) + k]
    for _pass in range(passes):
        # densify A -> D
        nd = int(1)
        buf_d[s0] = buf_a[s0]
        for sgi in range(m - 1):
            a = buf_a[s0 + sgi]
            d = buf_a[s0 + sgi + 1] - a
            n = wp.max(1, int(wp.ceil(wp.length(d) / res)))
            for k in range(1, n + 1):
                if nd < cap:
                    buf_d[s0 + nd] = a + (f64(k) / f64(n)) * d
                nd = nd + 1
        nd = wp.min(nd, cap)
        # greedy chords D -> B
        nb = int(1)
        buf_b[s0] = buf_d[s0]
        i = int(0)
        last = nd - 1
        while i < last:
            j = last
            for k in range(i + 1, last + 1):
                if not _segment_free(buf_d[s0 + i], buf_d[s0 + k], step, origin, res, grid, safe):
                    j = k - 1
                    break
            j = wp.max(j, i + 1)
            buf_b[s0 + nb] = buf_d[s0 + j]
            nb = nb + 1
            i = j
        same = nb == m
        if same:
            for k in range(m):
                x = buf_a[s0 + k]
                y = buf_b[s0 + k]
                for ax in range(3):
                    # numpy.allclose(B, A): |b - a| <= 1e-8 + 1e-5 |a|
                    if wp.abs(y[ax] - x[ax]) > f64(1e-8) + f64(1e-5) * wp.abs(x[ax]):
                        same = False
        if same:
            break
        for k in range(nb):
            buf_a[s0 + k] = buf_b[s0 + k]
        m = nb
    n_out[p] = wp.int32(m)


def shorten_paths(paths, *, res: float, step: float, origin, shape, safe, passes: int = 2) -> list:
    """TopoPlanner.shorten of every path of ``paths`` ((P_i, 3) m polylines) in one
    launch, a thread a path: densified at ``res`` m, chords seen through the safe cells
    (uint8 Warp array on the CPU) at samples ``step`` m apart. Returns the shortened
    polylines."""
    if len(paths) == 0:
        return []
    ps = [np.asarray(q, np.float64).reshape(-1, 3) for q in paths]
    lens = np.array([len(q) for q in ps])
    # Scratch per path: the densified first pass bounds the others' points (each pass keeps
    # a subset of its dense points; the next pass densifies chords no longer than the path).
    # (A bound only: the buffers' size, not the kernel's densification.)
    dense = np.array([1 + int(np.maximum(1, np.ceil(np.linalg.norm(np.diff(q, axis=0), axis=1) / res)).sum())
                      for q in ps])
    caps = 2 * dense + lens + 8
    offs = np.concatenate([[0], np.cumsum(lens)]).astype(np.int32)
    soff = np.concatenate([[0], np.cumsum(caps)]).astype(np.int32)
    dev = "cpu"
    tot = int(soff[-1])
    bufs = [wp.empty(tot, dtype=wp.vec3d, device=dev) for _ in range(3)]
    n_out = wp.zeros(len(ps), dtype=wp.int32, device=dev)
    wp.launch(_shorten_paths, dim=len(ps),
              inputs=[wp.array(np.concatenate(ps), dtype=wp.vec3d, device=dev), wp.array(offs, dtype=wp.int32, device=dev),
                      wp.array(soff, dtype=wp.int32, device=dev), int(passes), f64(step),
                      wp.vec3d(*(float(x) for x in origin)), f64(res), wp.vec3i(*(int(x) for x in shape)), safe],
              outputs=[*bufs, n_out], device=dev)
    a, n = bufs[0].numpy(), n_out.numpy()
    return [a[soff[p]: soff[p] + n[p]].copy() for p in range(len(ps))]


@wp.kernel
def _greedy_vd(
    pts: wp.array(dtype=wp.vec3d), cum: wp.array(dtype=wp.float64),   # the paths, concatenated
    offs: wp.array(dtype=wp.int32),                                    # (R + 1,)
    lens: wp.array(dtype=wp.float64),                                  # (R,) path lengths m
    max_keep: int, vd_points: int,
    step: wp.float64, origin: wp.vec3d, res: wp.float64, grid: wp.vec3i, safe: wp.array3d(dtype=wp.uint8),
    keep: wp.array(dtype=wp.int32), n_keep: wp.array(dtype=wp.int32),
):
    # One thread: each path in order is kept unless VD-equivalent to one kept before it,
    # until max_keep are kept (TopoPlanner.search's representatives).
    two_res = f64(2.0) * res
    nk = int(0)
    for r in range(lens.shape[0]):
        if nk >= max_keep:
            break
        hit = bool(False)
        for t in range(nk):
            k = int(keep[t])
            N = vd_points
            if N <= 0:
                N = wp.max(10, int(wp.ceil(wp.max(lens[r], lens[k]) / two_res)))
            if vd_equivalent(pts, cum, int(offs[r]), int(offs[r + 1]), pts, cum, int(offs[k]), int(offs[k + 1]), N,
                             step, origin, res, grid, safe):
                hit = True
                break
        if not hit:
            keep[nk] = wp.int32(r)
            nk = nk + 1
    n_keep[0] = wp.int32(nk)


def greedy_inequivalent(profiles, max_keep: int, *, vd_points: int, step: float, origin, res: float, shape,
                        safe) -> list:
    """Indices of the paths kept by the greedy VD filter: in order, a path is kept unless
    VD-equivalent to one kept before it, at most ``max_keep``. profiles: per path (points
    (P, 3) m, length m, cumulative arc length (P,) m), as TopoPlanner._profile; safe: the
    safe cells (uint8 Warp array on the CPU) at the VD clearance. One launch, one thread."""
    if len(profiles) == 0 or max_keep <= 0:
        return []
    dev = "cpu"
    offs = np.concatenate([[0], np.cumsum([len(p[0]) for p in profiles])]).astype(np.int32)
    keep = wp.zeros(len(profiles), dtype=wp.int32, device=dev)
    n_keep = wp.zeros(1, dtype=wp.int32, device=dev)
    wp.launch(_greedy_vd, dim=1,
              inputs=[wp.array(np.concatenate([p[0] for p in profiles]), dtype=wp.vec3d, device=dev),
                      wp.array(np.concatenate([p[2] for p in profiles]), dtype=wp.float64, device=dev),
                      wp.array(offs, dtype=wp.int32, device=dev),
                      wp.array(np.array([p[1] for p in profiles], np.float64), dtype=wp.float64, device=dev),
                      int(max_keep), int(vd_points), f64(step), wp.vec3d(*(float(x) for x in origin)), f64(res),
                      wp.vec3i(*(int(x) for x in shape)), safe],
              outputs=[keep, n_keep], device=dev)
    return [int(i) for i in keep.numpy()[: int(n_keep.numpy()[0])]]
