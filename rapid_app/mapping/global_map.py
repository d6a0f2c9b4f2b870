"""Privileged global map (spec 4.2.1 step 15-16, 7.3.2): exact occupancy of the scene's
primitives at voxel centres, its ESDF, and moving obstacles re-stamped every tick.

Algorithm 10 as built: each tick the occupancy state is the static state with the moving
obstacles stamped at their positions p(t); the incremental ESDF compares it with the
previous tick's state (old obstacle voxels cleared, new ones marked) and recomputes only
the affected window. Distances are truncated at ``truncation`` metres (beyond that the
planner's cost is flat).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from rapid_kernels.geometry import PrimitiveSet
from rapid_kernels.localmap import IncrementalEsdf
from rapid_kernels.types import BOX, SPHERE, GridSpec

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _or_into(static_in: wp.array(dtype=wp.uint8), dyn_in: wp.array3d(dtype=wp.uint8),
             state_out: wp.array(dtype=wp.uint8), ny: int, nz: int):
    i, j, k = wp.tid()
    t = (i * ny + j) * nz + k
    s = static_in[t]
    if dyn_in[i, j, k] != wp.uint8(0):
        s = wp.uint8(1)
    state_out[t] = s


class GlobalMap:
    """Global ESDF of a scene on one device. grid covers the map at ``resolution`` m;
    ``margin`` m grows the shapes before voxelising (see __init__)."""

    def __init__(self, scene, resolution: float = 0.2, *, truncation: float = 4.0, device: str = "cpu",
                 height: float | None = None, margin: float = 0.0):
        self.scene = scene
        self.device = device
        lo, hi = scene.bounds()
        if height is not None:  # a taller grid than the map (free above it), e.g. for benchmarks
            hi = np.array([hi[0], hi[1], float(height)])
        self.grid = GridSpec.covering(lo, hi, resolution)
        # margin > 0 marks voxels whose centre is within margin of a shape: with half the
        # voxel diagonal no shape thinner than a voxel (poles, signs) falls between centres.
        self.margin = float(margin)
        self.static = scene.primitives(device).occupancy(self.grid, margin=self.margin).reshape(
            (self.grid.num_voxels,))
        self.state = wp.clone(self.static)
        self.esdf = IncrementalEsdf(self.grid.shape, resolution, truncation, device=device)
        self.esdf.update(self.state)
        self._dyn_buf = wp.zeros(self.grid.shape, dtype=wp.uint8, device=device)

    def update_dynamic(self, dyn, t: float) -> int:
        """Stamp the moving obstacles ``dyn`` (DynamicObstacles) at time t (s) and update the
        ESDF; returns the number of ESDF voxels rewritten."""
        if dyn.count:
            pos = dyn.positions(t)
            kind = np.where(dyn.shape == 0, SPHERE, BOX)
            params = np.zeros((dyn.count, 4))
            params[:, :3] = dyn.size
            shapes = PrimitiveSet(kind, pos, np.tile([0, 0, 0, 1.0], (dyn.count, 1)), params, device=self.device)
            dyn_occ = shapes.occupancy(self.grid, out=self._dyn_buf, margin=self.margin)  # as the static shapes
        else:
            self._dyn_buf.zero_()
            dyn_occ = self._dyn_buf
        nx, ny, nz = self.grid.shape
        wp.launch(_or_into, dim=self.grid.shape, inputs=[self.static, dyn_occ, self.state, ny, nz], device=self.device)
        return self.esdf.update(self.state)

    def distance_field(self) -> np.ndarray:
        return self.esdf.esdf.numpy().reshape(self.grid.shape)
