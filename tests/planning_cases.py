"""Planner test cases shared by the planning tests: small windows of generated scenes
with a start/goal pair sampled in them (cached per session; generation is deterministic)."""

from functools import lru_cache

import numpy as np

from rapid_app.config import ScenesConfig
from rapid_app.planning.esdf_map import EsdfMap
from rapid_app.scenes.startgoal import sample_start_goal
from scene_cache import scene


@lru_cache(maxsize=None)
def case(family: str, seed: int, pair: int = 0, dist=(12.0, 18.0), margin: float = 5.0):
    """(scene, EsdfMap of the start/goal box grown by ``margin`` m, start, goal)."""
    sc = scene(family, seed)
    cfg = ScenesConfig()
    cfg.start_goal_distance = list(dist)
    start, goal = sample_start_goal(sc, np.random.default_rng(pair), cfg)
    lo = np.minimum(start, goal) - margin
    hi = np.maximum(start, goal) + margin
    lo[2], hi[2] = 0.0, sc.H
    return sc, EsdfMap.from_scene(sc, 0.2, lo=lo, hi=hi), start, goal


@lru_cache(maxsize=None)
def covered_case(family: str, seed: int, pair: int = 0, dist=(12.0, 18.0), margin: float = 5.0):
    """case() with an ESDF whose occupancy covers every voxel a shape touches: a voxel is
    occupied when its centre is within half a voxel diagonal of a shape. EsdfMap.from_scene
    marks only voxels whose centre is inside a shape, so shapes thinner than a voxel (urban
    signs 4 cm thick, poles of radius 4 cm) can vanish from it; with this map the true
    distance is at least the map's distance minus half a voxel diagonal."""
    import math

    from rapid_kernels.esdf import ExactEsdf
    from rapid_kernels.types import GridSpec

    sc, m0, start, goal = case(family, seed, pair, dist, margin)
    grid = m0.grid
    occ = sc.primitives("cpu").occupancy(grid, margin=grid.resolution * math.sqrt(3) / 2)
    esdf = ExactEsdf(grid.shape, grid.resolution, device="cpu").compute(occ.reshape((grid.num_voxels,)))
    return sc, EsdfMap(esdf.numpy().reshape(grid.shape).copy(), GridSpec(grid.origin, grid.resolution, grid.shape)), \
        start, goal


@lru_cache(maxsize=None)
def pillar_map(size=(16.0, 10.0, 3.0), res=0.2, half=(1.0, 1.5)):
    """(EsdfMap, start, goal): an open box with one pillar (half extents ``half`` m in x, y,
    spanning the whole height) midway between start and goal, so exactly two ways round
    it exist: +y and -y. Exact ESDF (rapid_kernels.esdf.esdf_reference)."""
    from rapid_kernels.esdf import esdf_reference
    from rapid_kernels.types import GridSpec

    grid = GridSpec((0.0, 0.0, 0.0), res, tuple(int(round(s / res)) for s in size))
    c = grid.centres()
    mid = np.array(size) / 2
    occ = (np.abs(c[..., 0] - mid[0]) < half[0]) & (np.abs(c[..., 1] - mid[1]) < half[1])
    m = EsdfMap(esdf_reference(occ.astype(np.uint8), res), grid)
    return m, np.array([2.0, mid[1], mid[2]]), np.array([size[0] - 2.0, mid[1], mid[2]])
