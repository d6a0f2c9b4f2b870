"""Batched feasibility gate (spec 6.5, 9.1.1; eq. 4-8, 38-43, 61-66).

Checks thousands of candidate trajectories in one launch and returns, per candidate, the
first violation (earliest sample; at one sample the lowest code below) and its time.

Candidates come in two forms:

* uniform cubic B-splines (control points, ``rapid_kernels.bspline`` convention),
  sampled analytically every ``dt / samples_per_span`` s over their whole domain, end
  point included: position, velocity, acceleration and jerk are exact there;
* waypoint sets at a fixed interval ``dt`` (0.1 s, the action format), checked with the
  spec's finite differences (eq. 38-40): v_i = (p_{i+1} - p_i)/dt,
  a_i = (p_{i+2} - 2 p_{i+1} + p_i)/dt^2, j_i = third difference / dt^3; clearance is
  checked on the straight segments between waypoints at ``clearance_substeps`` points
  each, so a segment that cuts a corner of an obstacle is caught.

Quantities (world frame ENU, z up, SI units):

* speed |v| <= v_max, |a| <= a_max, |j| <= j_max;
* thrust (differential flatness) F = m |a + g e_z| in [f_min, f_max] (f_min = 5 N of
  section 3.6.1; f_max = 35 N of Table 2);
* body rate |omega| <= omega_max (eq. 8; implies eq. 65's per-axis bound). With the body
  z axis z_B = (a + g e_z)/|a + g e_z| and c = |a + g e_z|, the roll/pitch rates are
  omega_x = -y_B.j / c, omega_y = x_B.j / c; yaw follows the horizontal velocity heading
  psi = atan2(v_y, v_x) (eq. 42: the expert's heading is its direction of travel), with
  psi_dot = (v_x a_y - v_y a_x) / |v_xy|^2 where |v_xy| >= heading_speed_min and 0
  below it (heading held while hovering), and omega_z = (psi_dot x_C.x_B + omega_y
  y_C.z_B) / |y_C x z_B| (Faessler et al. 2018; x_B = y_C x z_B / |y_C x z_B|);
* clearance d(p) >= d_min, d the trilinear ESDF (``rapid_kernels.query.trilinear``) of
  the candidate's map; points outside the map read ``outside`` (default -1: a violation).

A NaN anywhere fails the check it enters (every test is written ``not (x <= limit)``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .bspline import eval_span
from .query import trilinear

wp.set_module_options({"enable_backward": False})

OK, VELOCITY, ACCELERATION, JERK, THRUST_HIGH, THRUST_LOW, BODY_RATE, CLEARANCE = range(8)
VIOLATION_NAMES = ("ok", "velocity", "acceleration", "jerk", "thrust_high", "thrust_low", "body_rate", "clearance")
_NCODE = 8  # first violation encoded as sample * _NCODE + code: one atomic_min finds both
_NONE = 2**31 - 1
# stats columns
STAT_NAMES = ("max_speed", "max_acc", "max_jerk", "max_thrust", "min_thrust", "max_body_rate", "min_clearance")
_BIG = 1.0e9
_BIG_WP = wp.constant(_BIG)


@dataclass(frozen=True)
class Limits:
    """Limits of the gate (SI units). Defaults: Table 2, section 3.6.1, Table 4."""

    v_max: float = 8.0
    a_max: float = 10.0
    j_max: float = 30.0
    f_max: float = 35.0
    f_min: float = 5.0
    mass: float = 1.1
    omega_max: float = 4.0
    d_min: float = 0.5
    g: float = 9.81
    heading_speed_min: float = 0.5

    def scaled(self, factor: float) -> "Limits":
        """The same limits with v_max multiplied by ``factor`` (Algorithm 4 line 26)."""
        return Limits(**{**self.__dict__, "v_max": self.v_max * factor})


@wp.struct
class _Lim:
    v_max: float
    a_max: float
    j_max: float
    f_max: float
    f_min: float
    mass: float
    omega_max: float
    d_min: float
    g: float
    heading_speed_min: float


def _lim(limits: Limits) -> _Lim:
    s = _Lim()
    for k, v in limits.__dict__.items():
        setattr(s, k, float(v))
    return s


@wp.func
def body_rate(v: wp.vec3, a: wp.vec3, j: wp.vec3, g: float, heading_speed_min: float) -> float:
    """|omega| (rad/s) of the flat outputs (v, a, j) with yaw along the horizontal velocity."""
    f = a + wp.vec3(0.0, 0.0, g)
    c = wp.length(f)
    if c < 1.0e-6:
        return _BIG_WP  # free fall: attitude undefined, no finite body rate follows the path
    zb = f / c
    vxy2 = v[0] * v[0] + v[1] * v[1]
    psi = float(0.0)
    if vxy2 > 1.0e-12:
        psi = wp.atan2(v[1], v[0])
    psi_dot = float(0.0)
    if vxy2 >= heading_speed_min * heading_speed_min and vxy2 > 1.0e-12:
        psi_dot = (v[0] * a[1] - v[1] * a[0]) / vxy2
    xc = wp.vec3(wp.cos(psi), wp.sin(psi), 0.0)
    yc = wp.vec3(-wp.sin(psi), wp.cos(psi), 0.0)
    cr = wp.cross(yc, zb)
    ncr = wp.max(wp.length(cr), 1.0e-6)
    xb = cr / ncr
    yb = wp.cross(zb, xb)
    wx = -wp.dot(yb, j) / c
    wy = wp.dot(xb, j) / c
    wz = (psi_dot * wp.dot(xc, xb) + wy * wp.dot(yc, zb)) / ncr
    return wp.sqrt(wx * wx + wy * wy + wz * wz)


@wp.func
def _dynamics_code(v: wp.vec3, a: wp.vec3, j: wp.vec3, check_j: int, lim: _Lim, b: int,
                   stats: wp.array2d(dtype=float)) -> int:
    # Records the sample's quantities in the stats and returns the first violated check.
    sp = wp.length(v)
    am = wp.length(a)
    wp.atomic_max(stats, b, 0, sp)
    wp.atomic_max(stats, b, 1, am)
    thrust = lim.mass * wp.length(a + wp.vec3(0.0, 0.0, lim.g))
    wp.atomic_max(stats, b, 3, thrust)
    wp.atomic_min(stats, b, 4, thrust)
    code = int(0)
    jm = float(0.0)
    w = float(0.0)
    if check_j != 0:
        jm = wp.length(j)
        w = body_rate(v, a, j, lim.g, lim.heading_speed_min)
        wp.atomic_max(stats, b, 2, jm)
        wp.atomic_max(stats, b, 5, w)
    if not (sp <= lim.v_max):
        code = 1
    elif not (am <= lim.a_max):
        code = 2
    elif check_j != 0 and not (jm <= lim.j_max):
        code = 3
    elif not (thrust <= lim.f_max):
        code = 4
    elif not (thrust >= lim.f_min):
        code = 5
    elif check_j != 0 and not (w <= lim.omega_max):
        code = 6
    return code


@wp.func
def _with_clearance(code: int, p: wp.vec3, esdf: wp.array(dtype=float), origins: wp.array(dtype=wp.vec3), m: int,
                    res: float, dims: wp.vec3i, outside: float, lim: _Lim, b: int,
                    stats: wp.array2d(dtype=float)) -> int:
    # The sample's code once clearance at p on map m is checked too (recorded in the stats
    # either way): a dynamics violation at the same sample has the lower code and stays.
    d, g = trilinear(esdf, m, origins[m], res, dims, p, outside)
    wp.atomic_min(stats, b, 6, d)
    if code == 0 and not (d >= lim.d_min):
        return 7
    return code


@wp.func
def _report_first(code: int, k: int, b: int, first_out: wp.array(dtype=wp.int32)):
    # A violation at fine sample k, encoded k * _NCODE + code: the atomic min keeps the
    # earliest sample and, at one sample, the lowest code.
    if code != 0:
        wp.atomic_min(first_out, b, k * _NCODE + code)


@wp.kernel
def _bspline_gate(
    # Model:
    lim: _Lim,
    esdf: wp.array(dtype=float),
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    outside: float,
    use_map: int,
    # Data in:
    ctrl_in: wp.array2d(dtype=wp.vec3),
    n_ctrl_in: wp.array(dtype=wp.int32),
    map_in: wp.array(dtype=wp.int32),
    dt: float,
    per_span: int,
    # Out:
    first_out: wp.array(dtype=wp.int32),
    stats_out: wp.array2d(dtype=float),
):
    # One thread per (candidate, fine sample); sample k is at t = k dt / per_span.
    b, k = wp.tid()
    n = n_ctrl_in[b]
    if k > (n - 3) * per_span:
        return
    t = float(k) * dt / float(per_span)
    s = wp.clamp(k // per_span, 0, n - 4)
    u = t / dt - float(s)
    p, v, a, j = eval_span(ctrl_in[b, s], ctrl_in[b, s + 1], ctrl_in[b, s + 2], ctrl_in[b, s + 3], u, dt)
    code = _dynamics_code(v, a, j, 1, lim, b, stats_out)
    if use_map != 0:
        code = _with_clearance(code, p, esdf, origins, map_in[b], res, dims, outside, lim, b, stats_out)
    _report_first(code, k, b, first_out)


@wp.kernel
def _waypoint_gate(
    # Model:
    lim: _Lim,
    esdf: wp.array(dtype=float),
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    outside: float,
    use_map: int,
    # Data in:
    pts_in: wp.array2d(dtype=wp.vec3),
    n_pts_in: wp.array(dtype=wp.int32),
    map_in: wp.array(dtype=wp.int32),
    dt: float,
    sub: int,
    # Out:
    first_out: wp.array(dtype=wp.int32),
    stats_out: wp.array2d(dtype=float),
):
    # One thread per (candidate, waypoint i, clearance sub-step s); the dynamics of
    # waypoint i are checked by the s = 0 thread. Fine index k = i * sub + s, t = k dt / sub.
    b, i, s = wp.tid()
    n = n_pts_in[b]
    if i >= n or (i == n - 1 and s > 0):
        return
    k = i * sub + s
    code = int(0)
    if s == 0 and i <= n - 2:
        p0 = pts_in[b, i]
        p1 = pts_in[b, i + 1]
        v = (p1 - p0) / dt
        a = wp.vec3(0.0, 0.0, 0.0)
        j = wp.vec3(0.0, 0.0, 0.0)
        if i <= n - 3:
            p2 = pts_in[b, i + 2]
            a = (p2 - p1 * 2.0 + p0) / (dt * dt)
            check_j = int(0)
            if i <= n - 4:
                j = (pts_in[b, i + 3] - p2 * 3.0 + p1 * 3.0 - p0) / (dt * dt * dt)
                check_j = 1
            code = _dynamics_code(v, a, j, check_j, lim, b, stats_out)
        else:
            sp = wp.length(v)
            wp.atomic_max(stats_out, b, 0, sp)
            if not (sp <= lim.v_max):
                code = 1
    if use_map != 0:
        p = pts_in[b, i]
        if s > 0:
            p = p + (pts_in[b, i + 1] - p) * (float(s) / float(sub))
        code = _with_clearance(code, p, esdf, origins, map_in[b], res, dims, outside, lim, b, stats_out)
    _report_first(code, k, b, first_out)


@dataclass
class GateResult:
    """Per candidate (B,): ``code`` first violation (0 ok, see VIOLATION_NAMES), ``time``
    (s) of it from the candidate's start (NaN when ok), ``stats`` (B, 7) float32 in
    STAT_NAMES order (max speed m/s, acc m/s^2, jerk m/s^3, thrust N, min thrust N, body
    rate rad/s, min clearance m; clearance +1e9 without a map)."""

    code: np.ndarray
    time: np.ndarray
    stats: np.ndarray

    @property
    def feasible(self) -> np.ndarray:
        return self.code == OK

    def names(self) -> list[str]:
        return [VIOLATION_NAMES[c] for c in self.code]


@dataclass
class EsdfGrids:
    """ESDF maps for the clearance check: values (nmaps, nx, ny, nz) float32 m (or a flat
    wp.array of that size), origins (nmaps, 3) m of each grid's lower corner, voxel size
    res m; values at voxel centres ``origin + (index + 0.5) res``. Points outside a map
    read ``outside`` m (default -1: outside the map is not allowed)."""

    values: object
    origins: np.ndarray
    res: float
    outside: float = -1.0

    def shape(self):
        v = self.values
        return tuple(v.shape[1:]) if len(v.shape) == 4 else tuple(v.shape)


_DUMMY_DIMS = wp.vec3i(1, 1, 1)


class FeasibilityGate:
    """The gate on one device. ``check_bspline`` / ``check_waypoints`` launch one kernel for
    all candidates; inputs are numpy or Warp arrays, results numpy (copied)."""

    def __init__(self, limits: Limits | None = None, *, device: str = "cpu", samples_per_span: int = 10,
                 clearance_substeps: int = 5):
        if samples_per_span < 1 or clearance_substeps < 1:
            raise ValueError("samples_per_span and clearance_substeps must be >= 1")
        self.limits = limits or Limits()
        self.device = device
        self.samples_per_span = int(samples_per_span)
        self.clearance_substeps = int(clearance_substeps)

    def _map_args(self, esdf: EsdfGrids | None, map_index, B):
        dev = self.device
        if esdf is None:
            return [wp.zeros(1, dtype=float, device=dev), wp.zeros(1, dtype=wp.vec3, device=dev), 1.0, _DUMMY_DIMS,
                    0.0, 0], wp.zeros(B, dtype=wp.int32, device=dev)
        vals = esdf.values
        shape = esdf.shape()
        if len(shape) != 3:
            raise ValueError(f"EsdfGrids.values must be (nmaps, nx, ny, nz), got shape {np.shape(vals)}")
        o = np.asarray(esdf.origins, np.float32).reshape(-1, 3)
        nmaps = o.shape[0]
        if isinstance(vals, np.ndarray):
            vals = wp.array(np.ascontiguousarray(vals, np.float32).reshape(-1), dtype=float, device=dev)
        else:
            vals = vals.reshape((vals.size,))
        if vals.size != nmaps * int(np.prod(shape)):
            raise ValueError(f"EsdfGrids: {vals.size} values for {nmaps} maps of {shape}")
        mi = np.zeros(B, np.int32) if map_index is None else np.broadcast_to(np.asarray(map_index, np.int32), (B,))
        if B and (mi.min() < 0 or mi.max() >= nmaps):
            raise ValueError(f"map_index outside [0, {nmaps})")
        return [vals, wp.array(o, dtype=wp.vec3, device=dev), float(esdf.res), wp.vec3i(*shape),
                float(esdf.outside), 1], wp.array(np.ascontiguousarray(mi), dtype=wp.int32, device=dev)

    def _finish(self, first, stats, h):
        f = first.numpy().copy()
        st = stats.numpy().copy()
        code = np.where(f == _NONE, 0, f % _NCODE).astype(np.int32)
        t = np.where(f == _NONE, np.nan, (f // _NCODE) * h).astype(np.float32)
        return GateResult(code, t, st)

    def _outs(self, B):
        first = wp.full(B, _NONE, dtype=wp.int32, device=self.device)
        init = np.tile(np.array([0, 0, 0, 0, _BIG, 0, _BIG], np.float32), (B, 1))
        return first, wp.array(init, dtype=float, device=self.device)

    def check_bspline(self, ctrl, dt: float, n_ctrl=None, *, esdf: EsdfGrids | None = None,
                      map_index=None) -> GateResult:
        """ctrl (B, n_max, 3) m, n_ctrl (B,) control points used (>= 4), knot span dt s."""
        from .bspline import _padded

        c, n = _padded(ctrl, n_ctrl)
        B, n_max, _ = c.shape
        S = (n_max - 3) * self.samples_per_span + 1
        margs, mi = self._map_args(esdf, map_index, B)
        first, stats = self._outs(B)
        dev = self.device
        wp.launch(_bspline_gate, dim=(B, S),
                  inputs=[_lim(self.limits), *margs, wp.array(c, dtype=wp.vec3, device=dev),
                          wp.array(n, dtype=wp.int32, device=dev), mi, float(dt), self.samples_per_span],
                  outputs=[first, stats], device=dev)
        return self._finish(first, stats, dt / self.samples_per_span)

    def check_waypoints(self, points, dt: float, n_pts=None, *, esdf: EsdfGrids | None = None,
                        map_index=None) -> GateResult:
        """points (B, n_max, 3) m at interval dt s (first row: where the candidate starts),
        n_pts (B,) waypoints used (>= 2)."""
        P = np.ascontiguousarray(np.asarray(points, np.float32))
        if P.ndim == 2:
            P = P[None]
        if P.ndim != 3 or P.shape[2] != 3:
            raise ValueError(f"waypoints must be (B, n, 3), got {np.shape(points)}")
        B, n_max, _ = P.shape
        n = np.full(B, n_max, np.int32) if n_pts is None else np.asarray(n_pts, np.int32).reshape(B)
        if B and (n.min() < 2 or n.max() > n_max):
            raise ValueError(f"n_pts must lie in [2, {n_max}]")
        margs, mi = self._map_args(esdf, map_index, B)
        first, stats = self._outs(B)
        dev = self.device
        sub = self.clearance_substeps
        wp.launch(_waypoint_gate, dim=(B, n_max, sub),
                  inputs=[_lim(self.limits), *margs, wp.array(P, dtype=wp.vec3, device=dev),
                          wp.array(n, dtype=wp.int32, device=dev), mi, float(dt), sub],
                  outputs=[first, stats], device=dev)
        return self._finish(first, stats, dt / sub)


# ---- numpy reference --------------------------------------------------------------------
def trilinear_reference(values, origin, res: float, points, outside: float = -1.0):
    """(distance (M,), gradient (M, 3)) float64 of one ESDF (nx, ny, nz) at points (M, 3),
    with the semantics of rapid_kernels.query.trilinear."""
    E = np.asarray(values, dtype=np.float64)
    n = np.array(E.shape)
    u = (np.asarray(points, np.float64).reshape(-1, 3) - np.asarray(origin, np.float64)) / res - 0.5
    ok = np.where(n == 1, (u >= -0.5) & (u <= 0.5), (u >= 0.0) & (u <= n - 1.0)).all(axis=1)
    i0 = np.clip(np.floor(u).astype(np.int64), 0, np.maximum(n - 2, 0))
    t = np.clip(u - i0, 0.0, 1.0)
    i1 = np.minimum(i0 + 1, n - 1)
    d = np.zeros(len(u))
    g = np.zeros((len(u), 3))
    for cx in (0, 1):
        for cy in (0, 1):
            for cz in (0, 1):
                ix = i1[:, 0] if cx else i0[:, 0]
                iy = i1[:, 1] if cy else i0[:, 1]
                iz = i1[:, 2] if cz else i0[:, 2]
                val = E[ix, iy, iz]
                wx = t[:, 0] if cx else 1 - t[:, 0]
                wy = t[:, 1] if cy else 1 - t[:, 1]
                wz = t[:, 2] if cz else 1 - t[:, 2]
                d += val * wx * wy * wz
                sx, sy, sz = (1 if cx else -1), (1 if cy else -1), (1 if cz else -1)
                g[:, 0] += val * sx * wy * wz
                g[:, 1] += val * wx * sy * wz
                g[:, 2] += val * wx * wy * sz
    d = np.where(ok, d, outside)
    g = np.where(ok[:, None], g / res, 0.0)
    return d, g


def body_rate_reference(v, a, j, g: float = 9.81, heading_speed_min: float = 0.5):
    """|omega| (rad/s) of flat outputs (..., 3), as the kernel's body_rate (float64)."""
    v, a, j = (np.asarray(x, np.float64) for x in (v, a, j))
    f = a + np.array([0.0, 0.0, g])
    c = np.linalg.norm(f, axis=-1)
    zb = f / np.maximum(c, 1e-300)[..., None]
    vxy2 = v[..., 0] ** 2 + v[..., 1] ** 2
    psi = np.where(vxy2 > 1e-12, np.arctan2(v[..., 1], v[..., 0]), 0.0)
    psi_dot = np.where((vxy2 >= heading_speed_min ** 2) & (vxy2 > 1e-12),
                       (v[..., 0] * a[..., 1] - v[..., 1] * a[..., 0]) / np.maximum(vxy2, 1e-300), 0.0)
    xc = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], -1)
    yc = np.stack([-np.sin(psi), np.cos(psi), np.zeros_like(psi)], -1)
    cr = np.cross(yc, zb)
    ncr = np.maximum(np.linalg.norm(cr, axis=-1), 1e-6)
    xb = cr / ncr[..., None]
    yb = np.cross(zb, xb)
    wx = -(yb * j).sum(-1) / np.maximum(c, 1e-300)
    wy = (xb * j).sum(-1) / np.maximum(c, 1e-300)
    wz = (psi_dot * (xc * xb).sum(-1) + wy * (yc * zb).sum(-1)) / ncr
    return np.where(c < 1e-6, _BIG, np.sqrt(wx * wx + wy * wy + wz * wz))


def _codes_reference(lim: Limits, v, a, j, check_j, p, clear):
    """Per-sample codes (T,) from quantities (T, 3); check_j (T,) bool; clear (T,) or None."""
    sp = np.linalg.norm(v, axis=-1)
    am = np.linalg.norm(a, axis=-1)
    jm = np.linalg.norm(j, axis=-1)
    thrust = lim.mass * np.linalg.norm(a + np.array([0, 0, lim.g]), axis=-1)
    w = body_rate_reference(v, a, j, lim.g, lim.heading_speed_min)
    conds = [~(sp <= lim.v_max), ~(am <= lim.a_max), check_j & ~(jm <= lim.j_max), ~(thrust <= lim.f_max),
             ~(thrust >= lim.f_min), check_j & ~(w <= lim.omega_max)]
    if clear is not None:
        conds.append(~(clear >= lim.d_min))
    code = np.zeros(len(sp), np.int32)
    for c, cond in reversed(list(enumerate(conds, start=1))):
        code = np.where(cond, c, code)
    return code


def _first(codes, h):
    bad = np.nonzero(codes)[0]
    if bad.size == 0:
        return OK, np.nan
    return int(codes[bad[0]]), float(bad[0] * h)


def check_bspline_reference(ctrl, dt: float, n_ctrl=None, *, limits: Limits | None = None,
                            esdf: EsdfGrids | None = None, map_index=None, samples_per_span: int = 10):
    """Numpy reference of FeasibilityGate.check_bspline: (code (B,), time (B,))."""
    from .bspline import basis

    lim = limits or Limits()
    c = np.asarray(ctrl, np.float64)
    c = c[None] if c.ndim == 2 else c
    B, n_max, _ = c.shape
    n = np.full(B, n_max) if n_ctrl is None else np.asarray(n_ctrl).reshape(B)
    mi = np.zeros(B, int) if map_index is None else np.broadcast_to(np.asarray(map_index), (B,))
    h = dt / samples_per_span
    codes, times = np.zeros(B, np.int32), np.full(B, np.nan)
    for b in range(B):
        # Sample k lies on span k // samples_per_span (the last one on the last span), as
        # in the kernel: jerk jumps at knots, so the span of a knot sample matters.
        k = np.arange((n[b] - 3) * samples_per_span + 1)
        s = np.minimum(k // samples_per_span, n[b] - 4)
        u = k / samples_per_span - s
        pts = c[b][s[:, None] + np.arange(4)]                       # (T, 4, 3)
        p, v, a, j = (np.einsum("tk,tkd->td", basis(u, o) / dt ** o, pts) for o in range(4))
        clear = None
        if esdf is not None:
            vals = np.asarray(esdf.values).reshape((-1,) + esdf.shape())
            clear, _ = trilinear_reference(vals[mi[b]], np.asarray(esdf.origins).reshape(-1, 3)[mi[b]], esdf.res, p,
                                           esdf.outside)
        codes[b], times[b] = _first(_codes_reference(lim, v, a, j, np.ones(len(k), bool), p, clear), h)
    return codes, times


def check_waypoints_reference(points, dt: float, n_pts=None, *, limits: Limits | None = None,
                              esdf: EsdfGrids | None = None, map_index=None, clearance_substeps: int = 5):
    """Numpy reference of FeasibilityGate.check_waypoints: (code (B,), time (B,))."""
    lim = limits or Limits()
    P = np.asarray(points, np.float64)
    P = P[None] if P.ndim == 2 else P
    B, n_max, _ = P.shape
    n = np.full(B, n_max) if n_pts is None else np.asarray(n_pts).reshape(B)
    mi = np.zeros(B, int) if map_index is None else np.broadcast_to(np.asarray(map_index), (B,))
    sub = clearance_substeps
    codes, times = np.zeros(B, np.int32), np.full(B, np.nan)
    for b in range(B):
        q = P[b, :n[b]]
        m = n[b]
        K = (m - 1) * sub + 1
        fine = np.zeros(K, np.int32)
        v = np.diff(q, axis=0) / dt                       # (m-1)
        a = np.diff(q, 2, axis=0) / dt ** 2               # (m-2)
        j = np.diff(q, 3, axis=0) / dt ** 3               # (m-3)
        dyn = np.zeros(m, np.int32)
        na = len(a)
        if na:
            jj = np.zeros((na, 3))
            jj[:len(j)] = j
            dyn[:na] = _codes_reference(lim, v[:na], a, jj, np.arange(na) < len(j), None, None)
        # the last velocity (no acceleration there) is checked alone
        sp_last = np.linalg.norm(v[na:], axis=-1)
        dyn[na:m - 1] = np.where(~(sp_last <= lim.v_max), VELOCITY, 0)
        fine[::sub] = dyn
        if esdf is not None:
            s = np.arange(K) / sub
            i0 = np.minimum(np.floor(s).astype(int), m - 2)
            pts = q[i0] + (q[i0 + 1] - q[i0]) * (s - i0)[:, None]
            vals = np.asarray(esdf.values).reshape((-1,) + esdf.shape())
            clear, _ = trilinear_reference(vals[mi[b]], np.asarray(esdf.origins).reshape(-1, 3)[mi[b]], esdf.res, pts,
                                           esdf.outside)
            fine = np.where((fine == 0) & ~(clear >= lim.d_min), CLEARANCE, fine)
        codes[b], times[b] = _first(fine, dt / sub)
    return codes, times
