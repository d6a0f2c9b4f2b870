"""Schema-conformant synthetic episodes (the writer's input format, random step values):
the storage tests' fixtures and the loader benchmark's dataset. Not flown: the end-to-end
test of ``rapid-app generate`` feeds the writer real episodes."""

import numpy as np

from .qc import difficulty
from .schema import TERMINAL_TYPES, Schema, episode_uuid
from .writer import Episode


def make_episode(schema: Schema, seed: int, *, family="forest", T=101, reason="GOAL_REACHED", pair=0, homotopy=1,
                 invalid_steps=0, wind=0.0, moving=0) -> Episode:
    """An episode of T steps: normal random floats, boolean fields true (the first
    ``invalid_steps`` fail temporal_ok), integers 0, t at 20 Hz, terminal on the last step
    with ``reason``; metadata consistent with them (difficulty from eqs. 54-58)."""
    rng = np.random.default_rng(seed)
    steps = {}
    for f in schema.fields():
        shape = (T,) + f.shape
        if f.dtype == "bool":
            steps[f.name] = np.ones(shape, bool)
        elif f.dtype.startswith("int"):
            steps[f.name] = np.zeros(shape, f.dtype)
        else:
            steps[f.name] = rng.normal(size=shape).astype(f.dtype)
    steps["t"] = np.arange(T) * 0.05
    steps["timestep"] = np.arange(T, dtype=np.int32)
    steps["terminal_flags"] = np.zeros(T, bool)
    steps["terminal_flags"][-1] = True
    steps["terminal_type"] = np.zeros(T, np.int8)
    steps["terminal_type"][-1] = TERMINAL_TYPES.index(reason)
    steps["qc_flags"][:invalid_steps, 0] = False
    speed = np.abs(rng.normal(5.0, 1.0, T))
    d = difficulty(family, float(speed.mean()), moving, wind)
    meta = {
        "episode_id": episode_uuid(family, seed, pair, homotopy), "scene_seed": seed, "scene_hash": f"h{seed}",
        "scene_family": family, "pair_id": pair, "sim_profile": {"engine": "newton", "physics_dt": 0.002},
        "planner_profile": {"planner_type": "FastPlanner", "v_max": 8.0}, "controller_profile": {"K_p": [5, 5, 8]},
        "start_pose": {"position": [0, 0, 1], "quaternion": [1, 0, 0, 0]},
        "goal_pose": {"position": [40, 0, 1], "quaternion": [1, 0, 0, 0]}, "homotopy_id": homotopy,
        "global_plan": {"dt": 0.1, "ctrl": [[0.0, 0.0, 1.0]] * 4 + [[40.0, 0.0, 1.0]] * 4},
        "success": reason == "GOAL_REACHED", "terminal_reason": reason, "absorbing_reward": 0.0,
        "duration": float(steps["t"][-1]), "distance_traveled": float(speed.sum() * 0.05),
        "avg_speed": float(speed.mean()), "max_speed": float(speed.max()), "num_replans": 3, "num_actions_rescaled": 0, "num_steps": T,
        **d, "has_moving_obstacles": moving > 0, "num_moving_obstacles": moving, "wind_speed": wind,
        "obstacle_cost_lambda": 1.0, "valid_step_ratio": float(1 - invalid_steps / T),
    }
    return Episode(meta, steps)
