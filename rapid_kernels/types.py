"""Shared structs for the kernels: grid geometry and primitive shape codes.

Frames and units: world frame ENU (z up), metres. Grids are indexed ``[ix, iy, iz]``
(C order, iz fastest) and voxel ``(i, j, k)`` has its centre at
``origin + (index + 0.5) * resolution``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Primitive kinds. Every shape is given in its local frame, centred at the origin; the
# local z axis is the axis of cylinders and cones.
#   BOX      params = (hx, hy, hz, 0)      half extents
#   CYLINDER params = (r, hh, 0, 0)        radius, half height along local z
#   SPHERE   params = (r, 0, 0, 0)
#   CONE     params = (r0, r1, hh, 0)      capped cone / frustum: radius r0 at z = -hh,
#                                          r1 at z = +hh (either may be 0)
BOX = 0
CYLINDER = 1
SPHERE = 2
CONE = 3
KIND_NAMES = {BOX: "box", CYLINDER: "cylinder", SPHERE: "sphere", CONE: "cone"}


@dataclass(frozen=True)
class GridSpec:
    """A regular voxel grid.

    origin: world position (m) of the grid's lower corner, shape (3,).
    resolution: voxel edge (m).
    shape: voxel counts (nx, ny, nz); arrays are indexed [ix, iy, iz].
    """

    origin: tuple[float, float, float]
    resolution: float
    shape: tuple[int, int, int]

    def __post_init__(self):
        if not self.resolution > 0:
            raise ValueError(f"GridSpec.resolution must be > 0, got {self.resolution}")
        if len(self.shape) != 3 or min(self.shape) < 1:
            raise ValueError(f"GridSpec.shape must be three positive ints, got {self.shape}")

    @staticmethod
    def covering(lo, hi, resolution: float) -> "GridSpec":
        """The grid with its corner at ``lo`` whose voxels cover the box [lo, hi] (m)."""
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        shape = np.maximum(1, np.ceil((hi - lo) / resolution - 1e-9).astype(int))
        return GridSpec(tuple(float(v) for v in lo), float(resolution), tuple(int(v) for v in shape))

    @property
    def num_voxels(self) -> int:
        return int(np.prod(self.shape))

    def centres(self) -> np.ndarray:
        """World coordinates of all voxel centres, shape (nx, ny, nz, 3), float64."""
        axes = [self.origin[d] + (np.arange(self.shape[d]) + 0.5) * self.resolution for d in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def index_of(self, points) -> np.ndarray:
        """Integer voxel index of world points (..., 3); may lie outside the grid."""
        p = np.asarray(points, dtype=np.float64)
        return np.floor((p - np.asarray(self.origin)) / self.resolution).astype(np.int64)
