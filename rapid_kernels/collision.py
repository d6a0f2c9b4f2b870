"""Collision terminal test (spec 8.4.1 / section 4 terminal conditions): distance < 0.3 m.

Every physics step, for every drone, the clearance at the drone's position (Newton
``body_q``, world ENU, m) is compared with ``threshold``. Two modes:

- ``exact`` (:meth:`CollisionMonitor.exact`, the terminal test of the generate loop): the
  true signed distance to the scene's primitives (``rapid_kernels.geometry`` exact SDFs
  through the same cell lists as ``PrimitiveSet.distance``) and to the moving obstacles
  (spheres and axis-aligned boxes at p(t) = p0 + v t + A sin(w t + phi) d, evaluated in the
  kernel at t = (step + 1) dt + t0 from the device step counter). Exact to float32 below
  ``cutoff``; ``cutoff`` is read beyond it.
- ESDF (the constructor): a trilinear read of a voxelised ESDF (metres, positive in free
  space; moving obstacles count when the map stamps them). Its error is up to about half
  a voxel, and shapes thinner than a voxel may be missed entirely.

The first step where the distance is below ``threshold`` is recorded per drone in
``hit_step`` (-1: none yet); ``min_dist`` keeps the smallest clearance seen, ``dist`` the
latest. ``step`` is a device counter (int32 [1]) of completed physics steps, advanced by
:func:`advance` after this test, so the value recorded is the 0-based index of the
physics step whose end state is in collision (time (step + 1) dt after the reset).
Neither mode allocates or copies to the host in :meth:`CollisionMonitor.update`, so it is
graph-capturable.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .dynamic import obstacle_position
from .geometry import cell_min_distance, sdf_primitive
from .query import trilinear
from .types import BOX, SPHERE

wp.set_module_options({"enable_backward": False})


@wp.func
def _record(i: int, d: float, threshold: float, step: wp.array(dtype=wp.int32), min_dist: wp.array(dtype=float),
            hit_step: wp.array(dtype=wp.int32), dist_out: wp.array(dtype=float)):
    # Drone i's clearance d this step: latest, smallest so far, first step below threshold.
    dist_out[i] = d
    min_dist[i] = wp.min(min_dist[i], d)
    if d < threshold and hit_step[i] < 0:
        hit_step[i] = step[0]


@wp.kernel
def _clearance_kernel(
    # Model:
    esdf: wp.array(dtype=float),
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    outside: float,
    threshold: float,
    map_index: wp.array(dtype=wp.int32),
    step: wp.array(dtype=wp.int32),
    # Data in:
    body_q: wp.array(dtype=wp.transform),
    # Data in/out:
    min_dist: wp.array(dtype=float),
    hit_step: wp.array(dtype=wp.int32),
    # Out:
    dist_out: wp.array(dtype=float),
):
    i = wp.tid()
    b = map_index[i]
    p = wp.transform_get_translation(body_q[i])
    d, g = trilinear(esdf, b, origins[b], res, dims, p, outside)
    _record(i, d, threshold, step, min_dist, hit_step, dist_out)


@wp.kernel
def _exact_clearance_kernel(
    # Model (B scene sets, primitives and cell lists concatenated):
    prim_kind: wp.array(dtype=wp.int32),
    prim_pos: wp.array(dtype=wp.vec3),
    prim_rot: wp.array(dtype=wp.quat),
    prim_params: wp.array(dtype=wp.vec4),
    prim_obj: wp.array(dtype=wp.int32),
    cell_start: wp.array(dtype=wp.int32),
    cell_items: wp.array(dtype=wp.int32),
    set_cell_base: wp.array(dtype=wp.int32),
    set_bin_origin: wp.array(dtype=wp.vec3),
    set_bins: wp.array(dtype=wp.vec3i),
    bin_size: float,
    cutoff: float,
    dyn_start: wp.array(dtype=wp.int32),
    dyn_kind: wp.array(dtype=wp.int32),
    dyn_params: wp.array(dtype=wp.vec4),
    dyn_p0: wp.array(dtype=wp.vec3),
    dyn_vel: wp.array(dtype=wp.vec3),
    dyn_amp: wp.array(dtype=float),
    dyn_omega: wp.array(dtype=float),
    dyn_phase: wp.array(dtype=float),
    dyn_dir: wp.array(dtype=wp.vec3),
    set_index: wp.array(dtype=wp.int32),
    dt: float,
    t0: wp.array(dtype=float),
    threshold: float,
    step: wp.array(dtype=wp.int32),
    # Data in:
    body_q: wp.array(dtype=wp.transform),
    # Data in/out:
    min_dist: wp.array(dtype=float),
    hit_step: wp.array(dtype=wp.int32),
    # Out:
    dist_out: wp.array(dtype=float),
):
    i = wp.tid()
    b = set_index[i]
    x = wp.transform_get_translation(body_q[i])
    # Object id -1 is never a primitive's, so nothing is skipped.
    d = cell_min_distance(prim_kind, prim_pos, prim_rot, prim_params, prim_obj, cell_start, cell_items,
                          set_cell_base[b], set_bin_origin[b], bin_size, set_bins[b], x, -1, cutoff)
    # The state being tested is the end of physics step ``step``.
    t = float(step[0] + 1) * dt + t0[0]
    for k in range(dyn_start[b], dyn_start[b + 1]):
        c = obstacle_position(dyn_p0[k], dyn_vel[k], dyn_amp[k], dyn_omega[k], dyn_phase[k], dyn_dir[k], t)
        d = wp.min(d, sdf_primitive(dyn_kind[k], c, wp.quat_identity(), dyn_params[k], x))
    _record(i, d, threshold, step, min_dist, hit_step, dist_out)


@wp.kernel
def _add_one(counter: wp.array(dtype=wp.int32)):
    counter[0] = counter[0] + 1


def advance(counter, device) -> None:
    """counter[0] += 1 on the device (graph-capturable)."""
    wp.launch(_add_one, dim=1, inputs=[counter], device=device)


def _as_list(x):
    return list(x) if isinstance(x, (list, tuple)) else [x]


class CollisionMonitor:
    """Clearance of N drones, every physics step, from a voxel ESDF or the exact scene.

    ESDF mode (this constructor): B ESDF maps of one grid shape. esdf: wp.array float32 of
    B * nx * ny * nz values ([b, ix, iy, iz] order); origins (B, 3) m (voxel centre formula
    ``origin + (index + 0.5) * res``); map_index (N,) int map of each drone; outside: the
    distance read outside a map (default: free).

    Exact mode: :meth:`exact`.

    Outputs (N,) on the device: ``dist`` m (latest), ``min_dist`` m (smallest since the
    reset), ``hit_step`` int32 (first physics step below ``threshold``, -1: none).
    """

    mode = "esdf"

    def __init__(self, n: int, esdf, shape, resolution: float, origins, *, map_index=None, threshold: float = 0.3,
                 outside: float = 1.0e6, device: str = "cpu"):
        self.n = int(n)
        self.device = device
        self.shape = tuple(int(s) for s in shape)
        o = np.asarray(origins, np.float32).reshape(-1, 3)
        nvox = int(np.prod(self.shape))
        if esdf.size != o.shape[0] * nvox:
            raise ValueError(f"CollisionMonitor: ESDF has {esdf.size} values, expected {o.shape[0]} maps x {nvox}")
        self.esdf = esdf.reshape((esdf.size,)) if esdf.ndim != 1 else esdf
        self.origins = wp.array(o, dtype=wp.vec3, device=device)
        self.res = float(resolution)
        self.dims = wp.vec3i(*self.shape)
        self.map_index = self._index(map_index, o.shape[0], "map_index")
        self._outputs(threshold, outside)

    @classmethod
    def exact(cls, n: int, primitives, dynamic=None, *, set_index=None, dt: float | None = None, t0: float = 0.0,
              threshold: float = 0.3, cutoff: float = 2.0, bin_size: float = 1.0,
              device: str = "cpu") -> "CollisionMonitor":
        """True signed distance (m) of each drone to its scene set's primitives and moving
        obstacles.

        primitives: one :class:`rapid_kernels.geometry.PrimitiveSet` or a list of B (static
        scene, world ENU); dynamic: None, one obstacle set, or a list of B (entries may be
        None), each with the arrays of ``rapid_app.scenes.dynamic.DynamicObstacles``
        (shape (K,) 0 sphere with radius size[0], else an axis-aligned box with half
        extents size (K, 3) m; p0 (K, 3) m, vel (K, 3) m/s, amp (K,) m, omega (K,) rad/s,
        phase (K,) rad, direction (K, 3)); one set given for B > 1 is shared by all.
        set_index (N,) int: each drone's set (default 0). dt: the physics step (s); a
        :class:`rapid_app.sim.fleet.QuadrotorFleet` supplies its own when None (see
        :meth:`bind_clock`). Obstacle time is t = (step + 1) dt + t0, t0 (s) settable with
        :meth:`set_time_origin`. Distances are exact below ``cutoff`` (m) and read
        ``cutoff`` beyond; ``bin_size`` (m) is the cell size of the primitive lists (a cell
        lists every primitive within ``cutoff`` of it).
        """
        self = cls.__new__(cls)
        self.mode = "exact"
        self.n = int(n)
        self.device = device
        sets = _as_list(primitives)
        dyns = _as_list(dynamic)
        if len(dyns) == 1 and len(sets) > 1:
            dyns = dyns * len(sets)
        if len(dyns) != len(sets):
            raise ValueError(f"CollisionMonitor.exact: {len(dyns)} obstacle sets for {len(sets)} scene sets")
        if not cutoff > threshold:
            raise ValueError(f"CollisionMonitor.exact: cutoff {cutoff} m must exceed threshold {threshold} m")
        self.cutoff = float(cutoff)
        self.bin_size = float(bin_size)
        # Concatenate the B sets' primitives and cell lists (host copies: on the CPU
        # ``numpy()`` aliases device memory). Set b's cell c lists items
        # cell_start[base_b + c] .. cell_start[base_b + c + 1], already offset into the
        # concatenated primitives, so the kernel needs one base per set.
        cat = {k: [] for k in ("kind", "pos", "rot", "params", "obj", "start", "items")}
        base, org, bins = [], [], []
        n_prim = n_item = n_cell = 0
        for ps in sets:
            start, items, borg, _, pbins = ps.distance_binning(self.cutoff, self.bin_size)
            for k, a in (("kind", ps.kind), ("pos", ps.pos), ("rot", ps.rot), ("params", ps.params), ("obj", ps.obj)):
                cat[k].append(a.numpy().copy())
            st = start.numpy().astype(np.int64) + n_item
            cat["start"].append(st)
            cat["items"].append(items.numpy().astype(np.int64) + n_prim)
            base.append(n_cell)
            org.append(np.array([borg[0], borg[1], borg[2]], np.float32))
            bins.append(np.array([pbins[0], pbins[1], pbins[2]], np.int32))
            n_prim += ps.n
            n_item += items.shape[0]
            n_cell += st.shape[0]
        if n_item >= 2**31 or n_cell >= 2**31:
            raise ValueError("CollisionMonitor.exact: cell lists exceed int32; raise bin_size or lower cutoff")

        def dev(a, dtype, shape1=None):
            a = np.concatenate(a) if a else np.zeros(0)
            if a.shape[0] == 0:  # Warp kernels need a non-empty array to bind
                a = np.zeros((1,) + ((shape1,) if shape1 else ()), np.float32)
            return wp.array(a, dtype=dtype, device=device)

        self.prim = (dev(cat["kind"], wp.int32), dev(cat["pos"], wp.vec3, 3), dev(cat["rot"], wp.quat, 4),
                     dev(cat["params"], wp.vec4, 4), dev(cat["obj"], wp.int32),
                     dev(cat["start"], wp.int32), dev(cat["items"], wp.int32))
        self.set_cell_base = wp.array(np.asarray(base, np.int32), dtype=wp.int32, device=device)
        self.set_bin_origin = wp.array(np.stack(org), dtype=wp.vec3, device=device)
        self.set_bins = wp.array(np.stack(bins), dtype=wp.vec3i, device=device)

        dk = {k: [] for k in ("kind", "params", "p0", "vel", "amp", "omega", "phase", "dir")}
        dstart = [0]
        for dy in dyns:
            k = 0 if dy is None else int(np.asarray(dy.shape).shape[0])
            if k:
                size = np.asarray(dy.size, np.float32).reshape(k, 3)
                sphere = np.asarray(dy.shape).reshape(k) == 0  # rapid_app.scenes.dynamic.SHAPE_SPHERE
                dk["kind"].append(np.where(sphere, SPHERE, BOX).astype(np.int32))
                # sdf_primitive's parameters: sphere (r, 0, 0, 0), box (hx, hy, hz, 0).
                prm = np.zeros((k, 4), np.float32)
                prm[:, :3] = np.where(sphere[:, None], size[:, :1] * [1, 0, 0], size)
                dk["params"].append(prm)
                for key, src, w in (("p0", dy.p0, 3), ("vel", dy.vel, 3), ("dir", dy.direction, 3)):
                    dk[key].append(np.asarray(src, np.float32).reshape(k, w))
                for key in ("amp", "omega", "phase"):
                    dk[key].append(np.asarray(getattr(dy, key), np.float32).reshape(k))
            dstart.append(dstart[-1] + k)
        self.n_dynamic = dstart[-1]
        self.dyn = (wp.array(np.asarray(dstart, np.int32), dtype=wp.int32, device=device),
                    dev(dk["kind"], wp.int32), dev(dk["params"], wp.vec4, 4), dev(dk["p0"], wp.vec3, 3),
                    dev(dk["vel"], wp.vec3, 3), dev(dk["amp"], float), dev(dk["omega"], float),
                    dev(dk["phase"], float), dev(dk["dir"], wp.vec3, 3))
        self.set_index = self._index(set_index, len(sets), "set_index")
        self.dt = None if dt is None else float(dt)
        self.t0 = wp.array(np.array([t0], np.float32), dtype=float, device=device)
        self._outputs(threshold, self.cutoff)
        return self

    def _index(self, idx, b: int, name: str):
        mi = np.zeros(self.n, np.int32) if idx is None else np.asarray(idx, np.int32).reshape(self.n)
        if self.n and (mi.min() < 0 or mi.max() >= b):
            raise ValueError(f"CollisionMonitor: {name} outside [0, {b})")
        return wp.array(mi, dtype=wp.int32, device=self.device)

    def _outputs(self, threshold: float, outside: float):
        self.threshold = float(threshold)
        self.outside = float(outside)
        self.dist = wp.zeros(self.n, dtype=float, device=self.device)
        self.min_dist = wp.zeros(self.n, dtype=float, device=self.device)
        self.hit_step = wp.zeros(self.n, dtype=wp.int32, device=self.device)
        self.reset()

    def bind_clock(self, dt: float):
        """Use physics step ``dt`` (s) for the moving obstacles' time (exact mode; the fleet
        calls this). Raises if the monitor was built with a different dt."""
        if self.mode != "exact":
            return
        if self.dt is None:
            self.dt = float(dt)
        elif abs(self.dt - float(dt)) > 1e-12:
            raise ValueError(f"CollisionMonitor: built with dt = {self.dt} s, the fleet steps {dt} s")

    def set_time_origin(self, t0: float):
        """Obstacle time at step counter -1 (s): t = (step + 1) dt + t0. A host-to-device
        copy into the same buffer, so a captured graph stays valid."""
        if self.mode == "exact":
            self.t0.assign(np.array([t0], np.float32))

    def reset(self):
        self.min_dist.fill_(self.outside)
        self.hit_step.fill_(-1)

    def update(self, body_q, step_counter):
        """Test body_q (N,) wp.transform (world ENU) at the end of physics step
        ``step_counter[0]`` (int32 [1] device counter)."""
        if self.mode == "exact":
            if self.dt is None:
                raise RuntimeError("CollisionMonitor.exact: no dt; pass dt= or attach the monitor to a fleet")
            wp.launch(_exact_clearance_kernel, dim=self.n,
                      inputs=[*self.prim, self.set_cell_base, self.set_bin_origin, self.set_bins, self.bin_size,
                              self.cutoff, *self.dyn, self.set_index, self.dt, self.t0, self.threshold, step_counter,
                              body_q, self.min_dist, self.hit_step],
                      outputs=[self.dist], device=self.device)
            return
        wp.launch(_clearance_kernel, dim=self.n,
                  inputs=[self.esdf, self.origins, self.res, self.dims, self.outside, self.threshold, self.map_index,
                          step_counter, body_q, self.min_dist, self.hit_step],
                  outputs=[self.dist], device=self.device)
