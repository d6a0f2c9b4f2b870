"""Topological paths (spec 2.2, Algorithm 2; 7.1): a visibility-deformation roadmap on the
ESDF, the K shortest pairwise VD-inequivalent start-goal paths, each with a homotopy id,
then each class refined by guided kinodynamic A* and B-spline optimisation (Algorithm 4
lines 13-26).

World frame ENU, metres. Free space is the ESDF's *safe* space at ``clearance`` (default
d_min): a point is free when it lies in a lattice cell whose 8 corner values are all
>= clearance (EsdfMap.is_safe), so the trilinear distance there is >= clearance.

* Visibility: a straight segment is visible when samples along it, at most ``step``
  (res / 2) apart, are all free. Between samples the trilinear field can dip by at most
  sqrt(3) * step / 2 (its gradient norm is <= sqrt(3) for a 1-Lipschitz grid), so a
  visible segment keeps distance >= clearance - sqrt(3) res / 4 (0.087 m at 0.2 m) at
  every point; the tests check that bound at fine sampling.
* Roadmap (Algorithm 2, as Fast-Planner's topo_prm builds it): guards at start and goal;
  points sampled uniformly in a box around the start-goal segment (axis along it,
  half-extents L/2 + inflate[0], inflate[1], inflate[2]), in the indoor families first
  moved ``retract_steps`` steps up the ESDF gradient (towards doorways: RETRACT_STEPS),
  and kept where free. A sample that
  sees no guard becomes a guard; one that sees two or more links the first two (in guard
  order) as a connector. Algorithm 2 writes "|V| = 2"; Fast-Planner stops its visibility
  scan at two guards, which is what we do. A connector between guards already linked
  by a VD-equivalent connector is not added; it replaces that one when shorter.
* Guards other than start and goal with one neighbour are dead ends and are pruned;
  simple paths start -> goal are enumerated by depth-first search (neighbours nearest
  the goal first) up to ``max_raw_paths`` and within ``max_dfs_steps`` steps; a start
  that sees the goal adds the straight path. When no path exists the sampling box and the sample count are doubled, up to
  ``retries`` times (Algorithm 4 line 10: retry relaxed).
  Still none: the shortest 6-connected path of safe cells from start to goal
  (``grid_path``, breadth-first on the map at the roadmap clearance) is the one raw path,
  so a query has a class whenever a free path exists (rooms whose doors the samples
  missed); ``TopoResult.grid_fallback`` says so.
* Before shortening (Fast-Planner's pruneEquivalent and selectShortPaths), the raw paths,
  shortest first, are reduced to at most ``max_short_paths`` (25) pairwise VD-inequivalent
  representatives; only those are shortened.
* Shortening (line of sight): the path is densified at ``res`` and walked greedily; from
  each anchor the next anchor is the last dense point before the first one the anchor
  cannot see. Every new segment replaces a sub-path between two of its own points, so
  the length never grows (triangle inequality).
* VD equivalence: two paths are equivalent when, resampled at ``vd_points`` uniform
  arc-length parameters, every pair of corresponding points is mutually visible, here
  at the lower threshold ``vd_clearance`` (0.25 m; Fast-Planner also tests this on the
  obstacles with a small inflation, not at the drone's clearance). At d_min two
  near-identical paths round the same corner were declared distinct: their
  corresponding points are a few cm apart along the path and the chord between them
  cuts the corner at d ~ 0.3-0.45 m. The price: two paths either side of a gap narrower
  than 2 x 0.25 m are one class (the drone cannot use such a gap anyway).
  Paths are taken shortest first; a path equivalent to a kept one is dropped, so the kept
  set is pairwise inequivalent and each class keeps its shortest member. Classes longer
  than ``length_ratio`` x the shortest are dropped (Fast-Planner's ratio_to_short), the
  first ``max_classes`` remain, with homotopy ids 1..K by length.

Failures are results: ``TopoResult.reason`` says why a query has no class.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..config import DIFFICULTY, PlannerConfig
from .bspline_opt import BsplineResult, refine
from .esdf_map import EsdfMap
from .kinodynamic import KinodynamicAstar, KinoParams, KinoResult


@dataclass
class TopoParams:
    """clearance m (None: d_min); inflate (along, lateral, vertical) m; step m (None: res/2)."""

    clearance: float = 0.5
    vd_clearance: float = 0.25   # visibility threshold of the VD test (m)
    max_samples: int = 1000
    inflate: tuple = (3.0, 6.0, 2.0)
    max_raw_paths: int = 300
    max_short_paths: int = 25    # inequivalent raw paths shortened (Fast-Planner's max_raw_path2)
    max_classes: int = 5
    length_ratio: float = 2.5
    vd_points: int = 0           # 0: one per 2 voxels of the longer path, at least 10
    step: float | None = None
    max_path_nodes: int = 40     # DFS depth limit (nodes on a raw path)
    max_dfs_steps: int = 20_000_000  # DFS step budget (rapid_kernels.graph_paths)
    retries: int = 2             # regrow the sampling box x2 when no path is found
    retract_steps: int = 0       # samples moved up the ESDF gradient this many steps (RETRACT_STEPS)
    retract_step: float = 0.25   # m a step

    @staticmethod
    def from_config(p: PlannerConfig, *, family: str | None = None, max_classes: int | None = None) -> "TopoParams":
        k = max_classes if max_classes is not None else max_classes_for(family, p)
        steps = p.topo_retract_steps if p.topo_retract_steps >= 0 else RETRACT_STEPS.get(family, 0)
        return TopoParams(clearance=p.d_min, vd_clearance=p.topo_vd_clearance, max_samples=p.topo_max_samples, inflate=tuple(p.topo_sample_inflate),
                          max_raw_paths=p.topo_max_raw_paths, max_classes=k, length_ratio=p.topo_length_ratio,
                          retract_steps=int(steps), max_dfs_steps=p.topo_max_dfs_steps)


# Families whose roadmaps gain from samples retracted towards the medial axis (a uniform
# sample seldom sees through a 2-3 m door at d_min clearance; three 0.25 m steps up the
# ESDF gradient move samples near walls into doorways and aisle centres). Classes a query
# over 9 queries of `bench global-plan` (CPU, 2026-12-17), 0 -> 3 steps: office 0.56 ->
# 2.22, maze 1.56 -> 3.56, warehouse 2.89 -> 3.56, ruins 6.89 -> 8.67; the open families
# gained nothing or lost up to one class (forest 7.44 -> 6.89, industrial 5.22 -> 4.22),
# so they sample uniformly (docs/planner.md).
RETRACT_STEPS = {"office": 3, "maze": 3, "warehouse": 3, "ruins": 3}


def max_classes_for(family: str | None, p: PlannerConfig | None = None) -> int:
    """K for a scene family by its difficulty (7.1.1: easy 3-5, medium 5-8, hard 6-10)."""
    p = p or PlannerConfig()
    diff = DIFFICULTY.get(family, "medium") if family is not None else "medium"
    return {"easy": p.topo_k_easy, "medium": p.topo_k_medium, "hard": p.topo_k_hard}[diff]


@dataclass
class TopoClass:
    """One VD class: homotopy_id 1..K (by length), path (P, 3) m from start to goal."""

    homotopy_id: int
    path: np.ndarray
    length: float


@dataclass
class TopoResult:
    classes: list
    reason: str
    guards: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    connectors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    raw_paths: int = 0
    samples: int = 0
    time_s: float = 0.0
    grid_fallback: bool = False  # the class came from grid_path (the roadmap had no path)
    dfs_budget_hit: bool = False  # a depth-first search stopped at max_dfs_steps (paths may be missing)

    @property
    def ok(self) -> bool:
        return len(self.classes) > 0


def path_length(path) -> float:
    p = np.asarray(path, np.float64)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def resample(path, n: int) -> np.ndarray:
    """(n, 3) points at uniform arc-length parameters s = 0 .. 1 of a polyline (P, 3)."""
    p = np.asarray(path, np.float64)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return _resample_at(p, cum, n)


def _resample_at(p, cum, n: int, idx=None) -> np.ndarray:
    """resample(p, n)[idx] (all n points when idx is None) from the polyline's points
    (P, 3) and cumulative arc length cum (P,), interpolating only the points asked for."""
    if cum[-1] <= 0:
        return np.repeat(p[:1], n if idx is None else len(idx), axis=0)
    s = np.linspace(0.0, cum[-1], n)
    if idx is not None:
        s = s[idx]
    return np.stack([np.interp(s, cum, p[:, k]) for k in range(3)], axis=1)


class TopoPlanner:
    """Topological roadmap queries on one EsdfMap (module docstring)."""

    def __init__(self, esdf: EsdfMap, params: TopoParams | None = None):
        self.map = esdf
        self.p = params or TopoParams()
        self.step = float(self.p.step) if self.p.step else 0.5 * esdf.res
        self._los = {}  # LineOfSight per clearance
        self._profiles = {}  # id(path) -> (path, (points, length, arc length)) of the current query
        self._vd = None  # VdTest, built at first use
        self._conn_paths = (None, {})  # (connector list, connector index -> its path)
        self._dfs_budget_hit = False  # raw_paths stopped at max_dfs_steps in the current query

    # ---- geometry ---------------------------------------------------------------------------
    def free(self, pts, threshold: float | None = None) -> np.ndarray:
        th = self.p.clearance if threshold is None else threshold
        return self.map.is_safe(np.asarray(pts, np.float64).reshape(-1, 3), th)

    def visible(self, a, b, threshold: float | None = None) -> np.ndarray:
        """(M,) bool: segments a[i] -> b[i] ((M, 3) each, or (3,) broadcast) are free at
        samples at most ``step`` apart, both ends included; free at ``threshold`` m
        (default: the roadmap clearance)."""
        a = np.atleast_2d(np.asarray(a, np.float64))
        b = np.atleast_2d(np.asarray(b, np.float64))
        a, b = np.broadcast_arrays(a, b)
        m = len(a)
        if m == 0:
            return np.zeros(0, bool)
        # One launch, a thread a segment, on buffers kept per clearance
        # (rapid_kernels.kino_expand.LineOfSight; the numpy sampling it replaced was
        # ~0.4 ms of overhead a call, half a roadmap's time).
        from rapid_kernels.kino_expand import LineOfSight

        th = self.p.clearance if threshold is None else threshold
        key = round(float(th), 9)
        los = self._los.get(key)
        if los is None:
            los = self._los[key] = LineOfSight(self.step, self.map.origin, self.map.res, self.map.grid.shape,
                                               self.map.safe_cells_warp(th))
        return los(a, b)

    def visible_reference(self, a, b, threshold: float | None = None) -> np.ndarray:
        """numpy form of ``visible`` (the kernel's test reference)."""
        a = np.atleast_2d(np.asarray(a, np.float64))
        b = np.atleast_2d(np.asarray(b, np.float64))
        a, b = np.broadcast_arrays(a, b)
        if len(a) == 0:
            return np.zeros(0, bool)
        d = b - a
        n = np.ceil(np.linalg.norm(d, axis=1) / self.step).astype(np.int64) + 1   # samples per segment
        seg = np.repeat(np.arange(len(a)), n)
        first = np.concatenate([[0], np.cumsum(n)[:-1]])
        k = np.arange(seg.size) - first[seg]
        t = k / np.maximum(n[seg] - 1, 1)
        ok = self.free(a[seg] + t[:, None] * d[seg], threshold)
        return np.logical_and.reduceat(ok, first)

    def equivalent(self, p1, p2) -> bool:
        """VD equivalence: corresponding points at uniform parameters mutually visible."""
        return self.first_equivalent(p1, [p2]) == 0

    def first_equivalent(self, p, others) -> int:
        """Index of the first path of ``others`` VD-equivalent to p, or -1: every pair in
        one launch, a thread a pair (rapid_kernels.kino_expand.VdTest; the numpy test,
        ``equivalent_reference``, cost ~0.4 ms a pair in resampling and launches, most of
        a query). The same decisions as calling ``equivalent`` on each in turn."""
        if len(others) == 0:
            return -1
        from rapid_kernels.kino_expand import VdTest

        a, la, ca = self._profile(p)
        bs, ns = [], []
        for q in others:
            b, lb, cb = self._profile(q)
            bs.append((b, cb))
            ns.append(self.p.vd_points or max(10, int(math.ceil(max(la, lb) / (2 * self.map.res)))))
        if self._vd is None:
            self._vd = VdTest(self.step, self.map.origin, self.map.res, self.map.grid.shape,
                              self.map.safe_cells_warp(self.p.vd_clearance))
        return self._vd.first((a, ca), bs, ns)

    def representatives(self, paths, max_keep: int, *, method: str = "kernel") -> list:
        """The greedy VD filter: in order, each path is kept unless VD-equivalent to one kept
        before it, at most ``max_keep``. "kernel": one Warp thread runs the loop
        (rapid_kernels.roadmap.greedy_inequivalent); "python": first_equivalent a path (the
        reference; the same paths)."""
        if method == "python":
            reps = []
            for r in paths:
                if len(reps) >= max_keep:
                    break
                if self.first_equivalent(r, reps) < 0:
                    reps.append(r)
            return reps
        from rapid_kernels.roadmap import greedy_inequivalent

        keep = greedy_inequivalent(self._profiles_of(paths), max_keep, vd_points=int(self.p.vd_points or 0),
                                   step=self.step, origin=self.map.origin, res=self.map.res, shape=self.map.grid.shape,
                                   safe=self.map.safe_cells_warp(self.p.vd_clearance))
        return [paths[i] for i in keep]

    def equivalent_reference(self, p1, p2) -> bool:
        """numpy form of ``equivalent`` (the kernel's test reference)."""
        (a1, l1, c1), (a2, l2, c2) = self._profile(p1), self._profile(p2)
        n = self.p.vd_points or max(10, int(math.ceil(max(l1, l2) / (2 * self.map.res))))
        # Inequivalent paths fail at many pairs: a spread subset first rejects most of them
        # at a fraction of the cost; the full test decides the rest (same answer). The
        # subset's indices are distinct (n >= 9: steps >= 1; else all of 0..n-1), and
        # only its points are resampled for it.
        sub = np.linspace(0, n - 1, min(n, 9)).round().astype(int)
        if not self.visible(_resample_at(a1, c1, n, sub), _resample_at(a2, c2, n, sub), self.p.vd_clearance).all():
            return False
        return bool(self.visible(_resample_at(a1, c1, n), _resample_at(a2, c2, n), self.p.vd_clearance).all())

    def _profile(self, path):
        """(points (P, 3), path_length, cumulative arc length (P,)) of a path, cached by
        object for the current query (the VD test sees each class path many times)."""
        hit = self._profiles.get(id(path))
        if hit is not None and hit[0] is path:
            return hit[1]
        p = np.asarray(path, np.float64)
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        prof = (p, path_length(p), cum)
        self._profiles[id(path)] = (path, prof)
        return prof

    def _profiles_of(self, paths) -> list:
        """_profile of each path, the segment lengths of all in one numpy call (the same
        values: a row's norm does not depend on the rows around it)."""
        todo = [q for q in paths if not ((h := self._profiles.get(id(q))) is not None and h[0] is q)]
        if todo:
            ps = [np.asarray(q, np.float64) for q in todo]
            seg = np.linalg.norm(np.diff(np.concatenate(ps), axis=0), axis=1)
            o = 0
            for q, p in zip(todo, ps):
                s = seg[o:o + len(p) - 1]
                o += len(p)
                self._profiles[id(q)] = (q, (p, float(s.sum()) if len(p) > 1 else 0.0,
                                             np.concatenate([[0.0], np.cumsum(s)])))
        return [self._profile(q) for q in paths]

    def shorten(self, path, passes: int = 2) -> np.ndarray:
        """Line-of-sight shortening (module docstring), repeated ``passes`` times (a second
        pass starts from the first's corners); never longer than ``path``."""
        p = np.asarray(path, np.float64)
        for _ in range(passes):
            q = self._shorten_once(p)
            if len(q) == len(p) and np.allclose(q, p):
                break
            p = q
        return p

    def shorten_many(self, paths, passes: int = 2) -> list:
        """``shorten`` of each path, in one launch (a Warp thread a path,
        rapid_kernels.roadmap.shorten_paths; ``shorten`` is its test reference)."""
        from rapid_kernels.roadmap import shorten_paths

        return shorten_paths(paths, res=self.map.res, step=self.step, origin=self.map.origin,
                             shape=self.map.grid.shape, safe=self.map.safe_cells_warp(self.p.clearance), passes=passes)

    def _shorten_once(self, p) -> np.ndarray:
        dense = [p[:1]]
        for a, b in zip(p[:-1], p[1:]):
            n = max(1, int(math.ceil(np.linalg.norm(b - a) / self.map.res)))
            dense.append(a + (np.arange(1, n + 1) / n)[:, None] * (b - a))
        dense = np.concatenate(dense)
        out = [dense[0]]
        i, last = 0, len(dense) - 1
        while i < last:
            j = last
            # Look ahead in chunks: the first invisible dense point ends the chord.
            for lo in range(i + 1, last + 1, 32):
                hi = min(lo + 32, last + 1)
                vis = self.visible(dense[i], dense[lo:hi])
                if not vis.all():
                    j = lo + int(np.argmin(vis)) - 1
                    break
            j = max(j, i + 1)  # the next dense point is visible: consecutive points share a segment
            out.append(dense[j])
            i = j
        return np.array(out)

    def grid_path(self, start, goal):
        """(P, 3) m polyline start -> goal through safe cells (at the roadmap clearance), a
        shortest 6-connected cell path (A*, rapid_kernels.grid_path) through the cell
        centres, or None when the two cells are not connected. Face-adjacent safe
        cells share a face, so every segment lies in safe cells. The roadmap's fallback:
        rooms joined by doors can defeat the sampling (a door is only found by a sample
        that sees guards on both sides), while a free path exists."""
        from rapid_kernels.grid_path import shortest_cell_path

        idx, inside = self.map.cell_of(np.stack([start, goal]))
        if not inside.all():
            return None
        cells = shortest_cell_path(self.map.safe_cells_warp(self.p.clearance), idx[0], idx[1])
        if cells is None:
            return None
        centres = self.map.origin + (np.array(cells, np.float64) + 1.0) * self.map.res
        return np.concatenate([start[None], centres, goal[None]])

    # ---- roadmap -----------------------------------------------------------------------------
    def _samples(self, start, goal, rng, n, inflate):
        d = goal - start
        L = float(np.linalg.norm(d))
        e1 = d / L if L > 1e-9 else np.array([1.0, 0.0, 0.0])
        e2 = np.cross([0.0, 0.0, 1.0], e1)
        e2 = e2 / np.linalg.norm(e2) if np.linalg.norm(e2) > 1e-6 else np.array([0.0, 1.0, 0.0])
        e3 = np.cross(e1, e2)
        half = np.array([0.5 * L + inflate[0], inflate[1], inflate[2]])
        u = rng.uniform(-1.0, 1.0, (n, 3)) * half
        pts = 0.5 * (start + goal) + u[:, :1] * e1 + u[:, 1:2] * e2 + u[:, 2:3] * e3
        for _ in range(self.p.retract_steps):  # up the ESDF gradient, towards the medial axis
            _, g = self.map.distance_gradient(pts)
            gn = np.linalg.norm(g, axis=1, keepdims=True)
            pts = pts + self.p.retract_step * np.where(gn > 1e-9, g / np.maximum(gn, 1e-9), 0.0)
        return pts[self.free(pts)]

    def _connector_path(self, guards, g1, g2, c):
        return np.stack([guards[g1], c, guards[g2]])

    def build_roadmap(self, start, goal, rng, *, inflate=None, samples: int | None = None, roadmap=None,
                      batched: bool = True, method: str = "kernel"):
        """(guards (G, 3), connectors list of [position (3,), g1, g2], free samples used).
        ``roadmap``: a previous attempt's state (``self._last_roadmap``, made by the same
        method) to add samples to. ``method``: "kernel" (the sample loop as one Warp
        thread, rapid_kernels.roadmap) or "python" (the loop here, the tests' reference:
        the same guards and connectors). ``batched`` (python): the samples' lines of sight
        to the guards in one launch up front plus one a new guard (against the samples
        after it) instead of a launch a sample: the same segments are tested, so the same
        roadmap (False: a launch a sample, the reference of that)."""
        if method == "kernel":
            return self._build_roadmap_kernel(start, goal, rng, inflate, samples, roadmap)
        if method != "python":
            raise ValueError(f"build_roadmap: method {method!r} is not 'kernel' or 'python'")
        if roadmap is not None and not isinstance(roadmap, tuple):
            raise ValueError("build_roadmap: a kernel roadmap cannot be continued by the python method")
        if roadmap is None:
            guards, conns, by_pair = [start, goal], [], {}
        else:
            guards, conns, by_pair = roadmap
        # Each connector's path (guard, point, guard) as one kept array, so that the VD
        # test's profile cache (by object) serves it on every later comparison; kept per
        # roadmap (its connector list), rebuilt for any other.
        if self._conn_paths[0] is not conns:
            self._conn_paths = (conns, {})
        cpath = self._conn_paths[1]
        self._last_roadmap = (guards, conns, by_pair)
        inflate = np.asarray(self.p.inflate if inflate is None else inflate, np.float64)
        pts = self._samples(start, goal, rng, self.p.max_samples if samples is None else samples, inflate)
        n = len(pts)
        seen = None
        if batched and n:
            # seen[i, j]: sample i sees guard j (columns grow as samples become guards)
            g0 = np.array(guards)
            seen = np.zeros((n, len(guards) + 16), bool)
            seen[:, :len(g0)] = self.visible(np.repeat(pts, len(g0), axis=0), np.tile(g0, (n, 1))).reshape(n, len(g0))
        for i, q in enumerate(pts):
            vis = seen[i, :len(guards)] if seen is not None else self.visible(q, np.array(guards))
            idx = np.flatnonzero(vis)
            if idx.size == 0:
                if seen is not None and i + 1 < n:
                    if len(guards) == seen.shape[1]:
                        seen = np.concatenate([seen, np.zeros((n, 16), bool)], axis=1)
                    seen[i + 1:, len(guards)] = self.visible(pts[i + 1:], q)
                guards.append(q)
                continue
            if idx.size < 2:
                continue
            g1, g2 = int(idx[0]), int(idx[1])
            key = (g1, g2)
            new = self._connector_path(guards, g1, g2, q)
            cands = by_pair.get(key, [])
            for ci in cands:
                if ci not in cpath:  # a roadmap built elsewhere
                    cpath[ci] = self._connector_path(guards, g1, g2, conns[ci][0])
            hit = self.first_equivalent(new, [cpath[ci] for ci in cands])
            redundant = hit >= 0
            if redundant:
                ci = cands[hit]
                if self._profile(new)[1] < self._profile(cpath[ci])[1]:
                    conns[ci][0] = q
                    cpath[ci] = new
            if not redundant:
                by_pair.setdefault(key, []).append(len(conns))
                cpath[len(conns)] = new
                conns.append([q, g1, g2])
        return np.array(guards), conns, len(pts)

    def _build_roadmap_kernel(self, start, goal, rng, inflate, samples, roadmap):
        from rapid_kernels.roadmap import RoadmapKernel

        inflate = np.asarray(self.p.inflate if inflate is None else inflate, np.float64)
        pts = self._samples(start, goal, rng, self.p.max_samples if samples is None else samples, inflate)
        if roadmap is None:
            roadmap = RoadmapKernel(start, goal, step=self.step, origin=self.map.origin, res=self.map.res,
                                    shape=self.map.grid.shape, safe_los=self.map.safe_cells_warp(self.p.clearance),
                                    safe_vd=self.map.safe_cells_warp(self.p.vd_clearance),
                                    vd_points=int(self.p.vd_points or 0))
        elif not isinstance(roadmap, RoadmapKernel):
            raise ValueError("build_roadmap: a python roadmap cannot be continued by the kernel method")
        roadmap.add(pts)
        self._last_roadmap = roadmap
        return roadmap.guards_np, roadmap.connectors, len(pts)

    def raw_paths(self, guards, conns, start, goal, *, bound: bool = True, method: str = "kernel"):
        """Simple roadmap paths start (guard 0) -> goal (guard 1), polylines (P, 3).
        ``bound``: skip branches that cannot reach the goal within max_path_nodes (same
        paths; False walks them, the test's reference). ``method``: "kernel" (the
        depth-first search as one Warp thread, rapid_kernels.graph_paths) or "python"
        (the same search as a Python loop, the test's reference)."""
        G = len(guards)
        # Graph nodes: guards 0..G-1, connector c is node G + c, edges guard - connector.
        adj = {i: set() for i in range(G + len(conns))}
        for c, (_, g1, g2) in enumerate(conns):
            adj[G + c] |= {g1, g2}
            adj[g1].add(G + c)
            adj[g2].add(G + c)
        # Prune dead ends (guards other than start and goal with one neighbour, and the
        # connectors left hanging): no simple start-goal path uses them.
        changed = True
        while changed:
            changed = False
            for v in list(adj):
                if v in (0, 1) or v not in adj:
                    continue
                if len(adj[v]) <= 1:
                    for u in adj[v]:
                        adj[u].discard(v)
                    del adj[v]
                    changed = True
        if 0 not in adj or 1 not in adj:
            return []
        # Hops to the goal: a branch that cannot reach it within max_path_nodes is not
        # walked (same paths in the same order; a roadmap with no start-goal route
        # made the depth-first search enumerate every simple path, a minute in offices).
        hops = {1: 0}
        frontier = [1]
        while frontier:
            nxt = []
            for v in frontier:
                for u in adj[v]:
                    if u not in hops:
                        hops[u] = hops[v] + 1
                        nxt.append(u)
            frontier = nxt
        if 0 not in hops and bound:
            return []
        if not bound:
            hops = {v: 0 for v in adj}
        pos = {v: (guards[v] if v < G else conns[v - G][0]) for v in adj}
        # the same norms as one per neighbour visit, computed once a vertex
        dgoal = {v: float(np.linalg.norm(pos[v] - goal)) for v in adj}
        order = {v: sorted(adj[v], key=dgoal.__getitem__) for v in adj}
        if method == "kernel":
            from rapid_kernels.graph_paths import simple_paths

            V = G + len(conns)
            far = self.p.max_path_nodes + 1
            h = np.array([hops.get(v, far) for v in range(V)], np.int32)
            st = {}
            nodes = simple_paths([order.get(v, []) for v in range(V)], h, self.p.max_path_nodes,
                                 self.p.max_raw_paths, self.p.max_dfs_steps, stats=st)
            self._dfs_budget_hit |= len(nodes) < self.p.max_raw_paths and st["steps"] >= self.p.max_dfs_steps
            return [np.array([pos[w] for w in ns]) for ns in nodes]
        if method != "python":
            raise ValueError(f"raw_paths: method {method!r} is not 'kernel' or 'python'")
        paths = []
        # Iterative DFS over simple paths: its[i] iterates the neighbours of path[i].
        path = [0]
        on_path = {0}
        its = [iter(order[0])]
        steps = 0
        while path and len(paths) < self.p.max_raw_paths and steps < self.p.max_dfs_steps:
            steps += 1
            u = next(its[-1], None)
            if u is None:
                on_path.discard(path.pop())
                its.pop()
                continue
            if u in on_path:
                continue
            if u == 1:
                paths.append(np.array([pos[w] for w in path + [1]]))
                continue
            if len(path) >= self.p.max_path_nodes or len(path) + hops.get(u, self.p.max_path_nodes + 1) > \
                    self.p.max_path_nodes:
                continue
            path.append(u)
            on_path.add(u)
            its.append(iter(order[u]))
        self._dfs_budget_hit |= bool(path) and len(paths) < self.p.max_raw_paths and steps >= self.p.max_dfs_steps
        return paths

    # ---- query --------------------------------------------------------------------------------
    def search(self, start, goal, *, rng: np.random.Generator) -> TopoResult:
        """start, goal (3,) m. rng: the episode's generator (sampling is its only randomness)."""
        t0 = time.perf_counter()
        start = np.asarray(start, np.float64).reshape(3)
        goal = np.asarray(goal, np.float64).reshape(3)
        self._profiles = {}
        self._dfs_budget_hit = False

        def done(classes, reason, **kw):
            return TopoResult(classes, reason, time_s=time.perf_counter() - t0, **kw)

        if not self.free(start[None])[0]:
            return done([], f"start is not in free space (clearance {self.p.clearance} m)")
        if not self.free(goal[None])[0]:
            return done([], f"goal is not in free space (clearance {self.p.clearance} m)")
        # Algorithm 4 line 10 (retry relaxed): a box too small to hold a start-goal path
        # (rooms, mazes) is grown x2 with x2 samples, up to ``retries`` times.
        # Each retry adds its samples to the roadmap so far (rooms and doorways need many
        # samples: a door is found by a sample that sees guards on both sides).
        inflate, nsamp, ns_total = np.asarray(self.p.inflate, np.float64), self.p.max_samples, 0
        roadmap = None
        for attempt in range(self.p.retries + 1):
            guards, conns, ns = self.build_roadmap(start, goal, rng, inflate=inflate, samples=nsamp, roadmap=roadmap)
            roadmap = self._last_roadmap
            ns_total += ns
            raw = self.raw_paths(guards, conns, start, goal)
            if raw:
                break
            inflate, nsamp = 2.0 * inflate, 2 * nsamp
        ns = ns_total
        if self.visible(start, goal)[0]:
            raw.append(np.stack([start, goal]))
        grid = False
        if not raw:  # the roadmap found no path: one class from the grid, if there is a path at all
            g = self.grid_path(start, goal)
            if g is not None:
                raw, grid = [g], True
        conn_pos = np.array([c[0] for c in conns]).reshape(-1, 3)
        info = dict(guards=guards, connectors=conn_pos, raw_paths=len(raw), samples=ns, grid_fallback=grid,
                    dfs_budget_hit=self._dfs_budget_hit)
        if not raw:
            return done([], "no path from start to goal at the roadmap clearance", **info)
        raw.sort(key=path_length)
        # Fast-Planner's pruneEquivalent + selectShortPaths: the raw paths are first reduced
        # to pairwise inequivalent representatives (shortest first, at most max_short_paths),
        # and only those are shortened: most of the 300 raw paths are variants of a few
        # classes, and shortening every one was 60 % of a query.
        reps = self.representatives(raw, self.p.max_short_paths)
        kept = []   # [path, length]
        best = math.inf
        # The loop below stops at the first representative longer than length_ratio x the
        # best shortened length, which is at most the first one's: only the ones before
        # that bound are shortened (in one launch).
        short = self.shorten_many(reps[:1])
        if short:
            bound = self.p.length_ratio * path_length(short[0])
            n = 1 + sum(1 for r in reps[1:] if path_length(r) <= bound)
            short += self.shorten_many(reps[1:n])
        for r, s in zip(reps, short):
            if path_length(r) > self.p.length_ratio * best:
                break  # raw lengths only grow from here; shortening cannot beat the ratio
            ls = path_length(s)
            if ls > self.p.length_ratio * best:
                continue
            hit = self.first_equivalent(s, [k[0] for k in kept])
            if hit >= 0:
                if ls < kept[hit][1]:
                    kept[hit][0], kept[hit][1] = s, ls
            else:
                kept.append([s, ls])
            best = min(best, ls)
        kept = [k for k in kept if k[1] <= self.p.length_ratio * best]
        kept.sort(key=lambda k: k[1])
        # Representatives may have changed: keep the sorted set pairwise inequivalent.
        final = []
        for s, ls in kept:
            if self.first_equivalent(s, [f[0] for f in final]) < 0:
                final.append((s, ls))
        final = final[: self.p.max_classes]
        classes = [TopoClass(i + 1, s, ls) for i, (s, ls) in enumerate(final)]
        return done(classes, f"{len(classes)} classes" + (" (from the grid path: the roadmap found none)" if grid else "")
                    + (" (the roadmap's path search stopped at its step budget)" if self._dfs_budget_hit else ""),
                    **info)


# ---- classes -> trajectories (Algorithm 4 lines 13-26) --------------------------------------------
@dataclass
class ClassPlan:
    """One homotopy class refined: kino (KinoResult), bspline (BsplineResult or None);
    ok when the B-spline passed the feasibility gate; reason says why not."""

    homotopy_id: int
    path: np.ndarray
    kino: KinoResult
    bspline: BsplineResult | None
    ok: bool
    reason: str
    in_class: bool = False   # the refined trajectory is VD-equivalent to the class path
    duplicate_of: int = 0    # > 0: the trajectory is VD-equivalent to that class's (kept) trajectory
    traj: np.ndarray | None = field(default=None, repr=False)  # (M, 3) m the B-spline at 0.05 s


def _sample_traj(b) -> np.ndarray:
    """(M, 3) m positions of a BsplineResult every 0.05 s, ends included (the VD tests' input)."""
    return b.evaluate(np.linspace(0.0, b.duration, max(2, int(b.duration / 0.05) + 1)))[0]


def plan_classes(esdf: EsdfMap, start, goal, cfg: PlannerConfig | None = None, *, rng: np.random.Generator,
                 lambda_obs=1.0, v0=(0.0, 0.0, 0.0), family: str | None = None,
                 max_classes: int | None = None, distinct: int | None = None, device: str = "cpu", gate=None):
    """(TopoResult, [ClassPlan per class]): topological classes, each searched by
    kinodynamic A* with the class path as guide and refined into a gated B-spline, and
    marked as duplicates where their trajectories are homotopic (``mark_duplicates``).

    ``distinct``: stop once that many feasible classes are not duplicates (the classes
    after it are not planned and not in the list): generate asks for the topological
    planner's K classes of the family and flies the first ``distinct`` distinct ones.
    ``lambda_obs``: the B-spline's obstacle weight, one value, or a function of the class
    index (0-based, in the order classes are planned) giving each its own: 7.2.2 draws it
    per episode, and each class is an episode."""
    cfg = cfg or PlannerConfig()
    topo = TopoPlanner(esdf, TopoParams.from_config(cfg, family=family, max_classes=max_classes))
    res = topo.search(start, goal, rng=rng)
    kp = KinoParams.from_config(cfg)
    astar = KinodynamicAstar(esdf, kp)
    narrow = KinodynamicAstar(esdf, dataclasses.replace(kp, guide_tube=0.5 * kp.guide_tube))
    # Finer primitives (0.25 s besides 0.5 s) for a class the coarse search cannot follow:
    # a shortened class path hugs the clearance boundary round corners, and 0.5 s
    # primitives at 5-10 m/s^2 cannot turn inside the tube there. 2.5x the expansions, so
    # only after the coarse search failed (9 classes of urban and mine: 8 -> 9 found).
    fine_d = tuple(sorted({0.5 * min(kp.durations)} | set(kp.durations)))
    fine = KinodynamicAstar(esdf, dataclasses.replace(kp, durations=fine_d))
    # Classes often share their first tens of metres (one way out of a clearing, then they
    # split): a search that fails there fails the same way for each, so it is not repeated
    # (KinodynamicAstar.reuse_failures: exact, the same result as searching again).
    for planner in (astar, narrow, fine):
        planner.reuse_failures = True
    plans = []
    for ci, c in enumerate(res.classes):
        lam = float(lambda_obs(ci)) if callable(lambda_obs) else float(lambda_obs)
        plan = None
        # A trajectory that left its class (the tube is 2 m wide, classes can be closer)
        # is searched once more in a tube half as wide.
        for search in (astar, fine, narrow):
            if search is fine and plan is not None and plan.kino.ok:
                continue
            kino = search.search(start, goal, v0, guide=c.path)
            if not kino.ok:
                plan = plan or ClassPlan(c.homotopy_id, c.path, kino, None, False, f"kinodynamic search: {kino.reason}")
                continue
            b = refine(kino, esdf, cfg, lambda_obs=lam, device=device, gate=gate)
            pos = _sample_traj(b)
            cand = ClassPlan(c.homotopy_id, c.path, kino, b, b.ok, b.reason if not b.ok else "feasible",
                             topo.equivalent(pos, c.path), traj=pos)
            if plan is None or plan.bspline is None or (cand.ok and cand.in_class) or (cand.ok and not plan.ok):
                plan = cand
            if plan.ok and plan.in_class:
                break
        plans.append(plan)
        if distinct and plan.ok:
            mark_duplicates(topo, plans)
            if sum(c.ok and not c.duplicate_of for c in plans) >= distinct:
                break
    mark_duplicates(topo, plans)
    return res, plans


def mark_duplicates(topo: TopoPlanner, plans: list) -> None:
    """Set ``duplicate_of`` on every feasible plan whose trajectory is VD-equivalent to the
    trajectory of a feasible plan kept before it (in-class plans first, then by id).

    The class paths are pairwise VD-inequivalent, but that does not make their classes
    distinct (the test is sufficient for homotopy, not necessary), while two trajectories
    that are VD-equivalent are homotopic: the same class flown under two ids. As
    generate plans (3-5 classes a pair, 9 queries a family) that was 25-33 % of the
    feasible trajectories of warehouse, ruins, cave and jungle, most of them with both
    trajectories in their own class: the shortened class paths hug obstacles where the
    smoother trajectories do not."""
    ok = sorted((c for c in plans if c.ok and c.bspline is not None), key=lambda c: (not c.in_class, c.homotopy_id))
    kept, kept_pos = [], []
    for c in ok:
        c.duplicate_of = 0
        if c.traj is None:  # a plan not made by plan_classes' search (which samples each once)
            c.traj = _sample_traj(c.bspline)
        pos = c.traj
        hit = topo.first_equivalent(pos, kept_pos)
        if hit >= 0:
            c.duplicate_of = kept[hit].homotopy_id
        else:
            kept.append(c)
            kept_pos.append(pos)
