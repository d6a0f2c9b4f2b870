"""The episode-first schema of spec section 8 (8.1.1 metadata, 8.1.2 steps, 8.3 layout).

One episode is a group ``/episodes/ep_{uuid}`` of an HDF5 shard: the episode metadata
as HDF5 attributes (nested profiles as JSON strings) and one dataset per step field,
each ``[T, ...]`` with time first. Frames and units: world ENU, body FLU, metres,
seconds, radians; quaternions ``[w, x, y, z]`` (spec), body-to-world.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass

import numpy as np

SCHEMA_VERSION = 1

TERMINAL_TYPES = ("NONE", "GOAL_REACHED", "COLLISION", "TIMEOUT", "EMERGENCY_STOP")
# Absorbing-state rewards of spec 8.4 (V = r / (1 - gamma), gamma = 0.99).
ABSORBING_REWARD = {"GOAL_REACHED": 0.0, "COLLISION": -2.0, "TIMEOUT": -0.5, "EMERGENCY_STOP": -2.0}
QC_FLAGS = ("temporal_ok", "feasible_ok", "sensor_ok", "tracking_ok", "esdf_ok")
PLAN_COSTS = ("smoothness", "collision", "dynamics", "total")
TRACKING_ERRORS = ("position_m", "velocity_mps", "heading_rad")
# Difficulty buckets of the shard layout (8.2.1): [lo, hi), the last one closed.
BUCKETS = (("easy", 0.0, 0.3), ("medium", 0.3, 0.6), ("hard", 0.6, 1.0))
# Fixed namespace: episode ids are the same for the same work item on every machine.
EPISODE_NAMESPACE = uuid.UUID("8d3f6c1e-52a4-4c1b-9e27-6f0a2b9d4e11")


def episode_uuid(scene_family: str, scene_seed: int, pair: int, homotopy_id: int, variant: int = 0) -> str:
    """Deterministic UUID (string) of one work item: scene, start-goal pair, homotopy class."""
    return str(uuid.uuid5(EPISODE_NAMESPACE, f"{scene_family}/{int(scene_seed)}/{int(pair)}/{int(homotopy_id)}/"
                                             f"{int(variant)}"))


def bucket_of(difficulty: float) -> tuple[str, float, float]:
    for name, lo, hi in BUCKETS:
        if difficulty < hi:
            return name, lo, hi
    return BUCKETS[-1]


@dataclass(frozen=True)
class Field:
    name: str  # HDF5 path inside the episode group
    shape: tuple  # per-step shape
    dtype: str
    doc: str


# Episode metadata of 8.1.1: name -> (python type, doc). Nested profiles are dicts.
EPISODE_FIELDS = {
    "episode_id": (str, "UUID (string), deterministic from scene family, seed, pair and homotopy class"),
    "scene_seed": (int, "seed the scene was generated from"),
    "scene_hash": (str, "hash of the generated scene (rapid_app.scenes.scene_hash)"),
    "scene_family": (str, "one of the ten families, lower case"),
    "pair_id": (int, "start-goal pair index within the map"),
    "sim_profile": (dict, "engine, physics_dt (s), render_quality, device"),
    "planner_profile": (dict, "planner_type, v_max, a_max, j_max, T_horizon"),
    "controller_profile": (dict, "controller_type, K_p, K_v, K_R (randomised gains), mass, motor_tau"),
    "start_pose": (dict, "position [m, world], quaternion [w, x, y, z]"),
    "goal_pose": (dict, "position [m, world], quaternion [w, x, y, z]"),
    "global_plan": (dict, "the class's global trajectory: uniform cubic B-spline control points ctrl (n, 3) m, "
                          "world, knot span dt s (rapid_kernels.bspline)"),
    "homotopy_id": (int, "1..K topological class"),
    "success": (bool, "terminal_reason == GOAL_REACHED"),
    "terminal_reason": (str, "GOAL_REACHED | COLLISION | TIMEOUT | EMERGENCY_STOP"),
    "absorbing_reward": (float, "r_absorb of spec 8.4 for the terminal reason"),
    "duration": (float, "s"),
    "distance_traveled": (float, "m"),
    "avg_speed": (float, "m/s"),
    "max_speed": (float, "m/s"),
    "num_replans": (int, "local replans triggered"),
    "num_actions_rescaled": (int, "logged steps whose eq. 33-37 waypoints failed the feasibility gate and were "
                                  "replaced by the plan flown uniformly slower (Algorithm 8)"),
    "num_steps": (int, "T, logged steps"),
    "difficulty_score": (float, "eq. 54 in [0, 1]"),
    "D_scene": (float, "eq. 55"),
    "D_speed": (float, "eq. 56"),
    "D_dynamic": (float, "eq. 57"),
    "D_wind": (float, "eq. 58"),
    "has_moving_obstacles": (bool, ""),
    "num_moving_obstacles": (int, ""),
    "wind_speed": (float, "m/s, constant wind magnitude"),
    "obstacle_cost_lambda": (float, "lambda_obs of the B-spline optimisation (7.2.2)"),
    "valid_step_ratio": (float, "share of steps whose QC flags all pass (eq. 72)"),
}


# Schema parameters written to metadata/dataset.json only where set (older datasets have
# none): a dataset with one and a run without it differ, as two values do.
OPTIONAL_PARAMETERS = ("rgb_hw",)


@dataclass(frozen=True)
class Schema:
    """Step-level layout for one dataset: K depth frames of ``depth_size``^2, motion
    history M x 9, N action waypoints (adaptive horizon padded to N), optional BEV,
    ``imu_samples`` IMU samples a step (0: no IMU fields, as datasets before them),
    ``rgb_hw`` (H, W) of the logged RGB image ((0, 0): none, the default)."""

    K: int = 4
    M: int = 8
    N: int = 20
    depth_size: int = 64
    bev_size: int = 100
    with_bev: bool = True
    imu_samples: int = 0
    rgb_hw: tuple = (0, 0)

    def fields(self) -> list[Field]:
        K, M, N, S, B = self.K, self.M, self.N, self.depth_size, self.bev_size
        f = [
            Field("t", (), "float64", "simulation time (s)"),
            Field("timestep", (), "int32", "step index at the logging rate"),
            Field("depth_seq", (K, S, S), "float32", "K depth frames (m, 0 = no return), oldest first, aligned into "
                                                     "the current body frame (eq. 17)"),
            Field("odom/position", (3,), "float32", "estimated position (m, world) the policy sees (VIO)"),
            Field("odom/velocity_body", (3,), "float32", "estimated velocity (m/s, body FLU)"),
            Field("odom/quaternion", (4,), "float32", "estimated attitude [w, x, y, z], body to world"),
            Field("odom/angular_vel", (3,), "float32", "body rates (rad/s, body FLU)"),
            Field("ground_truth/position", (3,), "float32", "true position (m, world)"),
            Field("ground_truth/velocity_world", (3,), "float32", "true velocity (m/s, world)"),
            Field("ground_truth/quaternion", (4,), "float32", "true attitude [w, x, y, z]"),
            Field("delta_history", (M, 9), "float32", "motion history (eqs. 20-23): dp (world), dv (body), dyaw, droll, dpitch, normalised"),
            Field("goal_vector", (3,), "float32", "goal minus position (m, world frame, eq. 28)"),
            Field("action/delta_r", (N,), "float32", "cylindrical waypoint steps (m), padded with 0 beyond num_valid"),
            Field("action/delta_psi", (N,), "float32", "cylindrical heading steps (rad), padded with 0"),
            Field("action/waypoints", (N, 3), "float32", "the same waypoints, Cartesian (m, heading frame at t: origin p_0, x along psi_t, z up)"),
            Field("action/num_valid", (), "int8", "adaptive horizon N_t in {10, 15, 20} (eq. 30)"),
            Field("action/valid", (), "bool", "the action passed the feasibility gate"),
            Field("planning/costs", (4,), "float32", "smoothness, collision, dynamics, total"),
            Field("planning/clearance_min", (), "float32", "minimum ESDF distance along the plan (m)"),
            Field("planning/replan_triggered", (), "bool", "a local replan ran this step"),
            Field("control/body_rates", (3,), "float32", "commanded body rates (rad/s)"),
            Field("control/thrust", (), "float32", "commanded collective thrust (N)"),
            Field("control/tracking_error", (3,), "float32", "position (m), velocity (m/s), heading (rad) errors"),
            Field("safety/min_distance", (), "float32", "true distance to the nearest obstacle (m)"),
            Field("safety/collision_count", (), "int32", "collisions so far"),
            Field("safety/collision_detected", (), "bool", "a collision this step"),
            Field("qc_flags", (len(QC_FLAGS),), "bool", "temporal_ok, feasible_ok, sensor_ok, tracking_ok, esdf_ok"),
            Field("terminal_flags", (), "bool", "is_terminal (true on the last step only)"),
            Field("terminal_type", (), "int8", "index into TERMINAL_TYPES (0 NONE except on the last step)"),
        ]
        if self.with_bev:
            f.insert(10, Field("local_esdf_bev", (B, B), "float32", "BEV min-projection of the local ESDF (m, eq. 25)"))
        if self.imu_samples:
            n = self.imu_samples
            f += [Field("imu/accel", (n, 3), "float32", "IMU specific force (m/s^2, body FLU; hover reads +9.81 on z), "
                                                        "the samples since the previous step, oldest first (zeros at "
                                                        "step 0)"),
                  Field("imu/gyro", (n, 3), "float32", "IMU body rates (rad/s, body FLU), as imu/accel")]
        if self.rgb_hw[0]:
            f.append(Field("rgb", (int(self.rgb_hw[0]), int(self.rgb_hw[1]), 3), "uint8",
                           "left camera RGB (3.5.3), the capture of depth_seq's newest frame (delayed as it is; "
                           "zeros before the first frame arrives)"))
        return f

    def field_map(self) -> dict[str, Field]:
        return {f.name: f for f in self.fields()}

    def as_dict(self) -> dict:
        """The schema as plain data (documentation/schema.yaml)."""
        return {
            "schema_version": SCHEMA_VERSION,
            "parameters": {"K": self.K, "M": self.M, "N": self.N, "depth_size": self.depth_size,
                           "bev_size": self.bev_size, "with_bev": self.with_bev, "imu_samples": self.imu_samples,
                           # only where set: datasets written before the key resume and read as before
                           **({"rgb_hw": [int(v) for v in self.rgb_hw]} if self.rgb_hw[0] else {})},
            "layout": "/episodes/ep_{uuid}/{field} datasets [T, ...]; episode metadata as attributes",
            "episode_metadata": {k: {"type": t.__name__, "doc": d} for k, (t, d) in EPISODE_FIELDS.items()},
            "step_fields": {f.name: {"shape": ["T", *f.shape], "dtype": f.dtype, "doc": f.doc} for f in self.fields()},
            "terminal_types": list(TERMINAL_TYPES),
            "absorbing_reward": ABSORBING_REWARD,
            "qc_flags": list(QC_FLAGS),
            "plan_costs": list(PLAN_COSTS),
            "tracking_errors": list(TRACKING_ERRORS),
            "buckets": {name: [lo, hi] for name, lo, hi in BUCKETS},
        }

    def check_steps(self, steps: dict) -> int:
        """Check a step dict against the schema; returns T. Raises ValueError naming the field."""
        fm = self.field_map()
        missing = sorted(set(fm) - set(steps))
        extra = sorted(set(steps) - set(fm))
        if missing or extra:
            raise ValueError(f"episode steps: missing fields {missing}, unknown fields {extra}")
        T = None
        for name, f in fm.items():
            a = np.asarray(steps[name])
            if T is None:
                T = a.shape[0] if a.ndim else -1
            if a.ndim != 1 + len(f.shape) or a.shape[0] != T or tuple(a.shape[1:]) != f.shape:
                raise ValueError(f"episode steps: field {name!r} has shape {a.shape}, expected {(T,) + f.shape}")
            if f.dtype == "bool" and a.dtype != np.bool_:
                raise ValueError(f"episode steps: field {name!r} must be bool, got {a.dtype}")
            if f.dtype.startswith("float") and not np.isfinite(a).all():
                raise ValueError(f"episode steps: field {name!r} holds non-finite values")
        if not T or T < 1:
            raise ValueError("episode steps: an episode needs at least one step")
        return int(T)
