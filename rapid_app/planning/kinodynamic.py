"""Kinodynamic A* (spec 2.1.2, Algorithm 1): a search over (p, v) with piecewise-constant
acceleration inputs, on the ESDF, with an analytic shot to the goal.

World frame ENU, SI units. State x = (p, v); a motion primitive applies input u (m/s^2)
for tau seconds: p' = p + v tau + u tau^2 / 2, v' = v + u tau.

* Inputs: per axis ``a_max * {-L..L} / L`` (L = ``kino_acc_levels``), kept where
  |u| <= a_max (eq. 6, Algorithm 1 line 10); durations ``kino_durations``.
* Limits: |v'| <= v_max at the primitive's end (velocity is linear in t, so its norm is
  largest at an end: the whole primitive obeys eq. 5); clearance d >= d_min (eq. 4)
  at samples no more than res/2 apart along the primitive, tested by lattice cell
  (EsdfMap.safe_cells: all 8 corners >= d_min, hence the trilinear field too). The
  heading, which follows the horizontal velocity above ``heading_speed_min`` as the
  feasibility gate's body rate assumes, turns at most ``yaw_rate_max`` rad/s along every
  primitive (exact: kino_expand._yaw_rate_ok) and at the shot's samples; a search that
  fails under that limit runs once more without it (``search``).
* Cost (eq. 1 with acceleration as the input, as Fast-Planner's search does):
  g = sum over primitives of (|u|^2 + lambda_time) tau = int |a|^2 dt + lambda_time t_f.
* Heuristic: the exact optimum of a relaxation. Reaching p_goal from (p, v) with any
  final velocity, no obstacles and no acceleration limit, the least int |a|^2 over a
  duration T is 3 |d - v T|^2 / T^3 (d = p_goal - p; a(t) linear, zero at T). Any
  motion the search can produce keeps |v| <= v_max, so T >= |d| / v_max. Hence
  h = min over T >= |d|/v_max of 3 |d - v T|^2 / T^3 + lambda_time T is a lower bound
  on the cost-to-go of every path the search can return that ends at p_goal (all of
  them are feasible for the relaxation): admissible. The minimum is at T = |d|/v_max or
  at a real root of lambda T^4 - 3|v|^2 T^2 + 12 (d.v) T - 9 |d|^2 = 0 (dJ/dT = 0),
  found per batch of children from 4x4 companion matrices.
  ``kino_heuristic_weight`` > 1 turns this into weighted A* (faster, cost within that
  factor of the best path the discretisation allows); 1 keeps A* admissible.
* Analytic shot: from a popped node within ``kino_shot_radius`` of the goal, the cubic
  with p(T) = p_goal, v(T) = 0 and T minimising int |a|^2 + lambda_time T (root of
  lambda T^4 - 4|v|^2 T^2 + 24 (d.v) T - 36 |d|^2), tried at T, 1.5 T, 2 T; accepted
  when its speed, acceleration and clearance pass at fine samples.
* Closed set by position cell of ``kino_resolution`` (Algorithm 1 line 1).
* Guide path (Algorithm 4 line 15): every node carries its progress s along the guide
  (arc length of the nearest guide point); a child farther than ``guide_tube`` m from
  the guide's window [s - tube, s + v_max tau + tube] is pruned, and a shot must be
  within the tube of the guide and cover the rest of it (two-sided), so the search
  follows the guide in order and stays in its homotopy class. (A one-sided tube let a
  straight shot pass near the start and the end of a long detour and skip it.)

Failures are results, never exceptions: ``KinoResult.status`` says which.
"""

from __future__ import annotations

import dataclasses
import enum
import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np

from rapid_kernels.kino_expand import ALL_OK, V_OK

from ..config import PlannerConfig
from .esdf_map import EsdfMap


class KinoStatus(enum.IntEnum):
    SUCCESS = 0
    NO_PATH = 1             # search space exhausted
    BUDGET = 2              # kino_max_expansions reached
    START_IN_COLLISION = 3  # start closer than d_min to an obstacle
    GOAL_IN_COLLISION = 4
    START_OUTSIDE_MAP = 5
    GOAL_OUTSIDE_MAP = 6
    UNREACHABLE = 7         # goal not in the start's connected safe space
    INFEASIBLE_START = 8    # |v0| > v_max


@dataclass
class KinoParams:
    v_max: float = 8.0
    a_max: float = 10.0
    d_min: float = 0.5
    lambda_time: float = 10.0
    resolution: float = 0.5
    durations: tuple = (0.5,)
    acc_levels: int = 2
    max_expansions: int = 20000
    heuristic_weight: float = 5.0
    goal_tolerance: float = 0.3
    shot_radius: float = 10.0
    guide_tube: float = 2.0
    geodesic: bool = True
    shot_every: int = 4
    heading_speed_min: float = 0.5
    yaw_rate_max: float = math.inf

    @staticmethod
    def from_config(p: PlannerConfig, *, v_max: float | None = None) -> "KinoParams":
        return KinoParams(v_max=p.v_max if v_max is None else v_max, a_max=p.a_max, d_min=p.d_min,
                          lambda_time=p.lambda_time, resolution=p.kino_resolution,
                          durations=tuple(p.kino_durations), acc_levels=p.kino_acc_levels,
                          max_expansions=p.kino_max_expansions, heuristic_weight=p.kino_heuristic_weight,
                          goal_tolerance=p.kino_goal_tolerance, shot_radius=p.kino_shot_radius,
                          guide_tube=p.guide_tube, geodesic=p.kino_geodesic_heuristic,
                          heading_speed_min=p.heading_speed_min,
                          yaw_rate_max=p.kino_yaw_rate_max if p.kino_yaw_rate_max < 1e6 else math.inf)


@dataclass
class KinoResult:
    """A path of cubic pieces: ``coef`` (S, 4, 3), p(t) = sum_k coef[s, k] t^k on piece s,
    t in [0, durations[s]] s. The last piece is the analytic shot when ``shot`` is true."""

    status: KinoStatus
    reason: str
    coef: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 3)))
    durations: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cost: float = math.inf
    heuristic_start: float = math.nan
    expansions: int = 0
    shot: bool = False
    time_s: float = 0.0
    node_g: np.ndarray = field(default_factory=lambda: np.zeros(0))   # g at each piece start
    node_h: np.ndarray = field(default_factory=lambda: np.zeros(0))   # h (unweighted) there
    yaw_relaxed: bool = False  # found (or failed) by the second search, without the heading limit
    reused: bool = False       # a failure not searched again: an earlier guide's search read the same (expansions 0)

    @property
    def ok(self) -> bool:
        return self.status == KinoStatus.SUCCESS

    @property
    def duration(self) -> float:
        return float(self.durations.sum())

    def state_at(self, t):
        """(p, v, a) (M, 3) at times t (M,) s from the start, clamped to [0, duration]."""
        t = np.clip(np.atleast_1d(np.asarray(t, np.float64)), 0.0, self.duration)
        ends = np.cumsum(self.durations)
        s = np.minimum(np.searchsorted(ends, t, side="right"), len(self.durations) - 1)
        tl = t - (ends[s] - self.durations[s])
        c = self.coef[s]
        tl1 = tl[:, None]
        p = c[:, 0] + c[:, 1] * tl1 + c[:, 2] * tl1 ** 2 + c[:, 3] * tl1 ** 3
        v = c[:, 1] + 2 * c[:, 2] * tl1 + 3 * c[:, 3] * tl1 ** 2
        a = 2 * c[:, 2] + 6 * c[:, 3] * tl1
        return p, v, a

    def sample(self, dt: float):
        """(t, p, v, a) at t = 0, dt, ..., and the end time."""
        n = int(math.floor(self.duration / dt + 1e-9))
        t = np.append(np.arange(n + 1) * dt, self.duration) if self.duration - n * dt > 1e-9 else np.arange(n + 1) * dt
        return (t, *self.state_at(t))


def heuristic(d, v, lambda_time: float, v_max: float, length_lb=None) -> np.ndarray:
    """Admissible cost-to-go (module docstring): d (M, 3) = p_goal - p, v (M, 3).
    length_lb (M,): optional lower bound (m) on the remaining path length (>= |d| is
    used where larger); it raises the bound on the remaining time T >= length / v_max."""
    d = np.atleast_2d(np.asarray(d, np.float64))
    v = np.atleast_2d(np.asarray(v, np.float64))
    rho = float(lambda_time)
    dd = (d * d).sum(1)
    dv = (d * v).sum(1)
    vv = (v * v).sum(1)
    M = d.shape[0]
    comp = np.zeros((M, 4, 4))
    comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
    # monic T^4 + 0 T^3 - 3 vv/rho T^2 + 12 dv/rho T - 9 dd/rho
    comp[:, 0, 3] = 9 * dd / rho
    comp[:, 1, 3] = -12 * dv / rho
    comp[:, 2, 3] = 3 * vv / rho
    roots = np.linalg.eigvals(comp)
    t_lb = np.sqrt(dd) / v_max
    if length_lb is not None:
        t_lb = np.maximum(t_lb, np.asarray(length_lb, np.float64).reshape(-1) / v_max)
    real = np.abs(roots.imag) < 1e-7 * np.maximum(1.0, np.abs(roots.real))
    T = np.where(real & (roots.real >= t_lb[:, None]) & (roots.real > 0), roots.real, np.nan)
    T = np.concatenate([T, np.where(t_lb > 0, t_lb, np.nan)[:, None]], axis=1)

    def J(T):
        e = d[:, None, :] - v[:, None, :] * T[..., None]
        return 3 * (e * e).sum(-1) / T ** 3 + rho * T

    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.nanmin(np.where(np.isnan(T), np.inf, J(T)), axis=1)
    # d = 0: h = min_T 3 |v|^2 / T + rho T = 2 sqrt(3 rho) |v| (0 at rest on the goal).
    h = np.where(dd < 1e-18, 2 * np.sqrt(3 * rho * vv), h)
    return h


def _shot_coef(d, v0, T):
    """Cubic (4, 3) from p = 0, v = v0 to p = d, v = 0 in T s (p relative to the start)."""
    c2 = (3 * d - 2 * v0 * T) / T ** 2
    c3 = (v0 * T - 2 * d) / T ** 3
    return np.stack([np.zeros(3), v0, c2, c3])


def _shot_time(d, v0, rho, t_lb):
    dd, dv, vv = d @ d, d @ v0, v0 @ v0
    roots = np.roots([rho, 0.0, -4 * vv, 24 * dv, -36 * dd])
    cand = [r.real for r in roots if abs(r.imag) < 1e-7 * max(1.0, abs(r.real)) and r.real > 0]
    cand = [max(t, t_lb) for t in cand] + ([t_lb] if t_lb > 0 else [])
    if not cand:
        return max(t_lb, 1e-3)

    def J(T):
        return 12 * dd / T ** 3 - 12 * dv / T ** 2 + 4 * vv / T + rho * T

    return min(cand, key=J)


def _shot_cost(coef, T, rho):
    # int |a|^2 of a = 2 c2 + 6 c3 t over [0, T], plus rho T
    c2, c3 = coef[2], coef[3]
    return float(4 * (c2 @ c2) * T + 12 * (c2 @ c3) * T ** 2 + 12 * (c3 @ c3) * T ** 3 + rho * T)


def _shot_yaw_ok(vel, acc, hsm: float, wlim: float) -> bool:
    """The heading's turn rate (vel x acc)_z / |vel_xy|^2 within wlim at every sample (T, 3)
    where |vel_xy| >= hsm (kino_expand._shot_yaw_ok)."""
    if not math.isfinite(wlim):
        return True
    vxy2 = vel[:, 0] ** 2 + vel[:, 1] ** 2
    on = (vxy2 >= hsm * hsm) & (vxy2 > 0)
    cr = np.abs(vel[:, 0] * acc[:, 1] - vel[:, 1] * acc[:, 0])
    return bool(np.all(~on | (cr <= wlim * vxy2 * (1 + 1e-9))))


def _params_key(P: KinoParams) -> tuple:
    """KinoParams' values as a hashable tuple: dataclasses.astuple without its deep copy
    (the fields are numbers and tuples of numbers), which cost ~2 % of a maze query as two
    keys a search."""
    return tuple(getattr(P, f.name) for f in dataclasses.fields(P))


def _seg_dist(points, poly):
    """Distance (M,) of points (M, 3) to the polyline (K, 3)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    ll = np.maximum((ab * ab).sum(1), 1e-12)
    ap = points[:, None, :] - a[None]
    t = np.clip((ap * ab[None]).sum(-1) / ll, 0.0, 1.0)
    q = a[None] + t[..., None] * ab[None]
    return np.sqrt(((points[:, None, :] - q) ** 2).sum(-1)).min(1)


class _Guide:
    """A guide polyline densified every ``spacing`` m: points (n, 3), arc length s (n,) m.
    Distances to the dense points overstate those to the polyline by <= spacing / 2."""

    def __init__(self, poly, spacing: float = 0.25):
        poly = np.asarray(poly, np.float64).reshape(-1, 3)
        pts, s = [poly[:1]], [np.zeros(1)]
        acc = 0.0
        for a, b in zip(poly[:-1], poly[1:]):
            ln = float(np.linalg.norm(b - a))
            n = max(1, int(math.ceil(ln / spacing)))
            f = np.arange(1, n + 1) / n
            pts.append(a + f[:, None] * (b - a))
            s.append(acc + f * ln)
            acc += ln
        self.pts = np.concatenate(pts)
        self.s = np.concatenate(s)
        self.length = acc
        self.poly = poly

    def window(self, s_lo: float, s_hi: float):
        """[i0, i1) of the dense points with s in [s_lo, s_hi] (at least one point)."""
        i0 = int(np.searchsorted(self.s, s_lo, side="left"))
        i1 = max(int(np.searchsorted(self.s, s_hi, side="right")), i0 + 1)
        return min(i0, len(self.s) - 1), min(i1, len(self.s))

    def project(self, points, s_lo: float = -math.inf, s_hi: float = math.inf):
        """(distance (M,), arc length (M,)) of the nearest dense point with s in [s_lo, s_hi]."""
        i0 = int(np.searchsorted(self.s, s_lo, side="left"))
        i1 = max(int(np.searchsorted(self.s, s_hi, side="right")), i0 + 1)
        i0 = min(i0, len(self.s) - 1)
        g = self.pts[i0:i1]
        d2 = ((points[:, None, :] - g[None]) ** 2).sum(-1)
        k = d2.argmin(1)
        return np.sqrt(d2[np.arange(len(points)), k]), self.s[i0:i1][k]


_last_guide: list = [None, None]  # (key, _Guide) of the last guide densified


def _guide_of(poly) -> _Guide:
    """_Guide(poly), kept for the next call with the same polyline: a class is searched
    by up to three planners (coarse, fine, narrow), each with and without the heading
    limit, on one guide (plan_classes). A _Guide is not changed after it is made."""
    poly = np.ascontiguousarray(np.asarray(poly, np.float64).reshape(-1, 3))
    key = (poly.shape, poly.tobytes())
    if _last_guide[0] != key:
        _last_guide[:] = [key, _Guide(poly)]
    return _last_guide[1]


def _cell_key(i):
    """Closed-set key of integer cell indices (..., 3)."""
    return (i[..., 0] * 1000003 + i[..., 1]) * 1000003 + i[..., 2]


class KinodynamicAstar:
    """Kinodynamic A* on one EsdfMap. ``search(start, v0, goal)`` returns a KinoResult.

    ``method``: "kernel" runs each search as one thread of rapid_kernels.kino_search (the
    whole loop in compiled code); "python" runs the loop below, the reference the kernel
    is tested against (same expansions, same path). A kernel search whose nodes overflow
    its pool is rerun in Python."""

    METHODS = ("kernel", "python")

    def __init__(self, esdf: EsdfMap, params: KinoParams | None = None, method: str = "kernel"):
        if method not in self.METHODS:
            raise ValueError(f"KinodynamicAstar: method {method!r} is not one of {self.METHODS}")
        self.method = method
        self._sk = None
        self.pool_cap = 1 << 17     # nodes a kernel search may hold (~15 MB of buffers)
        self.pool_fallbacks = 0     # kernel searches rerun in Python because the pool was full
        self.map = esdf
        self.p = params or KinoParams()
        P = self.p
        self._wlim = float(P.yaw_rate_max)  # this search's heading limit (search() sets it)
        L = int(P.acc_levels)
        lv = np.arange(-L, L + 1) / L * P.a_max
        U = np.stack(np.meshgrid(lv, lv, lv, indexing="ij"), -1).reshape(-1, 3)
        U = U[np.linalg.norm(U, axis=1) <= P.a_max * (1 + 1e-9)]
        taus = np.unique(np.asarray(P.durations, np.float64))
        self.U = np.repeat(U, len(taus), axis=0)
        self.tau = np.tile(taus, len(U))
        # Samples along a primitive no more than res/2 apart at v_max (the cell test needs
        # consecutive samples in 26-adjacent cells): the most a primitive takes, slower ones
        # fewer (kino_expand._motion_safe).
        self.K = int(math.ceil(P.v_max * taus.max() / (0.5 * esdf.res))) + 1
        # Failed guided kernel searches, reused for a later guide that agrees with theirs over
        # every part the search read (``_reused_failure``). Off by default: plan_classes turns
        # it on for its per-query searches (classes often share the guide's first tens of
        # metres, and a search that stalls there stalls identically for each of them).
        self.reuse_failures = False
        self._failures = []
        self._ex = None  # the expansion kernel's buffers (rapid_kernels.kino_expand), built at first search

    # ---- helpers --------------------------------------------------------------------------
    def _safe(self, pts):
        return self.map.is_safe(pts, self.p.d_min)

    def _h(self, d, v, length_lb=None):
        return heuristic(d, v, self.p.lambda_time, self.p.v_max, length_lb)

    def _length_lb(self, pts):
        """(lower bound on the remaining path length (M,) m, reachable (M,) bool)."""
        if self._geo is None:
            return None, np.ones(len(pts), bool)
        steps, c = self._geo
        ci, inside = self.map.coarse_index(pts)
        s = steps[ci[:, 0], ci[:, 1], ci[:, 2]]
        reach = inside & (s >= 0)
        return np.maximum(s - 2, 0) * c, reach

    def _try_shot(self, p, v, goal, guide, s_par=0.0):
        P = self.p
        d = goal - p
        dist = float(np.linalg.norm(d))
        t0 = _shot_time(d, v, P.lambda_time, dist / P.v_max)
        for T in (t0, 1.5 * t0, 2.0 * t0):
            c = _shot_coef(d, v, T)
            a0, a1 = 2 * c[2], 2 * c[2] + 6 * c[3] * T
            if max(np.linalg.norm(a0), np.linalg.norm(a1)) > P.a_max * (1 + 1e-9):
                continue  # acceleration is linear in t: its norm peaks at an end
            # |a| <= a_max all along and the shot ends at rest, so the speed stays under the
            # tent min(|v| + a_max t, a_max (T - t)), whose peak is (|v| + a_max T) / 2: samples
            # that far apart in time are at most res/2 apart in space.
            path_len_bound = 0.5 * (np.linalg.norm(v) + P.a_max * T) * T
            n = int(math.ceil(path_len_bound / (0.5 * self.map.res))) + 2
            t = np.linspace(0.0, T, n)[:, None]
            vel = c[1] + 2 * c[2] * t + 3 * c[3] * t ** 2
            if np.linalg.norm(vel, axis=1).max() > P.v_max * (1 + 1e-9):
                continue
            if not _shot_yaw_ok(vel, 2 * c[2] + 6 * c[3] * t, P.heading_speed_min, self._wlim):
                continue
            pts = p + c[1] * t + c[2] * t ** 2 + c[3] * t ** 3
            if not self._safe(pts).all():
                continue
            if guide is not None and not self._shot_in_tube(pts, guide, s_par):
                continue
            c = c.copy()
            c[0] = p
            return c, T
        return None

    def _shot_in_tube(self, pts, guide: "_Guide", s_par: float) -> bool:
        """Two-sided tube test of a shot from a node at guide progress s_par: every shot
        sample is within guide_tube of the guide from s_par - tube on, and every guide point
        from s_par + tube on is within guide_tube of the shot, so a shot cannot skip a
        detour of the guide by running near a later part of it."""
        from scipy.spatial import cKDTree  # nearest points by k-d tree: the dense distance
        # matrices (hundreds of shot samples x thousands of guide points) took ~17 ms a shot

        tube = self.p.guide_tube
        i0 = min(int(np.searchsorted(guide.s, s_par - tube, side="left")), len(guide.s) - 1)
        d, _ = cKDTree(guide.pts[i0:]).query(pts)
        if d.max() > tube:
            return False
        rest = guide.pts[guide.s >= s_par + tube]
        if len(rest) == 0:
            return True
        d, _ = cKDTree(pts).query(rest)
        return bool(d.max() <= tube)

    def _expander(self, guide, goal):
        """The expansion kernel on this search's guide and geodesic steps."""
        from rapid_kernels.kino_expand import Expander

        if self._ex is None:
            P = self.p
            self._ex = Expander(self.U, self.tau, self.K, self.map.origin, self.map.res, self.map.grid.shape,
                                self.map.safe_cells_warp(P.d_min), key_res=P.resolution, v_max=P.v_max,
                                tube=P.guide_tube, heading_speed_min=P.heading_speed_min,
                                yaw_rate_max=P.yaw_rate_max)
        self._ex.set_search(None if guide is None else (guide.pts, guide.s), self._geo, goal, self.p.lambda_time,
                            self._wlim)
        return self._ex

    def _search_kernel(self, start, goal, v0, guide, s0, h0, t_begin, fail):
        """The search as one thread of rapid_kernels.kino_search; None when its node pool
        overflowed (the caller runs the Python loop)."""
        from rapid_kernels import kino_search as ks

        P = self.p
        key = (_params_key(P), int(self.pool_cap))
        if self._sk is None or self._sk_key != key:  # rebuilt when the parameters or the pool change
            self._sk_key = key
            C = len(self.U)
            ahead = P.v_max * float(np.max(self.tau)) + P.guide_tube
            self._sk = ks.SearchKernel(
                self.U, self.tau, self.K, self.map.origin, self.map.res, self.map.grid.shape,
                self.map.safe_cells_warp(P.d_min),
                prm=[P.v_max, P.a_max, P.lambda_time, P.resolution, P.heuristic_weight, P.goal_tolerance,
                     P.shot_radius, P.guide_tube, ahead, P.heading_speed_min, min(P.yaw_rate_max, 1e300)],
                iprm=[P.max_expansions, P.shot_every], cap=min(P.max_expansions * C + 1, int(self.pool_cap)))
        self._sk.prm.numpy()[10] = min(self._wlim, 1e300)  # CPU: a view of the parameters
        geo = self._geo
        coarse = int(round(geo[1] / self.map.res)) if geo is not None else 1
        out = self._sk.run([start], [v0], [goal], [h0], [s0], [None if guide is None else (guide.pts, guide.s)],
                           None if geo is None else geo[0][None], 0.0 if geo is None else geo[1], coarse)[0]
        st, expansions = out["status"], out["expansions"]
        if st == ks.POOL:
            self.pool_fallbacks += 1
            return None
        if st in (ks.BUDGET, ks.EXHAUSTED):
            r = (fail(KinoStatus.BUDGET, f"no path within {P.max_expansions} expansions", expansions=expansions,
                      heuristic_start=h0) if st == ks.BUDGET else
                 fail(KinoStatus.NO_PATH, "search space exhausted", expansions=expansions, heuristic_start=h0))
            if self.reuse_failures and guide is not None:
                self._remember_failure(start, goal, v0, s0, guide, out, r)
            return r
        shot = None
        end = out["end"]
        if st == ks.FOUND_SHOT:
            c = np.zeros((4, 3))
            c[0] = out["p"][end]
            c[1], c[2], c[3] = out["shot"][0:3], out["shot"][3:6], out["shot"][6:9]
            shot = (c, float(out["shot"][9]))
        prim = out["prim"]
        u = self.U[np.maximum(prim, 0)]
        tau = np.where(prim >= 0, self.tau[np.maximum(prim, 0)], 0.0)
        return self._assemble(goal, out["p"], out["v"], out["g"], out["par"], u, tau, end, shot, h0, expansions,
                              t_begin)

    def _failure_key(self, start, goal, v0, s0):
        # the parameters too: a caller may replace self.p between searches
        return (_params_key(self.p), start.tobytes(), goal.tobytes(), v0.tobytes(), float(self._wlim),
                float(s0))

    def _remember_failure(self, start, goal, v0, s0, guide: "_Guide", out, r: KinoResult):
        """Keep a failed kernel search with the guide prefix it read. An expanded node at
        progress s reads the dense guide's arc lengths up to the first one past
        s + look-ahead and its points before that (kino_search: the window, then the
        children's progress and tube distance); the stored nodes' largest progress bounds
        that of the expanded ones. A shot's tube test reads the guide to its end."""
        if out["guide_whole"]:
            n = len(guide.s)
        else:
            smax = float(out["s"].max()) if len(out["s"]) else float(s0)
            ahead = self.p.v_max * float(np.max(self.tau)) + self.p.guide_tube
            n = min(int(np.searchsorted(guide.s, smax + ahead, side="right")) + 1, len(guide.s))
        whole = n == len(guide.s)
        # a copy: search() edits the result it returns (yaw_relaxed, time, expansions)
        self._failures.append((self._failure_key(start, goal, v0, s0), guide.pts[:n].copy(), guide.s[:n].copy(),
                               whole, dataclasses.replace(r)))

    def _reused_failure(self, start, goal, v0, s0, guide: "_Guide", t_begin):
        """A copy of a remembered failure whose search read only a prefix of the guide
        that this guide shares (same points and arc lengths, bit for bit; the same start,
        goal, v0, heading limit and start progress), or None. The kernel reads nothing
        else of the guide, so this search would repeat that one expansion for expansion."""
        key = self._failure_key(start, goal, v0, s0)
        for k, pts, ss, whole, r in self._failures:
            n = len(ss)
            if k != key or len(guide.s) < n or (whole and len(guide.s) != n):
                continue
            if np.array_equal(guide.s[:n], ss) and np.array_equal(guide.pts[:n], pts):
                return dataclasses.replace(r, expansions=0, reused=True, time_s=time.perf_counter() - t_begin)
        return None

    # ---- search ---------------------------------------------------------------------------
    def search(self, start, goal, v0=(0.0, 0.0, 0.0), *, guide=None, method: str | None = None) -> KinoResult:
        """start, goal (3,) m; v0 (3,) m/s; guide (K, 3) m polyline or None; method: this
        search's "kernel" or "python" (default: the planner's).

        With a finite ``yaw_rate_max`` a search that finds no path (NO_PATH, BUDGET) runs
        again without the heading limit (``KinoResult.yaw_relaxed``): the limit makes the
        B-spline's first attempt meet the gate's body rate more often, but with two
        acceleration levels a half axis some tight classes cannot turn within it at all."""
        self._wlim = float(self.p.yaw_rate_max)
        r = self._search(start, goal, v0, guide, method)
        if r.status in (KinoStatus.NO_PATH, KinoStatus.BUDGET) and math.isfinite(self._wlim):
            t_first, exp_first = r.time_s, r.expansions
            self._wlim = math.inf
            r = self._search(start, goal, v0, guide, method)
            r.yaw_relaxed = True
            r.time_s += t_first
            r.expansions += exp_first
        return r

    def _search(self, start, goal, v0, guide, method) -> KinoResult:
        method = self.method if method is None else method
        if method not in self.METHODS:
            raise ValueError(f"KinodynamicAstar.search: method {method!r} is not one of {self.METHODS}")
        t_begin = time.perf_counter()
        P = self.p
        start = np.asarray(start, np.float64).reshape(3)
        goal = np.asarray(goal, np.float64).reshape(3)
        v0 = np.asarray(v0, np.float64).reshape(3)
        guide = None if guide is None else _guide_of(guide)

        def fail(status, reason, **kw):
            return KinoResult(status, reason, time_s=time.perf_counter() - t_begin, **kw)

        if not np.all(np.isfinite(np.concatenate([start, goal, v0]))):
            return fail(KinoStatus.START_OUTSIDE_MAP, "start, goal or v0 is not finite")
        if not self.map.contains(start[None])[0]:
            return fail(KinoStatus.START_OUTSIDE_MAP, f"start {start.tolist()} is outside the map")
        if not self.map.contains(goal[None])[0]:
            return fail(KinoStatus.GOAL_OUTSIDE_MAP, f"goal {goal.tolist()} is outside the map")
        if np.linalg.norm(v0) > P.v_max * (1 + 1e-9):
            return fail(KinoStatus.INFEASIBLE_START, f"|v0| = {np.linalg.norm(v0):.3f} m/s > v_max {P.v_max}")
        if not self._safe(start[None])[0]:
            return fail(KinoStatus.START_IN_COLLISION,
                        f"start is within d_min = {P.d_min} m of an obstacle (d = {self.map.distance(start[None])[0]:.3f} m)")
        if not self._safe(goal[None])[0]:
            return fail(KinoStatus.GOAL_IN_COLLISION,
                        f"goal is within d_min = {P.d_min} m of an obstacle (d = {self.map.distance(goal[None])[0]:.3f} m)")
        if self.map.component_of(start[None], P.d_min) != self.map.component_of(goal[None], P.d_min):
            return fail(KinoStatus.UNREACHABLE, "goal is not connected to the start through space with clearance d_min")

        res = P.resolution
        org = self.map.origin
        self._geo = self.map.geodesic_steps(goal, P.d_min) if P.geodesic else None

        def key(p):
            return _cell_key(np.floor((p - org) / res).astype(np.int64))

        s0 = float(guide.project(start[None])[1][0]) if guide is not None else 0.0
        h0 = float(self._h((goal - start)[None], v0[None], self._length_lb(start[None])[0])[0])
        if method == "kernel":
            if self.reuse_failures and guide is not None:
                r = self._reused_failure(start, goal, v0, s0, guide, t_begin)
                if r is not None:
                    return r
            r = self._search_kernel(start, goal, v0, guide, s0, h0, t_begin, fail)
            if r is not None:
                return r
        ex = self._expander(guide, goal)
        nodes_p = [start]
        nodes_v = [v0]
        nodes_g = [0.0]
        nodes_par = [-1]
        nodes_u = [np.zeros(3)]
        nodes_tau = [0.0]
        # Progress along the guide (arc length m of the nearest guide point): children are
        # projected onto a window of the guide around their parent's progress, so the
        # search follows the guide in order instead of only staying near some part of it.
        nodes_s = [s0]
        ahead = P.v_max * float(np.max(self.tau)) + P.guide_tube
        w = float(P.heuristic_weight)
        heap = [(w * h0, 0, 0)]
        best = {int(key(start)): 0.0}
        closed = set()
        expansions = 0
        rho = P.lambda_time
        end_node, shot = -1, None
        shots = 0
        while heap:
            _, _, n = heapq.heappop(heap)
            kn = int(key(nodes_p[n]))
            if kn in closed:
                continue
            closed.add(kn)
            p, v = nodes_p[n], nodes_v[n]
            dist = float(np.linalg.norm(goal - p))
            if dist <= P.shot_radius or n == 0:
                # Shots are the costliest test per node: try every shot_every-th candidate.
                shots += 1
                if n == 0 or dist <= 2.0 or shots % P.shot_every == 1 or P.shot_every <= 1:
                    shot = self._try_shot(p, v, goal, guide, nodes_s[n])
                    if shot is not None:
                        end_node = n
                        break
            if dist <= P.goal_tolerance:
                end_node = n
                break
            if expansions >= P.max_expansions:
                return fail(KinoStatus.BUDGET, f"no path within {P.max_expansions} expansions",
                            expansions=expansions, heuristic_start=h0)
            expansions += 1
            if guide is not None:
                win = guide.window(nodes_s[n] - P.guide_tube, nodes_s[n] + ahead)
            else:
                win = (0, 0)
            flags, k3, p1, v1, s1, lb, hk = ex.expand(p, v, win)
            idx = np.flatnonzero(flags & V_OK)
            keys = _cell_key(k3[idx].astype(np.int64))
            fresh = np.array([int(k) not in closed for k in keys], bool)
            if not fresh.any():
                continue
            idx, keys = idx[fresh], keys[fresh]
            safe = (flags[idx] & ALL_OK) == ALL_OK
            if not safe.any():
                continue
            idx, keys = idx[safe], keys[safe]
            U, tau, v1, p1, s1, h1 = self.U[idx], self.tau[idx], v1[idx], p1[idx], s1[idx], hk[idx]
            g1 = nodes_g[n] + ((U * U).sum(1) + rho) * tau
            for c in range(len(U)):
                kc = int(keys[c])
                if g1[c] >= best.get(kc, math.inf):
                    continue
                best[kc] = float(g1[c])
                nodes_p.append(p1[c])
                nodes_v.append(v1[c])
                nodes_g.append(float(g1[c]))
                nodes_par.append(n)
                nodes_u.append(U[c])
                nodes_tau.append(float(tau[c]))
                nodes_s.append(float(s1[c]))
                heapq.heappush(heap, (float(g1[c] + w * h1[c]), len(nodes_g) - 1, len(nodes_g) - 1))
        if end_node < 0:
            return fail(KinoStatus.NO_PATH, "search space exhausted", expansions=expansions, heuristic_start=h0)
        return self._assemble(goal, nodes_p, nodes_v, nodes_g, nodes_par, nodes_u, nodes_tau, end_node, shot, h0,
                              expansions, t_begin)

    def _assemble(self, goal, nodes_p, nodes_v, nodes_g, nodes_par, nodes_u, nodes_tau, end_node, shot, h0,
                  expansions, t_begin) -> KinoResult:
        """The KinoResult of the chain of nodes that ends at end_node (and its shot)."""
        rho = self.p.lambda_time
        chain = []
        n = end_node
        while n > 0:
            chain.append(n)
            n = nodes_par[n]
        chain.reverse()
        coefs, durs, gs = [], [], []
        prev = 0
        for n in chain:
            c = np.stack([nodes_p[prev], nodes_v[prev], 0.5 * nodes_u[n], np.zeros(3)])
            coefs.append(c)
            durs.append(nodes_tau[n])
            gs.append(nodes_g[prev])
            prev = n
        cost = nodes_g[end_node]
        if shot is not None:
            c, T = shot
            coefs.append(c)
            durs.append(T)
            gs.append(nodes_g[end_node])
            cost += _shot_cost(c, T, rho)
        starts = np.array([c[0] for c in coefs]) if coefs else np.zeros((0, 3))
        vels = np.array([c[1] for c in coefs]) if coefs else np.zeros((0, 3))
        hs = self._h(goal - starts, vels, self._length_lb(starts)[0]) if len(coefs) else np.zeros(0)
        return KinoResult(KinoStatus.SUCCESS, "shot to the goal" if shot is not None else "within goal tolerance",
                          np.array(coefs).reshape(-1, 4, 3), np.array(durs), float(cost), h0, expansions,
                          shot is not None, time.perf_counter() - t_begin, np.array(gs), hs)
