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
