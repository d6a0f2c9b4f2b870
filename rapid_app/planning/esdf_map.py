"""The planner's view of one ESDF: trilinear distance and gradient in numpy (float64), a
conservative voxel-cell safety mask for the search, and connectivity of the safe space.

Grid convention (rapid_kernels.types.GridSpec): values at voxel centres
``origin + (index + 0.5) * res``, indexed [ix, iy, iz]; world frame ENU, metres. Between
centres the field is trilinear (the same interpolant as rapid_kernels.query and the
feasibility gate); points outside the lattice of centres read ``outside`` (-1 m: leaving
the map is never allowed).

A *lattice cell* is the cube between 8 neighbouring voxel centres. A cell is *safe* at
threshold d when all 8 corners are >= d; then the trilinear field is >= d everywhere in
it (it is a convex combination of the corners). The search tests points by their cell,
one gather per point, and never accepts a point whose interpolated distance is < d.
"""

from __future__ import annotations

import numpy as np

from rapid_kernels.feasibility import EsdfGrids, trilinear_reference
from rapid_kernels.types import GridSpec


SAFE_DISTANCE_CAP = 4  # cells: 3 erosions; jungle's safe cells have a median distance of 2


def chessboard_distance_capped(safe: np.ndarray, cap: int) -> np.ndarray:
    """uint8 array of safe's shape: min(cap, chessboard distance in cells to the nearest
    False cell of ``safe`` or to the outside of the array), 0 on False cells. By cap - 1
    erosions with the 3x3x3 cube (a cell is at distance >= k + 1 when its cube of side
    2k + 1 is all True): separable, three shifted minima an axis, ~30 ms a pass on jungle's
    18 M cells; scipy's exact chamfer transform took 1.3 s there."""
    cur = np.ascontiguousarray(safe, np.uint8)
    acc = cur.copy()
    for _ in range(int(cap) - 1):
        for ax in range(cur.ndim):
            nxt = np.zeros_like(cur)
            a = np.moveaxis(cur, ax, 0)
            b = np.moveaxis(nxt, ax, 0)
            if a.shape[0] > 2:
                np.minimum(a[:-2], a[1:-1], out=b[1:-1])
                np.minimum(b[1:-1], a[2:], out=b[1:-1])
            cur = nxt  # the first and last layers stay 0: the outside is not safe
        if not cur.any():
            break
        acc += cur
    return acc


class EsdfMap:
    """values (nx, ny, nz) m; grid: GridSpec of the values."""

    def __init__(self, values, grid: GridSpec, *, outside: float = -1.0):
        v = np.asarray(values, dtype=np.float64)
        if v.shape != tuple(grid.shape):
            raise ValueError(f"EsdfMap: values {v.shape} do not match grid {grid.shape}")
        if min(grid.shape) < 2:
            raise ValueError(f"EsdfMap: every axis needs >= 2 voxels, got {grid.shape}")
        self.values = v
        self.grid = grid
        self.res = float(grid.resolution)
        self.origin = np.asarray(grid.origin, dtype=np.float64)
        self.outside = float(outside)
        self._safe = {}
        self._labels = {}

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_global_map(cls, gm) -> "EsdfMap":
        """From rapid_app.mapping.global_map.GlobalMap (its current, truncated ESDF)."""
        return cls(gm.distance_field(), gm.grid)

    @classmethod
    def from_scene(cls, scene, resolution: float = 0.2, *, lo=None, hi=None, device: str = "cpu") -> "EsdfMap":
        """Exact ESDF (rapid_kernels.esdf.ExactEsdf) of the scene's primitives on the box
        [lo, hi] (default: the whole map). A window keeps tests and CPU workers small;
        obstacles outside the window are not seen, so keep it a few metres larger than
        the region the plan may use."""
        from rapid_kernels.esdf import ExactEsdf

        blo, bhi = scene.bounds()
        lo = blo if lo is None else np.maximum(np.asarray(lo, float), blo)
        hi = bhi if hi is None else np.minimum(np.asarray(hi, float), bhi)
        grid = GridSpec.covering(lo, hi, resolution)
        occ = scene.primitives(device).occupancy(grid)
        esdf = ExactEsdf(grid.shape, resolution, device=device).compute(occ.reshape((grid.num_voxels,)))
        return cls(esdf.numpy().reshape(grid.shape).copy(), grid)

    def spline_cost(self):
        """The refinement's cost kernel on this map (rapid_kernels.spline_cost, host; built
        once: it holds a float64 copy of the values)."""
        if getattr(self, "_spline_cost", None) is None:
            from rapid_kernels.spline_cost import SplineCost

            self._spline_cost = SplineCost(self.values, self.origin, self.res, self.outside)
        return self._spline_cost

    def gate_grids(self, device: str | None = None) -> EsdfGrids:
        """This map for rapid_kernels.feasibility.FeasibilityGate: float32 numpy values
        (device None), or a (1, nx, ny, nz) float32 Warp array on ``device`` made once and cached (the
        gate uploaded a float32 copy of the whole map on every check, ~10 ms a refinement)."""
        if device is None:
            return EsdfGrids(self.values.astype(np.float32)[None], self.origin[None], self.res, self.outside)
        cache = self.__dict__.setdefault("_gate_w", {})
        if device not in cache:
            import warp as wp

            vals = wp.array(np.ascontiguousarray(self.values, np.float32)[None], dtype=wp.float32, device=device)
            cache[device] = EsdfGrids(vals, self.origin[None], self.res, self.outside)
        return cache[device]

    # ---- queries --------------------------------------------------------------------------
    def distance(self, points) -> np.ndarray:
        return trilinear_reference(self.values, self.origin, self.res, points, self.outside)[0]

    def distance_gradient(self, points):
        """(d (M,), grad (M, 3)) of the trilinear field; zero gradient outside."""
        return trilinear_reference(self.values, self.origin, self.res, points, self.outside)

    def cell_of(self, points):
        """(cell index (M, 3) int, inside (M,) bool) of the lattice cell holding each point."""
        u = (np.asarray(points, np.float64).reshape(-1, 3) - self.origin) / self.res - 0.5
        n = np.array(self.grid.shape)
        inside = ((u >= 0.0) & (u <= n - 1.0)).all(axis=1)
        idx = np.clip(np.floor(u).astype(np.int64), 0, n - 2)
        return idx, inside

    def safe_cells(self, threshold: float) -> np.ndarray:
        """(nx-1, ny-1, nz-1) bool: all 8 corners >= threshold (cached per threshold)."""
        key = round(float(threshold), 9)
        if key not in self._safe:
            ok = self.values >= threshold
            c = ok[:-1, :-1, :-1] & ok[1:, :-1, :-1] & ok[:-1, 1:, :-1] & ok[1:, 1:, :-1]
            c &= ok[:-1, :-1, 1:] & ok[1:, :-1, 1:] & ok[:-1, 1:, 1:] & ok[1:, 1:, 1:]
            self._safe[key] = c
        return self._safe[key]

    def safe_distance(self, threshold: float) -> np.ndarray:
        """(nx-1, ny-1, nz-1) uint8: min(SAFE_DISTANCE_CAP, chessboard distance in cells from
        each lattice cell to the nearest cell that is not safe_cells(threshold) or lies
        outside the grid); 0 exactly where the cell is not safe (cached per threshold).

        The kinodynamic search tests the cell of each sample of a motion; a sample in a
        cell of value D >= 2 proves every point within (D - 1) res of it (any norm: the
        chessboard bound is the weakest) lies in a safe cell inside the map, so it skips
        the samples that close (rapid_kernels.kino_expand._safe_skip: primitives and the
        analytic shot) and reaches the same answer with fewer lookups. The line of sight
        reads only whether a value is nonzero."""
        key = round(float(threshold), 9)
        cache = self.__dict__.setdefault("_safe_d", {})
        if key not in cache:
            cache[key] = chessboard_distance_capped(self.safe_cells(threshold), SAFE_DISTANCE_CAP)
        return cache[key]

    def safe_cells_warp(self, threshold: float):
        """safe_distance as a uint8 Warp array on the CPU, for the planner's host kernels
        (rapid_kernels.kino_expand, .kino_search, .roadmap: nonzero is a safe cell; cached per
        threshold, shared by every planner of the map)."""
        key = round(float(threshold), 9)
        cache = self.__dict__.setdefault("_safe_w", {})
        if key not in cache:
            import warp as wp

            cache[key] = wp.array(self.safe_distance(threshold), dtype=wp.uint8, device="cpu")
        return cache[key]

    def is_safe(self, points, threshold: float) -> np.ndarray:
        """(M,) bool: the point lies in the map in a safe cell (so d(p) >= threshold)."""
        idx, inside = self.cell_of(points)
        safe = self.safe_cells(threshold)
        return inside & safe[idx[:, 0], idx[:, 1], idx[:, 2]]

    def component_labels(self, threshold: float) -> np.ndarray:
        """26-connected components of the safe cells (0: not safe). Two points sampled on a
        continuous motion at most res/2 apart lie in 26-adjacent cells, so points of
        different components cannot be joined by any path the search accepts."""
        key = round(float(threshold), 9)
        if key not in self._labels:
            from scipy import ndimage

            lab, _ = ndimage.label(self.safe_cells(threshold), structure=np.ones((3, 3, 3), bool))
            self._labels[key] = lab
        return self._labels[key]

    def component_of(self, point, threshold: float) -> int:
        idx, inside = self.cell_of(point)
        if not inside[0]:
            return 0
        return int(self.component_labels(threshold)[tuple(idx[0])])

    def geodesic_steps(self, goal, threshold: float, coarse: int = 3):
        """(steps (cx, cy, cz) int32, coarse cell size m): 26-connected breadth-first step
        counts from the goal's coarse cell over coarse cells of ``coarse`` lattice cells
        that hold at least one safe cell (-1: not reachable). A coarse cell is free when
        any part of it is, so the free coarse set covers every path the search accepts.
        Cached per (goal cell, threshold)."""
        idx, inside = self.cell_of(np.asarray(goal, np.float64).reshape(1, 3))
        gc = tuple(int(v) for v in idx[0] // coarse)
        key = (gc, round(float(threshold), 9), coarse)
        if key in self._labels:  # before the coarse grid: building it cost ~30 ms a search
            return self._labels[key]
        fkey = ("free", round(float(threshold), 9), coarse)
        if fkey not in self._labels:
            safe = self.safe_cells(threshold)
            n = np.array(safe.shape)
            cn = -(-n // coarse)
            pad = np.zeros(cn * coarse, bool)
            pad[:n[0], :n[1], :n[2]] = safe
            self._labels[fkey] = pad.reshape(cn[0], coarse, cn[1], coarse, cn[2], coarse).any(axis=(1, 3, 5))
        free = self._labels[fkey]
        if inside[0]:
            # One kernel thread (rapid_kernels.kino_expand.bfs_steps; the numpy frontier
            # walk it replaced took ~0.3 s a forest goal).
            from rapid_kernels.kino_expand import bfs_steps

            steps = bfs_steps(free, gc)
        else:
            steps = np.full(free.shape, -1, np.int32)
        out = (steps, coarse * self.res)
        self._labels[key] = out
        return out

    def coarse_index(self, points, coarse: int = 3):
        idx, inside = self.cell_of(points)
        return idx // coarse, inside

    def contains(self, points) -> np.ndarray:
        return self.cell_of(points)[1]
