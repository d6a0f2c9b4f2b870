"""Rolling local maps (spec 5.4.1, Algorithm 6): shift by whole voxels, BEV projection,
and the incremental (windowed exact) ESDF update.

Each of B drones owns a grid (default 100 x 100 x 30 at 0.2 m = 20 x 20 x 6 m) whose
world origin moves in whole voxels. :func:`shift_maps` moves the content of every map by
its own integer offset in one launch; voxels shifted in from outside are UNKNOWN
(log-odds 0, never observed).

Incremental ESDF. With truncation T, the value at x depends only on occupancy within T
of x. If the occupancy state changed only inside a box S, values can change only within
S grown by T + 1 voxel (the write box), and those are fixed by the occupancy within the
write box grown by T (the read box). The update therefore recomputes the exact
transform on the read box alone and writes back the write box; nothing outside it is
touched, and the result equals a full recompute.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .esdf import ExactEsdf, _is_occ
from .indexing import Grid, by_rows, make_grid, row_of, voxel_of  # noqa: F401  (by_rows: re-exported)

wp.set_module_options({"enable_backward": False})


@wp.func
def _shift_voxel(b: int, i: int, j: int, k: int, dims: wp.vec3i, shift_in: wp.array(dtype=wp.vec3i),
                 lo_in: wp.array(dtype=float), obs_in: wp.array(dtype=wp.uint8), lo_out: wp.array(dtype=float),
                 obs_out: wp.array(dtype=wp.uint8)):
    s = shift_in[b]
    si = i + s[0]
    sj = j + s[1]
    sk = k + s[2]
    dst = ((b * dims[0] + i) * dims[1] + j) * dims[2] + k
    if si >= 0 and sj >= 0 and sk >= 0 and si < dims[0] and sj < dims[1] and sk < dims[2]:
        src = ((b * dims[0] + si) * dims[1] + sj) * dims[2] + sk
        lo_out[dst] = lo_in[src]
        obs_out[dst] = obs_in[src]
    else:
        lo_out[dst] = 0.0
        obs_out[dst] = wp.uint8(0)


@wp.kernel
def _shift_kernel(
    g: Grid,
    rows: int,
    shift_in: wp.array(dtype=wp.vec3i),
    # Data in:
    lo_in: wp.array(dtype=float),
    obs_in: wp.array(dtype=wp.uint8),
    # Out:
    lo_out: wp.array(dtype=float),
    obs_out: wp.array(dtype=wp.uint8),
):
    # Thread per voxel (CUDA) or per z row (rows = 1: the CPU), see by_rows.
    tid = wp.tid()
    dims = g.dims
    if rows != 0:
        v = row_of(tid, g)
        for k in range(dims[2]):
            _shift_voxel(v[0], v[1], v[2], k, dims, shift_in, lo_in, obs_in, lo_out, obs_out)
    else:
        v4 = voxel_of(tid, g)
        _shift_voxel(v4[0], v4[1], v4[2], v4[3], dims, shift_in, lo_in, obs_in, lo_out, obs_out)


@wp.kernel
def _bev_kernel(
    dims: wp.vec3i,
    esdf_in: wp.array(dtype=float),
    # Out:
    bev_out: wp.array(dtype=float),
):
    # A thread a z row (map, i, j): a 1D launch (Warp unravels multi-dimensional thread
    # indices with 64-bit divisions).
    row = wp.tid()
    base = row * dims[2]
    m = esdf_in[base]
    for k in range(1, dims[2]):
        m = wp.min(m, esdf_in[base + k])
    bev_out[row] = m


@wp.func
def grow_box(box_out: wp.array2d(dtype=wp.int32), b: int, i: int, j: int, kmin: int, kmax: int):
    """Grow map b's change box [min i, min j, min k, max i, max j, max k] by the changed
    z range [kmin, kmax] of row (i, j) (atomics: one set a changed row)."""
    wp.atomic_min(box_out, b, 0, i)
    wp.atomic_min(box_out, b, 1, j)
    wp.atomic_min(box_out, b, 2, kmin)
    wp.atomic_max(box_out, b, 3, i)
    wp.atomic_max(box_out, b, 4, j)
    wp.atomic_max(box_out, b, 5, kmax)


@wp.kernel
def _diff_box(
    dims: wp.vec3i,
    # Data in:
    new_in: wp.array(dtype=wp.uint8),
    old_in: wp.array(dtype=wp.uint8),
    unknown_occupied: int,
    # Out: per map [min i, min j, min k, max i, max j, max k] (atomic)
    box_out: wp.array2d(dtype=wp.int32),
):
    # Thread per (map, i, j) z row (launch (B, nx, ny)): the row's changed k range, then
    # one set of atomics per changed row, not per changed voxel (6 atomics per voxel on
    # the same 6 addresses of a map serialised; a row loop also spares the per-voxel index
    # decomposition).
    b, i, j = wp.tid()
    base = ((b * dims[0] + i) * dims[1] + j) * dims[2]
    kmin = int(1 << 30)
    kmax = int(-1)
    for k in range(dims[2]):
        oa = _is_occ(int(new_in[base + k]), unknown_occupied)
        oc = _is_occ(int(old_in[base + k]), unknown_occupied)
        if oa != oc:
            kmin = wp.min(kmin, k)
            kmax = k
    if kmax >= 0:
        grow_box(box_out, b, i, j, kmin, kmax)


@wp.kernel
def _gather_windows(
    dims: wp.vec3i,
    sub: wp.vec3i,
    maps_in: wp.array(dtype=wp.int32),
    read_lo_in: wp.array(dtype=wp.vec3i),
    state_in: wp.array(dtype=wp.uint8),
    # Out: (n, sx, sy, sz) windows, one per changed map
    sub_out: wp.array(dtype=wp.uint8),
):
    w, i, j, k = wp.tid()
    b = maps_in[w]
    lo = read_lo_in[w]
    sub_out[((w * sub[0] + i) * sub[1] + j) * sub[2] + k] = \
        state_in[((b * dims[0] + lo[0] + i) * dims[1] + lo[1] + j) * dims[2] + lo[2] + k]


@wp.kernel
def _scatter_windows(
    dims: wp.vec3i,
    sub: wp.vec3i,
    maps_in: wp.array(dtype=wp.int32),
    read_lo_in: wp.array(dtype=wp.vec3i),
    write_lo_in: wp.array(dtype=wp.vec3i),
    write_hi_in: wp.array(dtype=wp.vec3i),
    sub_esdf_in: wp.array(dtype=float),
    # Out:
    esdf_out: wp.array(dtype=float),
):
    # Window voxel (i, j, k) of changed map w goes back only if it lies in that map's
    # write box (the part the read window determines exactly).
    w, i, j, k = wp.tid()
    b = maps_in[w]
    lo = read_lo_in[w]
    gi = lo[0] + i
    gj = lo[1] + j
    gk = lo[2] + k
    wl = write_lo_in[w]
    wh = write_hi_in[w]
    if gi < wl[0] or gj < wl[1] or gk < wl[2] or gi >= wh[0] or gj >= wh[1] or gk >= wh[2]:
        return
    esdf_out[((b * dims[0] + gi) * dims[1] + gj) * dims[2] + gk] = sub_esdf_in[((w * sub[0] + i) * sub[1] + j) * sub[2] + k]


def shift_maps(logodds, observed, shifts, shape, batch, *, device="cpu", out=None, rows: int | None = None):
    """Move each map's content by -shift voxels (new[i] = old[i + shift]).

    shifts (B, 3) int: the origin moves by +shift * res. Returns (logodds, observed) in
    new (or ``out``) buffers; shifted-in voxels are UNKNOWN. rows: thread per z row (1) or
    per voxel (0); default ``by_rows(device)``, the same result either way.
    """
    n = batch * int(np.prod(shape))
    if logodds.size != n or observed.size != n:
        raise ValueError(f"shift_maps: arrays hold {logodds.size} / {observed.size} voxels, expected {n}")
    sh = wp.array(np.asarray(shifts, np.int32).reshape(batch, 3), dtype=wp.vec3i, device=device)
    if out is None:
        out = (wp.empty_like(logodds), wp.empty_like(observed))
    rows = by_rows(device) if rows is None else int(rows)
    nx, ny, nz = (int(v) for v in shape)
    wp.launch(_shift_kernel, dim=batch * nx * ny * (1 if rows else nz),
              inputs=[make_grid(shape, batch), rows, sh, logodds, observed], outputs=list(out), device=device)
    return out


def bev_min(esdf, shape, batch, *, device="cpu", out=None):
    """BEV of eq. 25: min over z of each map's ESDF, (B, nx, ny) float32."""
    nx, ny, _ = shape
    if esdf.size != batch * int(np.prod(shape)):
        raise ValueError(f"bev_min: ESDF holds {esdf.size} voxels, expected {batch * int(np.prod(shape))}")
    out = wp.empty(batch * nx * ny, dtype=float, device=device) if out is None else out
    flat = esdf.reshape((esdf.size,)) if esdf.ndim != 1 else esdf
    wp.launch(_bev_kernel, dim=batch * nx * ny, inputs=[wp.vec3i(*shape), flat], outputs=[out], device=device)
    return out.reshape((batch, nx, ny))


class IncrementalEsdf:
    """Truncated ESDF of B maps kept up to date from occupancy state changes.

    update(state) compares ``state`` (uint8 codes, B*nx*ny*nz) with the state of the
    previous update, and recomputes only each map's affected window (see module doc).
    ``esdf`` holds the current (B*nx*ny*nz,) float32 field in metres, in [-T, T].
    """

    def __init__(self, shape, resolution: float, truncation: float, *, batch: int = 1, device: str = "cpu",
                 unknown_occupied: bool = False):
        self.shape = tuple(int(s) for s in shape)
        self.batch = int(batch)
        self.res = float(resolution)
        self.trunc = float(truncation)
        self.device = device
        self.unknown_occupied = bool(unknown_occupied)
        n = self.batch * int(np.prod(self.shape))
        self.full = ExactEsdf(self.shape, self.res, batch=self.batch, device=device)
        self.esdf = wp.empty(n, dtype=float, device=device)
        self.prev = wp.zeros(n, dtype=wp.uint8, device=device)
        self.box = wp.zeros((self.batch, 6), dtype=wp.int32, device=device)
        self.r = int(math.ceil(self.trunc / self.res))  # truncation in voxels
        self._sub: dict = {}
        self.initialised = False
        self.last_window_voxels = 0

    def reset(self, state):
        """Full exact recompute from ``state``."""
        self.full.compute(state, unknown_occupied=self.unknown_occupied, truncation=self.trunc, far=self.trunc,
                          out=self.esdf)
        wp.copy(self.prev, state)
        self.initialised = True
        self.last_window_voxels = self.esdf.size

    def _engine(self, n: int, sub: tuple):
        """Batched exact transform for n windows of shape sub (cached; n rounded up to a
        power of two and sub to multiples of 8 so that few engines are ever built)."""
        key = (n, sub)
        if key not in self._sub:
            total = n * int(np.prod(sub))
            # passes="loop": run-time shapes, one module for every window size (the
            # compile-time passes would JIT a module per window shape mid-flight)
            self._sub[key] = (ExactEsdf(sub, self.res, batch=n, device=self.device, first_axis="window",
                                        passes="loop"),
                              wp.zeros(total, dtype=wp.uint8, device=self.device),
                              wp.empty(total, dtype=float, device=self.device))
        return self._sub[key]

    def update(self, state, *, full=None):
        """Bring ``esdf`` up to date with ``state``; returns the number of voxels rewritten.

        All changed maps are handled together: one gather, one batched exact transform of
        equally sized windows (each placed to contain its map's read window; a larger
        window is still exact), one scatter of each map's write box.
        full: optional (B,) bool, maps to recompute whole (e.g. after a roll moved every voxel).
        """
        if state.size != self.esdf.size:
            raise ValueError(f"IncrementalEsdf: state holds {state.size} voxels, expected {self.esdf.size}")
        if not self.initialised:
            self.reset(state)
            return self.last_window_voxels
        dims = wp.vec3i(*self.shape)
        big = 1 << 30
        self.box.assign(np.tile(np.array([big, big, big, -1, -1, -1], np.int32), (self.batch, 1)))
        wp.launch(_diff_box, dim=(self.batch,) + self.shape[:2], inputs=[dims, state, self.prev, int(self.unknown_occupied)],
                  outputs=[self.box], device=self.device)
        boxes = self.box.numpy().copy()
        shape = np.array(self.shape)
        if full is not None:
            f = np.asarray(full, bool).reshape(self.batch)
            boxes[f, :3] = 0
            boxes[f, 3:] = shape - 1
        changed = np.nonzero(boxes[:, 3] >= 0)[0]
        touched = 0
        if changed.size:
            lo, hi = boxes[changed, :3], boxes[changed, 3:] + 1
            w_lo = np.maximum(lo - self.r - 1, 0)
            w_hi = np.minimum(hi + self.r + 1, shape)
            r_lo = np.maximum(w_lo - self.r - 1, 0)
            r_hi = np.minimum(w_hi + self.r + 1, shape)
            need = (r_hi - r_lo).max(axis=0)
            sub = np.minimum(((need + 7) // 8) * 8, shape)
            r_lo = np.minimum(r_lo, shape - sub)  # same-size windows, each holding its read box
            n = 1 << int(np.ceil(np.log2(changed.size)))
            eng, occ_sub, esdf_sub = self._engine(n, tuple(int(v) for v in sub))
            pad = n - changed.size  # padding windows repeat the last map; nothing is written for them
            maps = np.concatenate([changed, np.repeat(changed[-1:], pad)]).astype(np.int32)
            r_lo_p = np.concatenate([r_lo, np.repeat(r_lo[-1:], pad, axis=0)]).astype(np.int32)
            w_lo_p = np.concatenate([w_lo, np.zeros((pad, 3), np.int64)]).astype(np.int32)
            w_hi_p = np.concatenate([w_hi, np.zeros((pad, 3), np.int64)]).astype(np.int32)
            dev = self.device
            maps_w = wp.array(maps, dtype=wp.int32, device=dev)
            r_lo_w = wp.array(r_lo_p, dtype=wp.vec3i, device=dev)
            subv = wp.vec3i(*(int(v) for v in sub))
            wp.launch(_gather_windows, dim=(n,) + tuple(int(v) for v in sub),
                      inputs=[dims, subv, maps_w, r_lo_w, state], outputs=[occ_sub], device=dev)
            eng.compute(occ_sub, unknown_occupied=self.unknown_occupied, truncation=self.trunc, far=self.trunc,
                        out=esdf_sub)
            wp.launch(_scatter_windows, dim=(n,) + tuple(int(v) for v in sub),
                      inputs=[dims, subv, maps_w, r_lo_w, wp.array(w_lo_p, dtype=wp.vec3i, device=dev),
                              wp.array(w_hi_p, dtype=wp.vec3i, device=dev), esdf_sub],
                      outputs=[self.esdf], device=dev)
            touched = int(np.prod(w_hi - w_lo, axis=1).sum())
        wp.copy(self.prev, state)
        self.last_window_voxels = touched
        return touched
