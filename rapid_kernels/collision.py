"""Collision terminal test (spec section 4 terminal conditions): true distance < 0.3 m.

Every physics step, for every drone: the privileged ESDF (metres, positive in free space;
moving obstacles included when the map stamps them) is read trilinearly at the drone's
position (Newton ``body_q``, world ENU). The first step where it is below ``threshold``
is recorded per drone in ``hit_step`` (-1: none yet); ``min_dist`` keeps the smallest
clearance seen. Several drones may share one map (``map_index`` (N,) int32 into B maps).

``step`` is a device counter (int32 [1]) of completed physics steps, advanced by
:func:`advance` after this test, so the value recorded is the 0-based index of the
physics step whose end state is in collision (time (step + 1) dt after the reset).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .query import trilinear

wp.set_module_options({"enable_backward": False})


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
    dist_out[i] = d
    min_dist[i] = wp.min(min_dist[i], d)
    if d < threshold and hit_step[i] < 0:
        hit_step[i] = step[0]


@wp.kernel
def _add_one(counter: wp.array(dtype=wp.int32)):
    counter[0] = counter[0] + 1


def advance(counter, device) -> None:
    """counter[0] += 1 on the device (graph-capturable)."""
    wp.launch(_add_one, dim=1, inputs=[counter], device=device)


class CollisionMonitor:
    """Clearance of N drones against B ESDF maps of one grid shape.

    esdf: wp.array float32 of B * nx * ny * nz values ([b, ix, iy, iz] order); origins
    (B, 3) m (voxel centre formula ``origin + (index + 0.5) * res``); outside: the distance
    read outside a map (default: free). Outputs (N,): ``dist`` m, ``min_dist`` m,
    ``hit_step`` int32.
    """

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
        mi = np.zeros(self.n, np.int32) if map_index is None else np.asarray(map_index, np.int32).reshape(self.n)
        if mi.min() < 0 or mi.max() >= o.shape[0]:
            raise ValueError(f"CollisionMonitor: map_index outside [0, {o.shape[0]})")
        self.map_index = wp.array(mi, dtype=wp.int32, device=device)
        self.threshold = float(threshold)
        self.outside = float(outside)
        self.dist = wp.zeros(self.n, dtype=float, device=device)
        self.min_dist = wp.zeros(self.n, dtype=float, device=device)
        self.hit_step = wp.zeros(self.n, dtype=wp.int32, device=device)
        self.reset()

    def reset(self):
        self.min_dist.fill_(self.outside)
        self.hit_step.fill_(-1)

    def update(self, body_q, step_counter):
        wp.launch(_clearance_kernel, dim=self.n,
                  inputs=[self.esdf, self.origins, self.res, self.dims, self.outside, self.threshold, self.map_index,
                          step_counter, body_q, self.min_dist, self.hit_step],
                  outputs=[self.dist], device=self.device)
