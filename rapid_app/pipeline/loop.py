"""Controller-in-the-loop data collection for one map (spec Algorithm 5, 4.2.2-4.2.3).

A map job becomes episodes in three stages:

1. ``plan_map``: the scene, its privileged ESDF, 5-10 start-goal pairs and for each pair
   up to K homotopy classes (topological roadmap -> guided kinodynamic A* -> gated
   B-spline, Algorithm 4). Each feasible class is one episode; its id is deterministic.
2. ``fly``: the planned episodes of one map, or of several maps together, fly at once as
   one fleet (one drone a Newton world; each drone in its own map's frame), on the time grid of DESIGN.md: physics 500 Hz, control 50 Hz, sensing
   and logging 20 Hz, local replanning 10 Hz. Per logging step: the camera renders from
   the true pose (stereo + SGM or analytic depth, delayed 50 ms), the local map integrates
   the frame at the VIO pose and updates its ESDF and BEV, the temporal state is built,
   every second step the fleet replans on its local maps (batched) and the controller
   gets the new plan, and the step's record is taken. A drone stops logging at its
   terminal state (goal within 1 m, true clearance below 0.3 m, 60 s, emergency stop).
3. the records become :class:`rapid_app.dataset.Episode` objects for the writer, which
   runs the episode QC of 9.2.

Frames: world ENU, body FLU, camera optical (x right, y down, z forward) looking along
body x; quaternions xyzw inside, [w, x, y, z] in the dataset.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import time
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from rapid_kernels import bspline as bs
from rapid_kernels.arrays import host_copy, is_device
from rapid_kernels.sidestream import InOrder, SideStream

from ..config import Config
from ..dataset.qc import difficulty
from ..dataset.schema import QC_FLAGS, TERMINAL_TYPES, Schema, episode_uuid
from ..dataset.writer import Episode
from .spill import SPILL_FIELDS, StepSpill, default_spill_bytes, fleet_spill_bytes
from .workplan import MapJob

# Body FLU -> camera optical: optical x = -body y, optical y = -body z, optical z = body x.
_R_BODY_OPT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def quat_mul(a, b):
    """Hamilton product of xyzw quaternions, broadcast over leading axes."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, np.float64), -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], -1)


def quat_rotate(q, v):
    """Rotate vectors v (..., 3) by xyzw quaternions q (..., 4)."""
    q = np.asarray(q, np.float64)
    u, w = q[..., :3], q[..., 3:4]
    v = np.asarray(v, np.float64)
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_wxyz(q):
    """xyzw -> [w, x, y, z] (the dataset convention, spec 5.5.2)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 3:4], q[..., :3]], -1)


def yaw_of(q):
    x, y, z, w = np.moveaxis(np.asarray(q, np.float64), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quat(yaw):
    yaw = np.asarray(yaw, np.float64)
    z = np.zeros_like(yaw)
    return np.stack([z, z, np.sin(0.5 * yaw), np.cos(0.5 * yaw)], -1)


_Q_BODY_OPT = None


def camera_pose(pos, quat, *, offset=(0.1, 0.0, 0.0)):
    """Optical-frame pose (pos (N, 3), quat (N, 4) xyzw) of a body-mounted forward camera
    ``offset`` m ahead of the body origin (body FLU)."""
    global _Q_BODY_OPT
    if _Q_BODY_OPT is None:
        from rapid_kernels.shapes import quat_from_matrix

        _Q_BODY_OPT = quat_from_matrix(_R_BODY_OPT)
    return np.asarray(pos) + quat_rotate(quat, offset), quat_mul(quat, _Q_BODY_OPT)


@dataclass
class PlannedEpisode:
    episode_id: str
    pair_id: int
    homotopy_id: int
    start: np.ndarray
    goal: np.ndarray
    ctrl: np.ndarray  # global B-spline control points (n, 3) m, knot span dt
    dt: float
    lambda_obs: float
    seed: int


@dataclass
class MapPlan:
    job: MapJob
    scene: object
    gmap: object
    dynamic: object
    episodes: list = field(default_factory=list)
    skipped: dict = field(default_factory=dict)  # episode id -> reason (no class, infeasible, duplicate)


PAIR_TRIES = 3
MOVING_NEAR_M = 5.0  # a moving obstacle this close to the path counts for the episode (eq. 57)


def _pair_rng(job: MapJob, pair: int, salt: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([job.scene_seed, job.index, pair, salt]))


def plan_map(job: MapJob, cfg: Config, *, device: str | None = "cpu", log=print) -> MapPlan:
    """Stage 1: scene, privileged map, pairs, homotopy classes, global trajectories.

    Planning runs on the CPU; ``device`` is where the returned plan's privileged map
    (``gmap``, for the flight) lives, None for none (a planning worker's result, see
    rapid_app.pipeline.planpool; attach_map builds it).

    Always the whole map (every pair and class), so that the fleets a map's episodes fly
    in are the same in a resumed run as in an uninterrupted one (noise streams are keyed
    by the drone's place in its fleet)."""
    from ..planning.bspline_opt import sample_lambda_obs
    from ..planning.esdf_map import EsdfMap
    from ..planning.topo import plan_classes
    from ..scenes import generate_scene
    from ..scenes.dynamic import empty
    from ..scenes.startgoal import sample_start_goal

    scene = generate_scene(job.family, job.scene_seed, cfg.scenes)
    # The planner is host code: it plans on a CPU copy of the privileged map whatever the
    # run's device, so a plan depends neither on the device nor on generate.plan_workers.
    gmap = privileged_map(scene, cfg, "cpu")
    emap = EsdfMap.from_global_map(gmap)
    plan = MapPlan(job, scene, gmap, empty())
    starts = []
    for pair in range(job.num_pairs):
        ids = [episode_uuid(job.family, job.scene_seed, pair, h) for h in range(1, job.classes_per_pair + 1)]
        # 7.2.2: lambda_obs per episode, i.e. per class (class k's from its own stream, the
        # same on every try of the pair)
        def lam_of(k, pair=pair):
            return sample_lambda_obs(_pair_rng(job, pair, 2 + 1000 * k), cfg.planner)
        # Algorithm 4 line 10: a pair with no feasible class is drawn again (at most
        # PAIR_TRIES times, each try from its own stream so the outcome is deterministic).
        for attempt in range(PAIR_TRIES):
            rng = _pair_rng(job, pair, 1 + 100 * attempt)
            start, goal = sample_start_goal(scene, rng, cfg.scenes, device="cpu")
            # The family's K classes (Table 4's 3-5 slots are fewer), planned in order until
            # the slots are filled with distinct feasible ones: classes whose trajectories
            # turn out homotopic to another's (topo.mark_duplicates) leave room for the next.
            _, classes = plan_classes(emap, start, goal, cfg.planner, rng=_pair_rng(job, pair, 3 + 100 * attempt),
                                      lambda_obs=lam_of, family=job.family, distinct=job.classes_per_pair,
                                      device="cpu")
            if not classes:
                # No roadmap class (rooms and mazes: the detour leaves the sampling box):
                # kinodynamic A* alone, guided by its geodesic heuristic, is class 1.
                classes = _unguided_class(emap, start, goal, cfg, lam_of(0), "cpu")
            if any(c.ok for c in classes):
                break
        starts.append((start, goal))
        # Slot h flies the h-th distinct feasible class (by class id: by length). Slots left
        # over are skipped, their reasons the pair's duplicates first, then its infeasible
        # classes, then classes the topological planner did not find.
        fly_ok = [c for c in classes if c.ok and not c.duplicate_of]
        short = (["duplicate_homotopy_class"] * sum(c.ok and c.duplicate_of > 0 for c in classes)
                 + ["global_plan_infeasible"] * sum(not c.ok for c in classes))
        for h, ep_id in enumerate(ids, start=1):
            c = fly_ok[h - 1] if h <= len(fly_ok) else None
            if c is None:
                k = h - 1 - len(fly_ok)
                plan.skipped[ep_id] = short[k] if k < len(short) else "no_homotopy_class"
            else:
                seed = int(np.random.SeedSequence([job.scene_seed, job.index, pair, h]).generate_state(1)[0])
                plan.episodes.append(PlannedEpisode(ep_id, pair, h, np.asarray(start, float), np.asarray(goal, float),
                                                    np.asarray(c.bspline.ctrl, float), float(c.bspline.dt),
                                                    float(c.bspline.lambda_obs), seed))
        log(f"map {job.index} ({job.family}/{job.scene_seed}) pair {pair}: {len(classes)} classes planned, "
            f"{sum(c.ok for c in classes)} feasible, {len(fly_ok)} distinct")
    if starts:
        plan.dynamic = pair_obstacles(job, cfg, starts, float(scene.bounds()[1][0] - scene.bounds()[0][0]))
    if device is None:
        plan.gmap = None  # a planning worker's result: the flight builds its own (attach_map)
    else:
        import warp as wp

        if wp.get_device(device).is_cuda:
            plan.gmap = privileged_map(scene, cfg, device)
    return plan


def privileged_map(scene, cfg: Config, device: str):
    """The privileged global map the flight reads (collision, d_clear) and the planner
    plans on: shapes grown by half a voxel diagonal, so nothing thinner than a voxel falls
    between centres (conservative by at most that), truncated at 8 m so that eq. 30's 3 m
    and 6 m clearance thresholds can be read from it."""
    from ..mapping.global_map import GlobalMap

    res = cfg.planner.esdf_resolution
    return GlobalMap(scene, res, device=device, truncation=8.0, margin=0.5 * math.sqrt(3.0) * res)


def attach_map(plan: MapPlan, cfg: Config, device: str) -> MapPlan:
    """A worker's plan (no privileged map) with the flight's map built on ``device``."""
    if plan.gmap is None:
        plan.gmap = privileged_map(plan.scene, cfg, device)
    return plan


def pair_obstacles(job: MapJob, cfg: Config, starts, L: float):
    """The map's moving obstacles (7.3: "~10 % of episodes include 1-3 moving
    obstacles"). A map's drones share one world, so the draw is per map: with probability
    scenes.dynamic_share, U{dynamic_count} obstacles along the first pair's route and one
    along each other pair's, each pair's from its own stream. Along the first pair's route
    alone (before 2026-12-21) the other pairs' episodes met them only where routes
    crossed: on 40 maps each of forest, urban and office (8 pairs, straight flights at
    7 m/s, within 5 m as eq. 57 counts) 4.7-5.9 % of the episodes met one against the
    10 % asked; now 12.2-12.5 % (5 of the 40 maps dynamic by chance), every episode of a
    dynamic map meets one, 60-70 % of them 1-3 and the rest up to 7 where routes cross
    (D_dynamic is 1 from 2 on). starts: [(start, goal)] m; L: the map side m."""
    import dataclasses

    from ..scenes.dynamic import concatenate, empty, sample_dynamic_obstacles

    if not starts:
        return empty()
    first = sample_dynamic_obstacles(cfg.scenes, _pair_rng(job, 0, 4), starts[0][0], starts[0][1], L=L,
                                     speed=cfg.data.avg_velocity)
    if not first.count:
        return first
    one = dataclasses.replace(cfg.scenes, dynamic_count=[1, 1])
    return concatenate([first] + [sample_dynamic_obstacles(one, _pair_rng(job, pair, 4), s, g, L=L,
                                                           speed=cfg.data.avg_velocity, force=True)
                                  for pair, (s, g) in enumerate(starts) if pair > 0])


def _unguided_class(emap, start, goal, cfg: Config, lam: float, device: str) -> list:
    from ..planning.bspline_opt import refine
    from ..planning.kinodynamic import KinodynamicAstar, KinoParams
    from ..planning.topo import ClassPlan

    kino = KinodynamicAstar(emap, KinoParams.from_config(cfg.planner)).search(start, goal)
    if not kino.ok:
        return []
    b = refine(kino, emap, cfg.planner, lambda_obs=lam, device=device)
    path = kino.sample(0.1)[1]
    return [ClassPlan(1, path, kino, b, b.ok, "unguided kinodynamic A* (no roadmap class)" if b.ok else b.reason)]


@dataclass
class _Track:
    """One drone's episode record for _episode: its step arrays (field -> (T, ...)) and
    what the fleet loop counted."""

    steps: dict
    terminal: str = "NONE"
    replans: int = 0
    rescaled: int = 0  # logged actions whose eq. 33-37 profile failed the gate (ExpertActions.extract_gated)


class _FleetRecord:
    """The fleet's episode state and step record, batched over drones.

    Per drone: active, terminal (TERMINAL_TYPES index), replans, rescaled, bad_tracking
    (consecutive steps off the reference), ok_run (consecutive frames passing the depth
    check), estop (the last replan ended in an emergency stop). The record holds a field
    as one (n, rows, ...) buffer in the field's dtype; a step's values for the drones
    logged then go to their row (a drone is logged from step 0 until its terminal step,
    so its row is the step), and a drone's episode is the view of its first count rows:
    no per-drone loop a step and no reordering at the end. The buffers start at 32 rows
    and double as the flight goes on (up to ``rows``): they hold n x (at most twice the
    longest episode so far) rows a field, where the per-drone lists held the sum of the
    episodes' lengths (the image fields' worst case decides the scratch spill, fly).
    Episodes keep views of the buffers, which live until the last of them is dropped. A Python loop per drone and field each step had cost
    ~1.5 s of host time per 1024 drone-seconds, and reordering the rows at the end another
    1.5 s (H200, 2026-12-21)."""

    def __init__(self, n: int, rows: int, fields: dict):
        self.n, self.rows = int(n), int(rows)
        self.fields = fields
        self.active = np.ones(n, bool)
        self.terminal = np.zeros(n, np.int64)  # TERMINAL_TYPES.index("NONE") == 0
        self.replans = np.zeros(n, np.int64)
        self.rescaled = np.zeros(n, np.int64)
        self.bad_tracking = np.zeros(n, np.int64)
        self.ok_run = np.zeros(n, np.int64)
        self.estop = np.zeros(n, bool)
        self.count = np.zeros(n, np.int64)  # rows logged a drone
        self._cap = min(self.rows, 32)
        self._buf: dict = {}

    def add(self, ids, rec: dict):
        """One step's rows: ids (m,) drones, rec field -> (m, ...) values (cast to the
        field's dtype)."""
        ids = np.asarray(ids, np.int64)
        row = self.count[ids]
        top = int(row.max()) if row.size else -1
        if top >= self.rows:
            raise IndexError(f"_FleetRecord: row {top} past the {self.rows} rows of the flight")
        if top >= self._cap:
            cap = min(self.rows, max(2 * self._cap, top + 1))
            for name, b in self._buf.items():
                grown = np.empty((self.n, cap) + b.shape[2:], b.dtype)
                grown[:, :self._cap] = b
                self._buf[name] = grown
            self._cap = cap
        # A run of consecutive drones at one row (every drone alive: most steps) is a basic
        # slice, a strided block copy; others scatter by fancy indexing.
        block = (ids.size > 0 and int(ids[-1]) - int(ids[0]) == ids.size - 1 and bool((row == row[0]).all())
                 and bool((np.diff(ids) == 1).all()))
        at = (slice(int(ids[0]), int(ids[-1]) + 1), int(row[0])) if block else (ids, row)
        for name, v in rec.items():
            v = np.asarray(v)
            if name not in self._buf:
                f = self.fields.get(name)
                dt = np.dtype(f.dtype) if f is not None else v.dtype
                self._buf[name] = np.empty((self.n, self._cap) + v.shape[1:], dt)
            self._buf[name][at] = v
        self.count[ids] += 1

    def track(self, i: int) -> _Track:
        c = int(self.count[i])
        return _Track(steps={name: b[i, :c] for name, b in self._buf.items()},
                      terminal=TERMINAL_TYPES[int(self.terminal[i])], replans=int(self.replans[i]),
                      rescaled=int(self.rescaled[i]))


def _plan_reference(ctrl, dt, t, yaw_prev, v_min=0.5):
    """Sample B B-splines (B, n, 3) (one knot span dt) at times t (K,) from their start:
    p, v, a, j (B, K, 3), yaw and yaw rate (B, K) along the horizontal velocity; where the
    plan is slower than v_min m/s the last heading is held (from yaw_prev (B,) before the
    first sample), and yaw is unwrapped for the controller."""
    ctrl = np.asarray(ctrl, np.float64)
    B = ctrl.shape[0]
    tt = np.clip(np.asarray(t, np.float64), 0.0, (ctrl.shape[1] - 3) * dt)
    p, v, a, j = bs.evaluate_reference(ctrl, np.broadcast_to(tt, (B, tt.size)), dt)
    sp = np.hypot(v[..., 0], v[..., 1])
    fast = sp > v_min
    raw = np.arctan2(v[..., 1], v[..., 0])
    # Hold: each sample takes the heading of the last fast sample at or before it, or
    # yaw_prev; then unwrap the sequence [yaw_prev, ...] (steps taken mod 2 pi into [-pi, pi]).
    K = tt.size
    last = np.maximum.accumulate(np.where(fast, np.arange(K)[None, :], -1), axis=1)
    seq = np.concatenate([np.asarray(yaw_prev, np.float64).reshape(B, 1),
                          np.where(last >= 0, np.take_along_axis(raw, np.maximum(last, 0), axis=1),
                                   np.asarray(yaw_prev, np.float64).reshape(B, 1))], axis=1)
    steps = np.remainder(np.diff(seq, axis=1) + np.pi, 2 * np.pi) - np.pi
    yaw = seq[:, :1] + np.cumsum(steps, axis=1)
    yaw_rate = np.where(fast, (v[..., 0] * a[..., 1] - v[..., 1] * a[..., 0]) / np.maximum(sp ** 2, 1e-9), 0.0)
    return p, v, a, j, yaw, yaw_rate


def _progress(ctrl, n_ctrl, dt, pos, t_prev, window=2.0, step=0.02):
    """Time (B,) on each global plan nearest to pos (B, 3), searched forward from t_prev
    (B,) over ``window`` s (monotone). ctrl (B, n_max, 3) padded, n_ctrl (B,) real counts."""
    T = (np.asarray(n_ctrl) - 3) * dt
    ts = np.asarray(t_prev, np.float64)[:, None] + np.arange(int(round(window / step)) + 1)[None, :] * step
    inside = ts <= np.minimum(T, np.asarray(t_prev) + window)[:, None] + 1e-9
    p = bs.evaluate_reference(ctrl, np.minimum(ts, T[:, None]), dt, n_ctrl=n_ctrl)[0]
    d = np.where(inside, np.linalg.norm(p - np.asarray(pos)[:, None, :], axis=2), np.inf)
    k = np.argmin(d, axis=1)
    return np.where(inside.any(axis=1), ts[np.arange(len(k)), k], T)


def _quat_rotate_inv(q, v):
    qc = np.asarray(q, np.float64).copy()
    qc[..., :3] *= -1.0
    return quat_rotate(qc, v)


def _host(a) -> np.ndarray:
    return a.numpy() if is_device(a) else np.asarray(a)


class _MapCameras:
    """The depth camera of a multi-map fleet: one :class:`DepthCamera` per map over that
    map's drones (consecutive slices of the fleet), so each drone sees its own map in the
    map's own frame, with the map's lighting, fog, rain and materials and the map's noise
    stream (seed from the scene seed, keyed by the drone's place among its map's drones).
    A single-map fleet is exactly one camera. ``step`` returns the delayed frames (N, S, S)
    m concatenated over the maps in fleet order and sets, for that delayed frame,
    ``valid`` (N,) bool (a delayed frame exists), ``kept`` (N,) (its kept share,
    DepthCamera.last_kept), ``analytic_delayed`` (N, S, S) m and ``rgb_delayed`` (N, H, W, 3)
    uint8 (zeros until a frame exists; with keep_analytic / sensor.rgb).

    Why not one camera over one combined scene (maps side by side at offsets): the
    appearance is per scene (illuminance drives the image and low-light depth noise, fog,
    rain, the metallic table indexed by object id), and the renderer and noise kernels take
    it as scalars; each per-map render is still one launch over all of that map's drones.

    Pipelined on CUDA (frame delay of at least one tick): the frame step k uses was captured
    at k - delay, so capture k is rendered and matched on a side stream
    (:class:`rapid_kernels.sidestream.SideStream`) while the host and the default stream fly
    step k; step k + 1 collects it. Same frames, same order, same values: only the waiting
    moves. The delay line is therefore kept here, on the host, not in DepthCamera.step."""

    def __init__(self, plans, counts, s_cfg, *, device: str, keep_analytic: bool):
        from ..sensors.depth_camera import DepthCamera

        self.plans = list(plans)
        self.cams, self.slices = [], []
        o = 0
        for plan, c in zip(self.plans, counts):
            cam = DepthCamera(plan.scene, c, s_cfg, device=device, seed=plan.job.scene_seed % (2**31 - 2))
            cam.keep_analytic = keep_analytic
            self.cams.append(cam)
            self.slices.append(slice(o, o + c))
            o += c
        self.n, self.keep_analytic, self.rgb_on = o, keep_analytic, bool(s_cfg.rgb)
        self.out_shape, self.rgb_shape = (o, s_cfg.output_size, s_cfg.output_size), (o, s_cfg.height, s_cfg.width, 3)
        self.intr = self.cams[0].intr
        self.delay_frames = self.cams[0].delay.frames
        self.valid = self.kept = self.analytic_delayed = self.rgb_delayed = None
        # sgm mode, several maps: every map's pairs go through one Sgm over the whole fleet
        # (matching does not depend on the scene), so its passes run N pairs wide instead of
        # a map's few (32 drones a map at 1024 drones in flight).
        self.sgm = self.pairs = None
        if s_cfg.depth_mode == "sgm" and len(self.cams) > 1:
            from rapid_kernels.sgm import Sgm, SgmParams

            self.sgm = Sgm(o, s_cfg.height, s_cfg.width,
                           params=SgmParams(num_disp=s_cfg.num_disparities, cost=s_cfg.sgm_cost), device=device)
            self.pairs = tuple(wp.empty((o, s_cfg.height, s_cfg.width), dtype=float, device=device)
                               for _ in range(2))
        # (InOrder on the CPU: the same collect-then-submit order, nothing runs ahead)
        self.side = (SideStream.for_device(device) or InOrder()) if self.delay_frames >= 1 else None
        if s_cfg.depth_mode == "sgm" and len(self.cams) == 1:
            self.cams[0].sgm  # built now, in the default pool: built in a capture, it would be the side pool's
        self._calls = 0
        self._pending = None  # (index, per-map device frames) of the capture in flight
        self._done = {}  # collected captures by index: host depth, kept, analytic, rgb

    def step(self, cam_pos, cam_quat, *, t: float, speed, cam_vel, cam_omega, frame: int) -> np.ndarray:
        """Capture every map's drones at poses (N, 3) m / (N, 4) xyzw with velocities (N, 3)
        world (each map's moving obstacles at t, s) and return the frames captured
        ``delay_frames`` calls ago (see the class docstring)."""
        k = self._calls
        self._calls += 1
        kw = dict(t=t, speed=speed, cam_vel=cam_vel, cam_omega=cam_omega, frame=frame)
        if self.side is not None:
            self._collect()
            with self.side.scope():
                self._submit(k, cam_pos, cam_quat, **kw)
        else:
            self._submit(k, cam_pos, cam_quat, **kw)
            self._collect()
        j = k - self.delay_frames
        for i in [i for i in self._done if i < j]:
            del self._done[i]
        got = self._done.get(j)
        self.valid = np.full(self.n, got is not None)
        if got is None:  # no delayed frame yet (the delay line's zeros)
            got = dict(depth=np.zeros(self.out_shape, np.float32), kept=np.ones(self.n),
                       analytic=np.zeros(self.out_shape, np.float32) if self.keep_analytic else None,
                       rgb=np.zeros(self.rgb_shape, np.uint8) if self.rgb_on else None)
        self.kept, self.analytic_delayed, self.rgb_delayed = got["kept"], got["analytic"], got["rgb"]
        return got["depth"]

    def _submit(self, k, cam_pos, cam_quat, *, t, speed, cam_vel, cam_omega, frame):
        # Everything stays on the device (no host read): on the side stream nothing waits.
        outs, states = [], []
        for plan, cam, sl in zip(self.plans, self.cams, self.slices):
            kw = {"dyn": plan.dynamic, "t": t} if plan.dynamic.count else {}
            st = cam.begin_capture(cam_pos[sl], cam_quat[sl], frame=frame, speed=speed[sl], cam_vel=cam_vel[sl],
                                   cam_omega=cam_omega[sl], **kw)
            if self.sgm is not None:  # into the fleet's stacks, matched together below
                for dst, src in zip(self.pairs, (st["left"], st["right"])):
                    wp.copy(dst[sl], src.reshape(dst[sl].shape))
            states.append(st)
        disp = self.sgm.disparity(*self.pairs) if self.sgm is not None else None
        for cam, sl, st in zip(self.cams, self.slices, states):
            outs.append(cam.finish_capture(st, None if disp is None else disp[sl], host=False))
        self._pending = (k, outs)

    def _collect(self):
        # The capture in flight to the host: frames, kept shares, analytic twins, RGB. The
        # cameras' "last" attributes are this capture's (nothing was submitted since).
        if self._pending is None:
            return
        k, outs = self._pending
        self._pending = None
        side = self.side or InOrder()
        side.wait()
        with side.scope():
            self._done[k] = dict(
                depth=np.concatenate([_host(o) for o in outs]),
                kept=np.concatenate([cam.last_kept for cam in self.cams]),
                analytic=np.concatenate([_host(cam.last_analytic) for cam in self.cams]) if self.keep_analytic else None,
                rgb=np.concatenate([cam.rgb for cam in self.cams]) if self.rgb_on else None)

    def close(self):
        """Wait for a capture still in flight and drop every capture's device results; the
        caller trims the side stream's pool once this object is gone too."""
        self._pending = None
        for cam in self.cams:
            cam.drop_last()
        if self.side is not None:
            self.side.wait()

    def __del__(self):
        # The side stream may still read this object's buffers (an exception mid-flight).
        try:
            if getattr(self, "side", None) is not None:
                self.side.wait()
        except Exception:  # interpreter teardown: nothing left to protect
            pass


class _PrivilegedClearance:
    """d_clear of eq. 31 for a multi-map fleet, each drone on its own map's privileged ESDF
    (the map's own frame). Maps of one grid shape and resolution (easy/medium maps
    250x250x50, hard ones 500x500x75 at 0.2 m) share one :class:`EsdfQuery`: their ESDFs
    are copied once into one (B, nx, ny, nz) array and each cone reads ``map_index``; a
    group of one map reads that map's ESDF in place.

    Moving obstacles (``dynamics``, one DynamicObstacles a map) enter analytically: a
    drone's d_clear is also at most the least signed distance from the voxel-spaced points
    of its cone to the obstacles at time t, less the static shapes' voxel margin. That is
    what Algorithm 10's re-stamped global map would give, at the cost of a few thousand
    distances a drone: ``GlobalMap.update_dynamic`` re-stamps and updates a map's exact
    ESDF, which took 1-5 s a tick for a 250 x 250 x 50 forest map with an 8 m truncation
    on this 2-core CPU (a moving obstacle's window spans 16 m beyond it), and the flight
    reads the global map only here."""

    def __init__(self, gmaps, owner, *, device: str, dynamics=None, margin: float = 0.0):
        from rapid_kernels.query import EsdfQuery

        import warp as wp

        groups: dict = {}
        for j, gm in enumerate(gmaps):
            groups.setdefault((tuple(gm.grid.shape), float(gm.grid.resolution)), []).append(j)
        self.groups = []
        owner = np.asarray(owner)
        for (shape, res), maps in groups.items():
            q = EsdfQuery(shape, res, batch=len(maps), device=device)
            if len(maps) == 1:
                esdf = gmaps[maps[0]].esdf.esdf
            else:
                nvox = int(np.prod(shape))
                esdf = wp.empty(len(maps) * nvox, dtype=float, device=device)
                for b, j in enumerate(maps):
                    wp.copy(esdf, gmaps[j].esdf.esdf.reshape((nvox,)), dest_offset=b * nvox, count=nvox)
            drones = np.flatnonzero(np.isin(owner, maps))
            local = np.searchsorted(np.asarray(maps), owner[drones]).astype(np.int32)
            self.groups.append((q, esdf, [gmaps[j].grid.origin for j in maps], drones, local))
        self.res = float(gmaps[0].grid.resolution) if gmaps else 0.2
        self.margin = float(margin)
        self.dyn = [] if dynamics is None else [(d, np.flatnonzero(owner == j)) for j, d in enumerate(dynamics)
                                                if d.count and (owner == j).any()]
        self._lattice = {}

    def _cone_points(self, length: float, half_angle_deg: float):
        """Points of a cone along +x at the map's voxel spacing (the centres the cone kernel
        reads, in the cone's own frame), and of the whole ball (a drone at rest)."""
        key = (float(length), float(half_angle_deg))
        if key not in self._lattice:
            step = max(self.res, 2.0 * length / 120.0)  # at most 121^3 points before the cut (long cones coarser)
            r = np.arange(-length, length + 1e-9, step)
            g = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
            g = g[np.linalg.norm(g, axis=1) <= length]
            cone = g[g[:, 0] >= np.linalg.norm(g, axis=1) * math.cos(math.radians(half_angle_deg))]
            self._lattice[key] = (cone, g)
        return self._lattice[key]

    def dynamic_clearance(self, pos, vel, t: float, *, length: float, half_angle_deg: float,
                          upper=None) -> np.ndarray:
        """(N,) m: the least distance from each drone's cone (eq. 31) to its map's moving
        obstacles at time t, less the voxel margin; +inf for drones on maps without, and
        for drones whose obstacles are all too far to come below ``upper`` (N,) m (the
        static d_clear: only the smaller of the two is used)."""
        out = np.full(len(pos), np.inf)
        if not self.dyn:
            return out
        cone, ball = self._cone_points(length, half_angle_deg)
        pos = np.asarray(pos, np.float64)
        vel = np.asarray(vel, np.float64)
        for dyn, drones in self.dyn:
            if upper is not None:  # a lower bound of each obstacle's distance to the ball
                reach = np.where(dyn.shape == 0, dyn.size[:, 0], np.linalg.norm(dyn.size, axis=1))
                gap = np.linalg.norm(pos[drones, None] - dyn.positions(t)[None], axis=2) - reach - length
                drones = drones[gap.min(axis=1) - self.margin < np.asarray(upper)[drones]]
                if not len(drones):
                    continue
            v = vel[drones]
            nv = np.linalg.norm(v, axis=1)
            moving = nv > 1e-6  # as the cone kernel: at rest, the whole ball
            for b in drones[~moving]:
                out[b] = dyn.signed_distance(ball + pos[b], t).min() - self.margin
            if moving.any():  # each cone in its frame (x along the velocity), one batch a map
                x = v[moving] / nv[moving, None]
                a = np.where((np.abs(x[:, 2]) < 0.9)[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
                y = np.cross(a, x)
                y /= np.linalg.norm(y, axis=1, keepdims=True)
                frames = np.stack([x, y, np.cross(x, y)], axis=1)  # (m, 3, 3), rows the cone's axes
                ids = drones[moving]
                for c in range(0, len(ids), 16):  # 16 cones at a time: (16, P, K, 3) doubles
                    pts = np.einsum("pk,mkj->mpj", cone, frames[c:c + 16]) + pos[ids[c:c + 16], None]
                    out[ids[c:c + 16]] = dyn.signed_distance(pts, t).min(axis=1) - self.margin
        return out

    def __call__(self, pos, vel, *, length: float, half_angle_deg: float, empty: float, t: float = 0.0) -> np.ndarray:
        """pos, vel (N, 3) world m, m/s -> d_clear (N,) m (``empty`` where a cone has no voxel)
        at time t (s), the moving obstacles included."""
        out = np.empty(len(pos), np.float32)
        for q, esdf, origins, drones, local in self.groups:
            out[drones] = q.cone_clearance(esdf, origins, pos[drones], vel[drones], length=length,
                                           half_angle_deg=half_angle_deg, map_index=local, empty=empty)
        if self.dyn:
            out = np.minimum(out, self.dynamic_clearance(pos, vel, t, length=length, half_angle_deg=half_angle_deg,
                                                         upper=out)).astype(np.float32)
        return out


def fly(plan, cfg: Config, schema: Schema, *, device: str = "cpu", log=print, progress=None,
        max_steps: int | None = None, timers: dict | None = None, scratch=None, spill_bytes: int | None = None) -> list:
    """Stage 2 + 3: fly the planned episodes of one MapPlan, or of a list of MapPlans, as
    one fleet; returns Episodes in fleet order (plan by plan, each plan's episodes in order).

    Several maps share a fleet without offsets: each drone is its own Newton world, so the
    drones of map j fly in map j's own frame (world ENU of that map), its collision test
    reads map j's primitives and moving obstacles (the monitor's per-drone sets), its camera
    renders map j (:class:`_MapCameras`), its d_clear reads map j's privileged ESDF
    (:class:`_PrivilegedClearance`); local maps and the replanner are per drone already. Every
    logged position is therefore in its map's own frame, as in a single-map flight. The
    fleet's physics/odometry seed is the first map's scene seed.
    progress(steps) is called after each logging step with the number of drones logged.
    max_steps stops after that many logging steps (benchmarks; episodes then lack a
    terminal state). timers: a dict that receives seconds per stage (sense, map, state,
    replan, action, record, physics), with a device synchronisation at each boundary.
    scratch: a directory where the image fields of the records (see
    :mod:`rapid_app.pipeline.spill`) go when the whole fleet's would exceed spill_bytes
    (default a quarter of physical memory); None keeps every record in memory."""
    from ..device import synchronize

    clock = [time.perf_counter()]

    def lap(stage):
        if timers is not None:
            # the default stream only: the camera's side stream runs on across stages
            synchronize(device, default_stream_only=True)
            now = time.perf_counter()
            timers[stage] = timers.get(stage, 0.0) + now - clock[0]
            clock[0] = now

    from rapid_kernels.camera import Intrinsics
    from rapid_kernels.collision import CollisionMonitor
    from rapid_kernels.imu import ImuParams
    from rapid_kernels.occupancy import OccupancyParams
    from rapid_kernels.temporal import DepthHistory, MotionHistory

    from ..mapping.local_map import LocalMapFleet
    from ..planning.actions import ExpertActions
    from ..planning.local import EMERGENCY_STOP, LocalReplanner
    from ..sim.episode import sample_episode
    from ..sim.fleet import QuadrotorFleet
    from ..sim.imu_log import ImuLog

    # Maps without a planned episode add no drone (and no camera of zero drones).
    plans = [p for p in (plan if isinstance(plan, (list, tuple)) else [plan]) if p.episodes]
    eps = [e for p in plans for e in p.episodes]
    owner = np.repeat(np.arange(len(plans)), [len(p.episodes) for p in plans])  # drone -> map (index in plans)
    n = len(eps)
    if n == 0:
        return []
    d, p_cfg, s_cfg = cfg.data, cfg.planner, cfg.sensor
    if s_cfg.rgb and "rgb" not in schema.field_map():
        # the RGB image has its own noise stream and feeds nothing else: not logged, not rendered
        s_cfg = dataclasses.replace(s_cfg, rgb=False)
    col = CollisionMonitor.exact(n, [p.scene.primitives(device) for p in plans], [p.dynamic for p in plans],
                                 set_index=owner, threshold=cfg.sim.collision_distance, cutoff=4.0, bin_size=2.0,
                                 device=device)
    params = sample_episode([e.seed for e in eps], cfg)
    fleet = QuadrotorFleet(n, cfg=cfg, device=device, collision=col, seed=plans[0].job.scene_seed % (2**31 - 2))
    starts = np.stack([e.start for e in eps])
    goals = np.stack([e.goal for e in eps])
    ctrl_g = [e.ctrl for e in eps]
    dt_g = [e.dt for e in eps]  # knot span of each global plan (s)
    if len(set(dt_g)) != 1:
        raise ValueError(f"fly: the global plans of one fleet need one knot span, got {sorted(set(dt_g))}")
    knot = dt_g[0]
    # The global plans padded to one array (B, n_max, 3) with their real lengths.
    n_g = np.array([len(c) for c in ctrl_g])
    G = np.stack([np.concatenate([c, np.repeat(c[-1:], n_g.max() - len(c), axis=0)]) for c in ctrl_g])
    # Start heading: along the global plan's first half second.
    head = bs.evaluate_reference(G, np.minimum(0.5, (n_g - 3) * knot)[:, None], knot, n_ctrl=n_g)[0][:, 0]
    yaw0 = np.arctan2(head[:, 1] - starts[:, 1], head[:, 0] - starts[:, 0])
    # 7.2.1: each episode flies its plan with its heading offset by delta_yaw ~ U(-0.3, 0.3)
    # rad (the camera looks that much off the path); delta_roll is drawn and recorded, but
    # a quadrotor's roll is the controller's to set, so it is not imposed.
    pert = np.array([np.random.default_rng(e.seed).uniform(-d.perturbation_rad, d.perturbation_rad, 2)
                     for e in eps])
    yaw0 = yaw0 + pert[:, 1]
    fleet.reset(params, pos=starts, yaw=yaw0)
    # The estimate and the clearance exist from t = 0 (they are otherwise first written at
    # the first control tick / physics step): the first replan starts from the drone.
    fleet.odometry.update(fleet.state_0.body_q, fleet.state_0.body_qd, 0.0, fleet.controller.tick)
    col.update(fleet.state_0.body_q, fleet.step_counter)
    # The expert's local map integrates the analytic frame of the same render (privileged,
    # like its global map): SGM's phantom returns in dim, textureless scenes would otherwise
    # stop it. The logged depth is always the sensor's (generate.expert_map_depth).
    # Its twin has no dropouts (DepthCamera._artefacts): a dropout reads 0, and the map
    # would carve free space through the surface along that ray.
    expert_analytic = cfg.generate.expert_map_depth == "analytic"
    cam = _MapCameras(plans, [len(p.episodes) for p in plans], s_cfg, device=device, keep_analytic=expert_analytic)
    S = s_cfg.output_size
    ci = cam.intr
    intr_s = Intrinsics(ci.fx * S / ci.width, ci.fy * S / ci.height, ci.cx * S / ci.width, ci.cy * S / ci.height, S, S)
    # The occupancy model's range is the sensor's: a return beyond it reads 0 (no return).
    local = LocalMapFleet(n, device=device, esdf_method=p_cfg.local_esdf_method,
                          unknown_occupied=p_cfg.unknown_space == "pessimistic",
                          params=OccupancyParams(min_range=s_cfg.min_range, max_range=s_cfg.max_range))
    map_every = int(round(d.logging_hz / p_cfg.esdf_rate_hz))  # planner.esdf_rate_hz (validated a divisor)
    lrp = LocalReplanner(n, map_shape=local.shape, resolution=local.res, truncation=local.trunc, cfg=p_cfg,
                         mass=float(params.mass.mean()), device=device)
    lrp.set_reference(ctrl_g)
    lrp.set_lambda_obs(np.array([e.lambda_obs for e in eps]))
    actions = ExpertActions(n, action=cfg.action, planner=p_cfg, device=device)
    clearance = _PrivilegedClearance([p.gmap for p in plans], owner, device=device,
                                     dynamics=[p.dynamic for p in plans], margin=plans[0].gmap.margin)
    dh = DepthHistory(n, schema.K, intr_s, device=device, min_range=s_cfg.min_range, max_range=s_cfg.max_range)
    mh = MotionHistory(n, schema.M, f_log=d.logging_hz, v_max=p_cfg.v_max, a_max=p_cfg.a_max,
                       omega_max=p_cfg.omega_max, device=device)

    phys_per_log = int(round(d.physics_hz / d.logging_hz))
    imu = None
    if schema.imu_samples:
        sc = cfg.sensor
        imu = ImuLog(n, ImuParams(sc.imu_rate_hz, sc.sigma_acc, sc.sigma_gyro, sc.bias_acc_rw, sc.bias_gyro_rw),
                     physics_hz=d.physics_hz, logging_hz=d.logging_hz, seed=int(eps[0].seed) & 0x7FFFFFFF,
                     device=device)
    ticks_per_log = d.controller_hz / d.logging_hz
    replan_every = max(1, int(round(d.logging_hz / p_cfg.local_replan_hz)))
    steps_cap = int(math.ceil(d.timeout_s * d.logging_hz))
    max_steps = steps_cap if max_steps is None else min(int(max_steps) - 1, steps_cap)
    k_ref = int(round(p_cfg.horizon_s * d.controller_hz)) + 10
    log_dt = 1.0 / d.logging_hz
    fm = schema.field_map()
    rec_log = _FleetRecord(n, max_steps + 1, fm)
    spill = None
    if scratch is not None:
        limit = default_spill_bytes() if spill_bytes is None else int(spill_bytes)
        need = fleet_spill_bytes(fm, n, max_steps + 1)
        if need > limit:
            spill = StepSpill(scratch, n, max_steps + 1, {k: fm[k] for k in SPILL_FIELDS if k in fm})
            free = shutil.disk_usage(scratch).free
            if free < need:  # the worst case: most episodes end long before the timeout
                log(f"fly: warning: {n} drones' scratch records need up to {need / 1e9:.1f} GB if every episode "
                    f"runs to the timeout; {free / 1e9:.1f} GB free under {scratch}")
    t_ref = np.zeros(n)  # progress on each global plan (s), monotone
    plan_ctrl = None  # (n, n_local, 3) the current local plans (the replanner's fixed size)
    plan_t0 = np.zeros(n)
    plan_costs = np.zeros((n, 4), np.float32)
    plan_clear = np.zeros(n, np.float32)
    plan_ok = np.zeros(n, bool)
    yaw_ref_prev = yaw0.copy()
    ref_tab = None
    pose_hist = []  # estimated camera pose per step, to place frames that arrive late
    clock[0] = time.perf_counter()  # set-up above is not a stage
    for k in range(max_steps + 1):
        t = k * log_dt
        alive = rec_log.active.copy()
        if not alive.any():
            break
        # Moving obstacles reach the expert through its camera (local map), the exact
        # collision test and d_clear (analytically, _PrivilegedClearance); the global ESDF
        # itself stays the static one it planned on.
        bq = host_copy(fleet.state_0.body_q)
        bqd = host_copy(fleet.state_0.body_qd)
        p_true, q_true, v_true = bq[:, :3], bq[:, 3:7], bqd[:, :3]
        od = fleet.odometry
        # The estimate at this instant: the odometry otherwise updates only at the 50 Hz
        # control ticks, 10 or 20 ms before a 20 Hz log step. dt = 0 reads the current
        # truth with the drift so far and advances nothing the controller sees.
        od.update(fleet.state_0.body_q, fleet.state_0.body_qd, 0.0, fleet.controller.tick)
        p_est, v_est, q_est = host_copy(od.est_pos), host_copy(od.est_vel), host_copy(od.est_rot)
        omega = host_copy(od.omega)
        speed = np.linalg.norm(v_true, axis=1)
        # 1. sensing: the camera sees from where the drone really is.
        cp, cq = camera_pose(p_true, q_true)
        # Rolling shutter: the camera's world velocity and angular velocity over the read-out.
        w_world = quat_rotate(q_true, omega)
        cam_vel = v_true + np.cross(w_world, cp - p_true)
        depth = cam.step(cp, cq, t=t, frame=k, speed=speed, cam_vel=cam_vel, cam_omega=w_world)
        delayed_ok, kept = cam.valid, cam.kept  # of the delayed frame
        # synchronised with the delayed depth frame: the capture it came from
        rgb_now = cam.rgb_delayed if "rgb" in fm else None
        lap("sense")
        # 2. mapping at the estimated pose (VIO), 3. the temporal state. The frame that
        # arrives now was captured cam.delay_frames steps ago: it is placed with the
        # estimated camera pose of its capture time, then every frame of the sequence is
        # warped into the current estimated camera (eq. 17's "current body frame").
        cpe, cqe = camera_pose(p_est, q_est)
        pose_hist.append((cpe, cqe))
        cap_p, cap_q = pose_hist[max(0, len(pose_hist) - 1 - cam.delay_frames)]
        if k % map_every == 0:
            local.update(p_est, np.asarray(cam.analytic_delayed) if expert_analytic else depth, cap_p, cap_q, intr_s)
        lap("map")
        dh.push(depth, cap_p, cap_q)
        seq = host_copy(dh.aligned(cpe, cqe))
        v_body = _quat_rotate_inv(q_est, v_est)
        hist = host_copy(mh.push(p_est, v_body, q_est))
        bev = host_copy(local.bev)
        lap("state")
        # 4. local replanning at 10 Hz on the local maps (batched).
        replanned = np.zeros(n, bool)
        if k % replan_every == 0:
            acc = np.zeros((n, 3))
            if plan_ctrl is not None:
                acc = bs.evaluate_reference(plan_ctrl, (t - plan_t0)[:, None], lrp.dt)[2][:, 0]
            t_ref = _progress(G, n_g, knot, p_est, t_ref)
            res = lrp.replan(alive, p_est, v_est, acc, t_ref, local.esdf, local.origins)
            tick = int(round(k * ticks_per_log))
            if ref_tab is None:
                ref_tab = [np.zeros((n, k_ref, 3)) for _ in range(4)] + [np.zeros((n, k_ref)), np.zeros((n, k_ref))]
                offsets = np.zeros(n, np.int32)
            tt = (np.arange(k_ref) + tick) / d.controller_hz - t
            a_idx = np.flatnonzero(alive)
            if plan_ctrl is None:
                plan_ctrl = np.zeros_like(np.asarray(res.ctrl, np.float64))
            plan_ctrl[a_idx] = res.ctrl[a_idx]
            plan_t0[a_idx] = t
            c = np.asarray(res.costs)[a_idx]
            plan_costs[a_idx] = np.stack([c[:, 0], c[:, 1], c[:, 2], c[:, -1]], axis=1)
            plan_clear[a_idx] = res.clearance_min[a_idx]
            plan_ok[a_idx] = res.final_code[a_idx] == 0
            replanned[a_idx] = True
            rows = _plan_reference(plan_ctrl[a_idx], lrp.dt, np.maximum(tt, 0.0), yaw_ref_prev[a_idx] - pert[a_idx, 1])
            rows[4][:] += pert[a_idx, 1:2]
            for dst, src in zip(ref_tab, rows):
                dst[a_idx] = src
            yaw_ref_prev[a_idx] = rows[4][:, 0]
            offsets[a_idx] = tick
            rec_log.replans[a_idx] += 1
            rec_log.estop[a_idx] = np.asarray(res.status)[a_idx] == EMERGENCY_STOP
            fleet.set_reference(ref_tab[0], ref_tab[1], ref_tab[2], ref_tab[4], jerk=ref_tab[3],
                                yaw_rate=ref_tab[5], offset=offsets)
        lap("replan")
        # 5. the action: the current plan's waypoints at 0.1 s from now, adaptive horizon
        # (eq. 30), speed profile (eqs. 33-37), cylindrical (Algorithm 9), padded to N, and
        # gated as logged (Algorithm 8 line 1; ExpertActions.extract_gated).
        yaw_est = yaw_of(q_est)
        # d_clear (eq. 31) from the privileged map: the local maps are truncated at 2 m, below
        # eq. 30's thresholds (3 m, 6 m), so they would always give the short horizon.
        d_clear = clearance(p_est, v_est, length=cfg.action.cone_length,
                            half_angle_deg=cfg.action.cone_half_angle_deg, empty=8.0, t=t)
        ab, act_code, rescaled, _ = actions.extract_gated(plan_ctrl, np.full(n, plan_ctrl.shape[1]), t - plan_t0,
                                                          yaw_est, local.esdf, local.origins, local.res, local.shape,
                                                          limits=lrp.limits, knot_dt=lrp.dt, d_clear=d_clear)
        act_ok = plan_ok & (act_code == 0)
        lap("action")
        # 6. safety, tracking, QC.
        hit, _ = fleet.collisions()
        dist_true = host_copy(col.dist)
        ref_p, ref_v, ref_yaw = ref_tab[0], ref_tab[1], ref_tab[4]
        row = np.clip(int(round(k * ticks_per_log)) - offsets, 0, k_ref - 1)
        e_p = np.linalg.norm(ref_p[np.arange(n), row] - p_true, axis=1)
        e_v = np.linalg.norm(ref_v[np.arange(n), row] - v_true, axis=1)
        e_y = np.abs(np.remainder(ref_yaw[np.arange(n), row] - yaw_of(q_true) + np.pi, 2 * np.pi) - np.pi)
        # Sensor dropout (QC sensor_ok, < 20 %): the share of the delayed frame's true
        # returns that it kept (DepthCamera.last_kept), so sky and far space are not
        # dropouts, and SGM's returns where the truth has none do not hide real ones.
        frame_ok = delayed_ok & (kept >= 0.8)
        thrust = host_copy(fleet.controller.thrust)
        rates = host_copy(fleet.controller.rate)
        if imu is not None:  # the 200 Hz samples of the physics since the last step
            imu_acc, imu_gyro = imu.take()
        a = np.flatnonzero(alive)
        r = rec_log
        r.ok_run[a] = np.where(frame_ok[a], r.ok_run[a] + 1, 0)
        r.rescaled[a] += np.asarray(rescaled, bool)[a]
        tracking_ok = (e_p[a] < 0.5) & (e_v[a] < 1.0)
        r.bad_tracking[a] = np.where(tracking_ok, 0, r.bad_tracking[a] + 1)
        # One decision, in order of precedence: a collision or a reached goal is what
        # happened even on a step where the replanner also gave up. The goal test reads
        # the estimate, as the logged goal vector does (Algorithm 5).
        hit_a = np.asarray(hit)[a] >= 0
        term = np.select([hit_a, np.linalg.norm(goals[a] - p_est[a], axis=1) < 1.0,
                          r.estop[a] | (r.bad_tracking[a] > 5), np.full(a.size, t >= d.timeout_s)],
                         [TERMINAL_TYPES.index(x) for x in ("COLLISION", "GOAL_REACHED", "EMERGENCY_STOP", "TIMEOUT")],
                         0)
        r.terminal[a] = term
        # temporal_ok (9.1.2): the K frames all present and passing the depth check.
        qc = np.stack([r.ok_run[a] >= schema.K, act_ok[a], frame_ok[a], tracking_ok,
                       np.isfinite(bev[a].reshape(a.size, -1)).all(axis=1)], axis=1)
        # (all drones alive, the common case: views, not fancy-indexed copies of the image fields)
        sel = slice(None) if a.size == n else a
        rec = {
            "t": np.full(a.size, t), "timestep": np.full(a.size, k), "depth_seq": seq[sel],
            "odom/position": p_est[sel], "odom/velocity_body": v_body[sel], "odom/quaternion": quat_wxyz(q_est[sel]),
            "odom/angular_vel": omega[sel],
            "ground_truth/position": p_true[sel], "ground_truth/velocity_world": v_true[sel],
            "ground_truth/quaternion": quat_wxyz(q_true[sel]), "delta_history": hist[sel],
            "goal_vector": goals[sel] - p_est[sel], "action/delta_r": np.asarray(ab.dr)[sel],
            "action/delta_psi": np.asarray(ab.dpsi)[sel], "action/waypoints": np.asarray(ab.waypoints_body)[sel],
            "action/num_valid": np.asarray(ab.n)[sel], "action/valid": act_ok[sel],
            "planning/costs": plan_costs[sel], "planning/clearance_min": plan_clear[sel],
            "planning/replan_triggered": replanned[sel], "control/body_rates": rates[sel],
            "control/thrust": thrust[sel],
            "control/tracking_error": np.stack([e_p[sel], e_v[sel], e_y[sel]], axis=1),
            "safety/min_distance": dist_true[sel], "safety/collision_count": hit_a.astype(np.int64),
            "safety/collision_detected": hit_a, "qc_flags": qc,
            "terminal_flags": term != 0, "terminal_type": term,
        }
        if schema.with_bev:
            rec["local_esdf_bev"] = bev[sel]
        if imu is not None:
            rec["imu/accel"], rec["imu/gyro"] = imu_acc[sel], imu_gyro[sel]
        if rgb_now is not None:
            rec["rgb"] = rgb_now[sel]
        if spill is not None:  # the heavy fields go to the scratch files, a row a drone
            for name in [x for x in rec if x in spill]:
                v = rec.pop(name)
                for m, i in enumerate(a):
                    spill.put(name, int(i), int(r.count[i]), v[m])
        r.add(a, rec)
        r.active[a] = term == 0
        lap("record")
        fleet.advance_physics(phys_per_log, imu=imu)
        lap("physics")
        if progress is not None:
            progress(int(alive.sum()))
    side = cam.side
    cam.close()
    del cam  # its buffers back to their pools, then the side pool's spare memory to the driver
    if side is not None:
        side.trim()
    out = [_episode(plans[owner[i]], eps[i], rec_log.track(i), params, i, cfg, schema, device, pert[i], spill)
           for i in range(n)]
    if spill is not None:
        spill.close()  # the episodes' maps stay valid
    return out


def _episode(plan: MapPlan, pe: PlannedEpisode, tr: _Track, params, i: int, cfg: Config, schema: Schema, device,
             pert_i, spill=None):
    """Stage 3: one drone's record -> Episode (metadata of spec 8.1.1 + step arrays)."""
    fm = schema.field_map()
    T = len(tr.steps["t"])
    steps = {name: spill.get(name, i, T) if spill is not None and name in spill else
             tr.steps[name].astype(f.dtype, copy=False) for name, f in fm.items()}
    if tr.terminal == "NONE":  # ran out of steps without a terminal state: QC rejects it
        steps["terminal_flags"][-1] = False
    pos = steps["ground_truth/position"].astype(np.float64)
    seg = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    duration = float(steps["t"][-1] - steps["t"][0])
    dist = float(seg.sum())
    speeds = np.linalg.norm(steps["ground_truth/velocity_world"], axis=1)
    avg = dist / duration if duration > 0 else 0.0
    wind = float(np.linalg.norm(params.wind_mean[i]))
    # Moving obstacles count for this episode (eq. 57, has_moving_obstacles) only if they
    # came within MOVING_NEAR_M of the drone: they are placed along one pair's route, and an
    # episode of another pair may never meet them.
    nmov = 0
    if plan.dynamic.count:
        obs = plan.dynamic.positions(steps["t"].astype(np.float64))  # (T, K, 3)
        near = np.linalg.norm(obs - pos[:, None, :], axis=2).min(axis=0) < MOVING_NEAR_M
        nmov = int(near.sum())
    diff = difficulty(plan.job.family, avg, nmov, wind, v_max=cfg.planner.v_max)
    qc = steps["qc_flags"]
    from ..sim import import_newton

    newton = import_newton()

    q0 = yaw_quat(yaw_of(steps["ground_truth/quaternion"][0][[1, 2, 3, 0]]))
    meta = {
        "episode_id": pe.episode_id, "scene_seed": plan.job.scene_seed, "scene_hash": plan.scene.scene_hash,
        "scene_family": plan.job.family, "pair_id": pe.pair_id,
        "sim_profile": {"engine": "newton", "engine_version": getattr(newton, "__version__", "?"),
                        "physics_dt": 1.0 / cfg.data.physics_hz, "controller_hz": cfg.data.controller_hz,
                        "logging_hz": cfg.data.logging_hz,
                        "render_quality": f"{cfg.sensor.depth_mode} {cfg.sensor.width}x{cfg.sensor.height}",
                        "device": str(device)},
        "planner_profile": {"planner_type": "FastPlanner", "v_max": cfg.planner.v_max, "a_max": cfg.planner.a_max,
                            "j_max": cfg.planner.j_max, "T_horizon": cfg.planner.horizon_s},
        "controller_profile": {"controller_type": "Geometric", "K_p": params.kp[i].tolist(),
                               "K_v": params.kv[i].tolist(), "K_R": params.kr[i].tolist(),
                               "mass": float(params.mass[i]), "inertia": params.inertia[i].tolist(),
                               "motor_tau": float(params.tau[i]),
                               "perturbation_roll_yaw_rad": [float(v) for v in pert_i]},
        "start_pose": {"position": pe.start.tolist(), "quaternion": quat_wxyz(q0).tolist()},
        "global_plan": {"dt": float(pe.dt), "ctrl": np.round(pe.ctrl, 4).tolist()},
        "goal_pose": {"position": pe.goal.tolist(), "quaternion": [1.0, 0.0, 0.0, 0.0]},
        "homotopy_id": pe.homotopy_id, "success": tr.terminal == "GOAL_REACHED",
        "terminal_reason": tr.terminal, "absorbing_reward": 0.0, "duration": duration,
        "distance_traveled": dist, "avg_speed": avg, "max_speed": float(max(speeds.max(), avg)),
        "num_replans": int(tr.replans), "num_actions_rescaled": int(tr.rescaled), "num_steps": T, **diff,
        "has_moving_obstacles": nmov > 0,
        "num_moving_obstacles": nmov, "wind_speed": wind, "obstacle_cost_lambda": float(pe.lambda_obs),
        "valid_step_ratio": float(qc.all(axis=1).mean()),
    }
    assert len(QC_FLAGS) == qc.shape[1]
    return Episode(meta, steps)
