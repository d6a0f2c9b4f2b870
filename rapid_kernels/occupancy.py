"""Occupancy integration of depth images with free-space carving (log-odds), batched.

Each of B maps (one per drone) has a grid (nx, ny, nz) with its own world origin (the
rolling local maps move) and one depth image per update. A depth pixel (u, v) with
z-depth d in [min_range, max_range] gives the world point
``p = R (d * ((u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1)) + t`` with the camera pose
(t, R) of the optical frame (x right, y down, z forward) in the world. The ray from t to p
is walked voxel by voxel (Amanatides-Woo); voxels it passes are *missed*, the voxel of p is
*hit*. A pixel with no return (d <= 0 or d > max_range) carves free space up to max_range
and hits nothing. Pixels nearer than min_range, and NaN pixels, are ignored.

Like OctoMap, each voxel is updated at most once per frame, hit winning over miss: a
first pass marks per-frame flags (a byte a voxel: the rays' misses by plain byte stores,
then their hits in a second launch, or atomic ORs where flags of an earlier cast are
still pending; see _mark), a second pass applies ``L += l_hit`` or ``L += l_miss``,
clamps to [l_min, l_max] and clears the flag. The result does not depend on thread order. ``observed`` marks voxels ever updated (0: never,
UNKNOWN; else 1 + the voxel's state code as of its last update, so that the state of
a voxel no ray touched is read from one byte; so ``params`` are fixed for the life of the
maps). State: OCCUPIED when L > l_occ, else FREE.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass

import numpy as np
import warp as wp

from .camera import Intrinsics  # noqa: F401  (re-exported: the one camera model)
from .raw import raw_byte, raw_store_byte
from .indexing import Grid, by_rows, entering, make_grid, ring_flat, ring_row, roll_offsets, row_of, voxel_of, wrap_add

wp.set_module_options({"enable_backward": False})

MISS, HIT = 1, 2
# observed: 0 never, else the code of the last update + 1 (see _apply_flag)
OBS_FREE = wp.constant(wp.uint8(1))
OBS_OCC = wp.constant(wp.uint8(2))


@dataclass(frozen=True)
class OccupancyParams:
    """Log-odds model (OctoMap defaults: p_hit 0.7, p_miss 0.4, clamp 0.12-0.97)."""

    l_hit: float = math.log(0.7 / 0.3)
    l_miss: float = math.log(0.4 / 0.6)
    l_min: float = math.log(0.12 / 0.88)
    l_max: float = math.log(0.97 / 0.03)
    l_occ: float = 0.0
    min_range: float = 0.3
    max_range: float = 10.0


@wp.func
def _dda_axis(start: float, delta: float, cell: int, step: int):
    # Ray parameter per voxel crossed (tdelta) and to the first face crossed (tmax) along
    # one axis, for a ray start + t * delta, t in [0, 1] (Amanatides-Woo).
    if wp.abs(delta) <= 1.0e-12:
        return 1.0e30, 1.0e30
    face = float(cell + 1)
    if step < 0:
        face = float(cell)
    return 1.0 / wp.abs(delta), (face - start) / delta


@wp.func
def _mark(flags: wp.array(dtype=wp.int32), b: int, i: int, j: int, k: int, dims: wp.vec3i, value: int,
          store: int) -> bool:
    # Returns whether (i, j, k) lies in the grid. A voxel's flag is byte e of the flag
    # words (raw_byte); a byte per voxel instead of an int32 quarters the flag pass's
    # reads. MISS 1, HIT 2: a byte >= 2 is a hit. Two ways to make hit win whatever the
    # order (the same flags):
    # - store 0: an atomic OR of its word, after a plain read that skips the atomic where
    #   the flag is already at least value (near the camera every ray of a frame crosses
    #   the same few voxels, and their atomics serialised);
    # - store 1: a plain byte store; the rays' misses and their hits are separate
    #   launches (_cast_rays, then _cast_hits), so within a launch every thread writes the
    #   same value and no read or atomic is needed.
    if i >= 0 and j >= 0 and k >= 0 and i < dims[0] and j < dims[1] and k < dims[2]:
        e = ((b * dims[0] + i) * dims[1] + j) * dims[2] + k
        if store != 0:
            raw_store_byte(flags, e, value)
        elif raw_byte(flags, e) < value:
            wp.atomic_or(flags, e >> 2, value << ((e & 3) * 8))
        return True
    return False


@wp.kernel
def _mark_free_box(
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    centres: wp.array(dtype=wp.vec3),
    half: int,
    # Out:
    flags_out: wp.array(dtype=wp.int32),
):
    # A miss flag on every voxel of the (2 half + 1)^3 cube around each map's centre point,
    # by atomic OR (a hit of the same frame still wins, in whichever order they come).
    b, i, j, k = wp.tid()
    c = (centres[b] - origins[b]) / res
    _mark(flags_out, b, int(wp.floor(c[0])) - half + i, int(wp.floor(c[1])) - half + j,
          int(wp.floor(c[2])) - half + k, dims, MISS, 0)


@wp.func
def _ray_ends(b: int, pix: int, origins: wp.array(dtype=wp.vec3), res: float, fx: float, fy: float, cx: float,
              cy: float, width: int, npix: int, min_range: float, max_range: float,
              depth_in: wp.array(dtype=float), cam_pos_in: wp.array(dtype=wp.vec3),
              cam_rot_in: wp.array(dtype=wp.quat)):
    # Pixel pix of map b's frame: (kind, a, e) with kind 0 (the pixel says nothing: NaN,
    # or nearer than min_range), 1 (no return: carve to max_range) or 2 (a return at e),
    # a and e the ray's ends in grid coordinates (voxel units).
    v = pix // width
    u = pix - v * width
    d = depth_in[b * npix + pix]
    kind = int(0)
    a = wp.vec3()
    e = wp.vec3()
    # (NaN: an invalid pixel says nothing, it must not carve free space)
    if d == d and not (d > 0.0 and d < min_range):
        hit = d > 0.0 and d <= max_range
        kind = 1
        dz = max_range
        if hit:
            kind = 2
            dz = d
        ray_c = wp.vec3((float(u) + 0.5 - cx) / fx, (float(v) + 0.5 - cy) / fy, 1.0)
        t0 = cam_pos_in[b]
        p = wp.quat_rotate(cam_rot_in[b], ray_c * dz) + t0
        if not hit:
            # No return: carve along the ray up to max_range (Euclidean) only.
            p = t0 + wp.normalize(p - t0) * max_range
        org = origins[b]
        a = (t0 - org) / res
        e = (p - org) / res
    return kind, a, e


@wp.kernel
def _cast_rays(
    # Model:
    origins: wp.array(dtype=wp.vec3),
    res: float,
    dims: wp.vec3i,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    npix: int,
    min_range: float,
    max_range: float,
    store: int,
    # Data in:
    depth_in: wp.array(dtype=float),
    cam_pos_in: wp.array(dtype=wp.vec3),
    cam_rot_in: wp.array(dtype=wp.quat),
    # Out:
    flags_out: wp.array(dtype=wp.int32),
    hits_out: wp.array(dtype=wp.int32),
):
    # store 0: misses and the hit in this launch; 1: misses here, and the hit's voxel
    # index (-1: none or outside the grid) into hits_out for _cast_hits, which follows
    # (the voxel the walk stopped at, not one recomputed by another kernel).
    b, pix = wp.tid()
    if store != 0:
        hits_out[b * npix + pix] = -1
    kind, a, e = _ray_ends(b, pix, origins, res, fx, fy, cx, cy, width, npix, min_range, max_range, depth_in,
                           cam_pos_in, cam_rot_in)
    if kind == 0:
        return
    i = int(wp.floor(a[0]))
    j = int(wp.floor(a[1]))
    k = int(wp.floor(a[2]))
    ie = int(wp.floor(e[0]))
    je = int(wp.floor(e[1]))
    ke = int(wp.floor(e[2]))
    dvec = e - a
    si = 1
    sj = 1
    sk = 1
    if dvec[0] < 0.0:
        si = -1
    if dvec[1] < 0.0:
        sj = -1
    if dvec[2] < 0.0:
        sk = -1
    tdx, tmx = _dda_axis(a[0], dvec[0], i, si)
    tdy, tmy = _dda_axis(a[1], dvec[1], j, sj)
    tdz, tmz = _dda_axis(a[2], dvec[2], k, sk)
    steps = wp.abs(ie - i) + wp.abs(je - j) + wp.abs(ke - k)
    entered = bool(False)
    for _s in range(steps):
        if i == ie and j == je and k == ke:
            break
        if _mark(flags_out, b, i, j, k, dims, MISS, store):
            entered = True
        elif entered:
            break  # the grid is convex: a ray that has left it does not come back
        if tmx < tmy and tmx < tmz:
            i += si
            tmx += tdx
        elif tmy < tmz:
            j += sj
            tmy += tdy
        else:
            k += sk
            tmz += tdz
    if kind == 2:
        if store == 0:
            _mark(flags_out, b, ie, je, ke, dims, HIT, 0)
        elif ie >= 0 and je >= 0 and ke >= 0 and ie < dims[0] and je < dims[1] and ke < dims[2]:
            hits_out[b * npix + pix] = ((b * dims[0] + ie) * dims[1] + je) * dims[2] + ke
    else:
        _mark(flags_out, b, ie, je, ke, dims, MISS, store)


@wp.kernel
def _cast_hits(hits_in: wp.array(dtype=wp.int32), flags_out: wp.array(dtype=wp.int32)):
    # The frame's hits (voxel indices from _cast_rays(store=1), -1: none), after its misses:
    # hit wins.
    e = hits_in[wp.tid()]
    if e >= 0:
        raw_store_byte(flags_out, e, HIT)


@wp.func
def _code(observed: wp.uint8, lo: float, l_occ: float) -> wp.uint8:
    # 0 free, 1 occupied, 2 unknown (never observed).
    s = wp.uint8(2)
    if observed != wp.uint8(0):
        s = wp.uint8(0)
        if lo > l_occ:
            s = wp.uint8(1)
    return s


@wp.func
def _phys(t: int, g: Grid, ringed: int, ring: wp.array(dtype=wp.vec3i)) -> int:
    # Where logical voxel t is stored (see indexing's ring buffers); t itself for maps
    # that never rolled.
    if ringed == 0:
        return t
    v = voxel_of(t, g)
    return ring_flat(v[0], v[1], v[2], v[3], g.dims, ring[v[0]])


@wp.func
def _apply_flag(t: int, p: int, l_hit: float, l_miss: float, l_min: float, l_max: float, l_occ: float,
                flags: wp.array(dtype=wp.int32), logodds: wp.array(dtype=float),
                observed: wp.array(dtype=wp.uint8)) -> wp.uint8:
    # Logical voxel t's ray flag (2 hit, 1 miss) applied once to its stored voxel p and
    # cleared; returns its state code (_code). ``observed`` holds the code of the last
    # update, 1 + (L > l_occ) once observed (OBS_FREE, OBS_OCC), so an unflagged voxel (most
    # of them) costs a byte read, not its log-odds too: 3 bytes a voxel instead of 7.
    f = raw_byte(flags, t)
    o = observed[p]
    if f != 0:
        lo = logodds[p]
        if f >= 2:
            lo += l_hit
        else:
            lo += l_miss
        lo = wp.clamp(lo, l_min, l_max)
        logodds[p] = lo
        o = OBS_FREE
        if lo > l_occ:
            o = OBS_OCC
        observed[p] = o
        raw_store_byte(flags, t, 0)
    s = wp.uint8(2)
    if o != wp.uint8(0):
        s = o - wp.uint8(1)
    return s


@wp.kernel
def _apply_flags(
    g: Grid,
    ringed: int,
    ring: wp.array(dtype=wp.vec3i),
    l_hit: float,
    l_miss: float,
    l_min: float,
    l_max: float,
    l_occ: float,
    # Data in/out:
    flags: wp.array(dtype=wp.int32),
    logodds: wp.array(dtype=float),
    observed: wp.array(dtype=wp.uint8),
):
    t = wp.tid()
    _apply_flag(t, _phys(t, g, ringed, ring), l_hit, l_miss, l_min, l_max, l_occ, flags, logodds, observed)


@wp.kernel
def _apply_flags_state(
    g: Grid,
    ringed: int,
    ring: wp.array(dtype=wp.vec3i),
    rows: int,
    l_hit: float,
    l_miss: float,
    l_min: float,
    l_max: float,
    l_occ: float,
    # Data in/out:
    flags: wp.array(dtype=wp.int32),
    logodds: wp.array(dtype=float),
    observed: wp.array(dtype=wp.uint8),
    # Out:
    state_out: wp.array(dtype=wp.uint8),
):
    # _apply_flags then _state in one pass over the voxels (one dense pass fewer a
    # local-map update: logodds and observed are read once). rows: a thread a logical z
    # row (indexing.by_rows), one ring lookup a row.
    tid = wp.tid()
    if rows != 0:
        v = row_of(tid, g)
        dims = g.dims
        off = ring[v[0]]
        pbase = ring_row(v[0], v[1], v[2], dims, off)
        for k in range(dims[2]):
            t = tid * dims[2] + k
            p = pbase + wrap_add(k, off[2], dims[2])
            state_out[t] = _apply_flag(t, p, l_hit, l_miss, l_min, l_max, l_occ, flags, logodds, observed)
    else:
        p = _phys(tid, g, ringed, ring)
        state_out[tid] = _apply_flag(tid, p, l_hit, l_miss, l_min, l_max, l_occ, flags, logodds, observed)


@functools.lru_cache(maxsize=None)
def _apply_flags_state_chunks(nz: int, qz: int):
    """_apply_flags_state a thread per qz consecutive voxels of a logical z row (a 1D
    launch of rows * ceil(nz / qz) threads, the divisor a constant): one row
    decomposition and ring lookup per qz voxels instead of per voxel."""
    nq = -(-nz // qz)

    def apply_flags_state_chunks(g: Grid, ring: wp.array(dtype=wp.vec3i), l_hit: float, l_miss: float,
                                 l_min: float, l_max: float, l_occ: float, flags: wp.array(dtype=wp.int32),
                                 logodds: wp.array(dtype=float), observed: wp.array(dtype=wp.uint8),
                                 state_out: wp.array(dtype=wp.uint8)):
        tid = wp.tid()
        row = tid // wp.static(nq)
        k0 = (tid - row * wp.static(nq)) * wp.static(qz)
        v = row_of(row, g)
        off = ring[v[0]]
        pbase = ring_row(v[0], v[1], v[2], g.dims, off)
        for j in range(wp.static(qz)):
            k = k0 + j
            if k < wp.static(nz):
                t = row * wp.static(nz) + k
                p = pbase + wrap_add(k, off[2], wp.static(nz))
                state_out[t] = _apply_flag(t, p, l_hit, l_miss, l_min, l_max, l_occ, flags, logodds, observed)

    apply_flags_state_chunks.__name__ = apply_flags_state_chunks.__qualname__ = f"occ_apply_flags_state_{nz}_{qz}"
    return wp.kernel(enable_backward=False, module="unique")(apply_flags_state_chunks)


def _zchunk(device) -> int:
    """Voxels of a z row a thread of the flag pass with state output: 4 on CUDA, 0 on the
    CPU (_apply_flags_state, a thread a row there: indexing.by_rows). 1024 local maps on an
    H200 (2026-12-21, the whole update): a thread a voxel 10.43 ms, 2 / 4 / 8 voxels 9.82
    / 9.48 / 9.74 ms. ``RAPID_FLAG_ZCHUNK`` overrides it for A/B timing."""
    env = os.environ.get("RAPID_FLAG_ZCHUNK", "")
    if env.isdigit():
        return int(env)
    return 4 if str(device).startswith("cuda") else 0


def _cast_store(device) -> int:
    """How the ray cast sets flags (_mark): 1, plain byte stores with the hits in a second
    launch, or 0, atomic ORs after a read; the same flags. ``RAPID_CAST_STORE`` (0 / 1)
    overrides the default for A/B timing."""
    env = os.environ.get("RAPID_CAST_STORE", "")
    if env in ("0", "1"):
        return int(env)
    return 1


@wp.kernel
def _state(
    g: Grid,
    ringed: int,
    ring: wp.array(dtype=wp.vec3i),
    l_occ: float,
    logodds: wp.array(dtype=float),
    observed: wp.array(dtype=wp.uint8),
    # Out:
    state_out: wp.array(dtype=wp.uint8),
):
    t = wp.tid()
    p = _phys(t, g, ringed, ring)
    state_out[t] = _code(observed[p], logodds[p], l_occ)


@wp.kernel
def _ring_reset(
    g: Grid,
    shift_in: wp.array(dtype=wp.vec3i),
    ring_in: wp.array(dtype=wp.vec3i),
    # Out:
    logodds: wp.array(dtype=float),
    observed: wp.array(dtype=wp.uint8),
):
    # Thread per logical z row (map, i, j) of every map: after a roll the voxels that
    # enter (the slabs the roll uncovers) become UNKNOWN; nothing else moves.
    v = row_of(wp.tid(), g)
    b = v[0]
    s = shift_in[b]
    if s[0] == 0 and s[1] == 0 and s[2] == 0:
        return
    dims = g.dims
    row = entering(v[1], s[0], dims[0]) or entering(v[2], s[1], dims[1])
    if not row and s[2] == 0:
        return
    off = ring_in[b]
    for k in range(dims[2]):
        if row or entering(k, s[2], dims[2]):
            p = ring_flat(b, v[1], v[2], k, dims, off)
            logodds[p] = 0.0
            observed[p] = wp.uint8(0)


class OccupancyMaps:
    """B log-odds occupancy grids of one shape, resident on a device.

    logodds (B*nx*ny*nz,) float32, observed (B*nx*ny*nz,) uint8 (0 never observed, 1
    free, 2 occupied as of the last update), origins (B, 3) m.
    Maps that roll (:meth:`roll`) are ring buffers: logical voxel (i, j, k) of map b is
    stored at its ring offset ``ring_offsets[b]`` from (i, j, k), modulo the shape (see
    :mod:`rapid_kernels.indexing`), so ``logodds`` and ``observed`` are in storage order;
    :meth:`state`, the flags and every other output are in logical order.
    """

    def __init__(self, shape, resolution: float, *, batch: int = 1, device: str = "cpu",
                 params: OccupancyParams | None = None, origins=None):
        self.shape = tuple(int(s) for s in shape)
        self.batch = int(batch)
        self.res = float(resolution)
        self.device = device
        self.params = params or OccupancyParams()
        from .esdf import check_grid_size

        check_grid_size(self.shape, self.batch, device=device, bytes_per_voxel=10)
        n = self.batch * int(np.prod(self.shape))
        self.size = n
        self.logodds = wp.zeros(n, dtype=float, device=device)
        self.observed = wp.zeros(n, dtype=wp.uint8, device=device)
        self.flags = wp.zeros((n + 3) // 4, dtype=wp.int32, device=device)  # a byte a voxel (see _mark)
        self.origins = wp.array(np.zeros((self.batch, 3)) if origins is None else
                                np.asarray(origins, np.float32).reshape(self.batch, 3), dtype=wp.vec3, device=device)
        self.dims = wp.vec3i(*self.shape)
        self.grid = make_grid(self.shape, self.batch)
        self.ring_offsets = np.zeros((self.batch, 3), np.int32)
        self.ring = wp.zeros(self.batch, dtype=wp.vec3i, device=device)
        self._shift = wp.zeros(self.batch, dtype=wp.vec3i, device=device)  # the last roll (no allocation a roll)
        self._ringed = 0  # 1 once any map has rolled
        self.rows = by_rows(device)
        self._hits = None  # (rays,) int32 hit voxels of the store cast (made on first use)
        self._pending = False  # a cast's flags wait for the flag pass (integrate's second half)

    def _ring_args(self):
        return [self.grid, self._ringed, self.ring]

    def roll(self, shifts):
        """Move each map's content by -shift voxels (new[i] = old[i + shift], as
        ``localmap.shift_maps``) by moving its ring offset; only the voxels that enter
        are written (UNKNOWN). shifts (B, 3) int. The origins are the caller's to move
        (by shift * resolution, before the next frame is cast)."""
        s = np.asarray(shifts, np.int64)
        if s.shape != (self.batch, 3):
            raise ValueError(f"roll: shifts {s.shape}, expected {(self.batch, 3)}")
        if not s.any():
            return
        self.ring_offsets = roll_offsets(self.ring_offsets, s, self.shape)
        self.ring.assign(self.ring_offsets)
        self._shift.assign(s.astype(np.int32))
        self._ringed = 1
        nx, ny, _ = self.shape
        wp.launch(_ring_reset, dim=self.batch * nx * ny,
                  inputs=[self.grid, self._shift, self.ring],
                  outputs=[self.logodds, self.observed], device=self.device)

    def set_origins(self, origins):
        self.origins.assign(wp.array(np.asarray(origins, np.float32).reshape(self.batch, 3), dtype=wp.vec3,
                                     device=self.device))

    def mark_free(self, centres, radius: float):
        """Flag the voxels within ``radius`` m along each axis (a cube of whole voxels; 3^3 at
        0.4 m and 0.2 m voxels) of each map's point
        ``centres`` (B, 3) world m as seen free; the next :meth:`integrate` applies them
        with the frame's rays. The space a drone occupies is free (it is flying there),
        but its camera never sees it: with UNKNOWN space occupied (a pessimistic map),
        a drone would otherwise start inside an obstacle."""
        half = max(0, int(float(radius) / self.res - 0.5))  # whole voxels whose centre lies within radius
        c = wp.array(np.asarray(centres, np.float32).reshape(self.batch, 3), dtype=wp.vec3, device=self.device)
        n = 2 * half + 1
        wp.launch(_mark_free_box, dim=(self.batch, n, n, n),
                  inputs=[self.origins, self.res, self.dims, c, half], outputs=[self.flags], device=self.device)

    def integrate(self, depth, cam_pos, cam_quat, intr: Intrinsics, *, state_out=None):
        """One depth image per map: depth (B, H, W) m (z-depth), cam_pos (B, 3) m, cam_quat
        (B, 4) xyzw of the optical frame in the world. Arrays may be numpy or Warp.
        ``state_out`` (B*nx*ny*nz,) uint8, where given, receives ``state()`` of the updated
        maps from the same pass."""
        if state_out is not None and (state_out.size != self.size or state_out.dtype != wp.uint8):
            raise ValueError(f"integrate: state_out must be {self.size} uint8 codes")  # before any flag is cast
        self.cast(depth, cam_pos, cam_quat, intr)
        self._pending = False  # (the flag pass below applies and clears every flag)
        p = self.params
        dev = self.device
        qz = _zchunk(dev)
        if state_out is not None and qz > 0:
            k = _apply_flags_state_chunks(self.shape[2], qz)
            wp.launch(k, dim=(self.size // self.shape[2]) * -(-self.shape[2] // qz),
                      inputs=[self.grid, self.ring, p.l_hit, p.l_miss, p.l_min, p.l_max, p.l_occ],
                      outputs=[self.flags, self.logodds, self.observed, state_out], device=dev)
            return
        if state_out is not None:
            rows = int(self._ringed and self.rows)  # a ring lookup a row on the CPU once maps roll
            wp.launch(_apply_flags_state, dim=self.size // self.shape[2] if rows else self.size,
                      inputs=self._ring_args() + [rows, p.l_hit, p.l_miss, p.l_min, p.l_max, p.l_occ],
                      outputs=[self.flags, self.logodds, self.observed, state_out], device=dev)
            return
        wp.launch(_apply_flags, dim=self.size, inputs=self._ring_args() + [p.l_hit, p.l_miss, p.l_min, p.l_max, p.l_occ],
                  outputs=[self.flags, self.logodds, self.observed], device=dev)

    def cast(self, depth, cam_pos, cam_quat, intr: Intrinsics):
        """The first half of :meth:`integrate`: mark the frame's hit / miss flags (in
        ``flags``, logical order, against the current origins) without applying them;
        the second half of :meth:`integrate` applies and clears them. Arguments as
        :meth:`integrate`."""
        p = self.params
        dev = self.device
        npix = intr.width * intr.height
        if isinstance(depth, np.ndarray):
            if depth.shape != (self.batch, intr.height, intr.width):
                raise ValueError(f"integrate: depth {depth.shape}, expected {(self.batch, intr.height, intr.width)}")
            depth = wp.array(np.ascontiguousarray(depth, np.float32).reshape(-1), dtype=float, device=dev)
        if isinstance(cam_pos, np.ndarray):
            cam_pos = wp.array(np.asarray(cam_pos, np.float32).reshape(self.batch, 3), dtype=wp.vec3, device=dev)
        if isinstance(cam_quat, np.ndarray):
            cam_quat = wp.array(np.asarray(cam_quat, np.float32).reshape(self.batch, 4), dtype=wp.quat, device=dev)
        if depth.size != self.batch * npix or cam_pos.shape[0] != self.batch or cam_quat.shape[0] != self.batch:
            raise ValueError(f"integrate: need {self.batch} frames of {intr.width}x{intr.height} and {self.batch} "
                             f"poses, got {depth.size} depth values, {cam_pos.shape[0]} / {cam_quat.shape[0]} poses")
        # Plain stores of misses would overwrite the hits of an earlier cast whose flags
        # are not applied yet (cast twice before the flag pass): that cast takes the atomics.
        store = int(_cast_store(dev) and not self._pending)
        nray = self.batch * npix
        if store and (self._hits is None or self._hits.size < nray):
            self._hits = wp.empty(nray, dtype=wp.int32, device=dev)
        hits = self._hits if store else self.flags  # (unused without store)
        wp.launch(_cast_rays, dim=(self.batch, npix),
                  inputs=[self.origins, self.res, self.dims, intr.fx, intr.fy, intr.cx, intr.cy, intr.width, npix,
                          p.min_range, p.max_range, store, depth.reshape((depth.size,)), cam_pos, cam_quat],
                  outputs=[self.flags, hits], device=dev)
        if store:
            wp.launch(_cast_hits, dim=nray, inputs=[hits], outputs=[self.flags], device=dev)
        self._pending = True

    def state(self, out=None):
        """uint8 codes (B*nx*ny*nz,): 0 free, 1 occupied, 2 unknown (never observed)."""
        out = wp.empty(self.size, dtype=wp.uint8, device=self.device) if out is None else out
        wp.launch(_state, dim=self.size, inputs=self._ring_args() + [self.params.l_occ, self.logodds, self.observed],
                  outputs=[out],
                  device=self.device)
        return out
