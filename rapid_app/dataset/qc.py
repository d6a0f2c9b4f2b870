"""Episode difficulty (spec 7.5.1, eqs. 54-58) and episode-level QC (9.2) before commit."""

from __future__ import annotations

import numpy as np

from ..config import DIFFICULTY
from .schema import ABSORBING_REWARD, QC_FLAGS, TERMINAL_TYPES

# Eq. 55 by difficulty tier (our hard "industrial" family is the spec's shipyard).
D_SCENE = {f: {"easy": 0.1, "medium": 0.5, "hard": 0.9}[tier] for f, tier in DIFFICULTY.items()}
WEIGHTS = {"scene": 0.4, "speed": 0.3, "dynamic": 0.2, "wind": 0.1}


def difficulty(family: str, avg_speed: float, num_moving: int, wind_speed: float, *, v_max: float = 8.0,
               wind_max: float = 5.0) -> dict:
    """Eq. 54 and its parts (eqs. 55-58); speed and wind parts clipped to [0, 1]."""
    if family not in D_SCENE:
        raise ValueError(f"difficulty: unknown scene family {family!r}")
    parts = {
        "D_scene": D_SCENE[family],
        "D_speed": float(np.clip(avg_speed / v_max, 0.0, 1.0)),
        "D_dynamic": 0.0 if num_moving <= 0 else (0.5 if num_moving == 1 else 1.0),
        "D_wind": float(np.clip(wind_speed / wind_max, 0.0, 1.0)),
    }
    score = (WEIGHTS["scene"] * parts["D_scene"] + WEIGHTS["speed"] * parts["D_speed"]
             + WEIGHTS["dynamic"] * parts["D_dynamic"] + WEIGHTS["wind"] * parts["D_wind"])
    parts["difficulty_score"] = float(np.clip(score, 0.0, 1.0))
    return parts


def validate_metadata(meta: dict, steps: dict | None = None) -> tuple[bool, str]:
    """Spec 9.2.3 consistency checks; returns (ok, reason)."""
    reason = meta.get("terminal_reason")
    if reason not in ABSORBING_REWARD:
        return False, "no_terminal_state"
    if meta["success"] and reason != "GOAL_REACHED":
        return False, "inconsistent_success_flag"
    if not meta["success"] and reason == "GOAL_REACHED":
        return False, "inconsistent_failure_flag"
    if meta["avg_speed"] > meta["max_speed"] + 1e-6:
        return False, "invalid_speed_stats"
    if meta["duration"] < 0 or meta["distance_traveled"] < 0:
        return False, "negative_statistics"
    if not 0.0 <= meta["difficulty_score"] <= 1.0:
        return False, "invalid_difficulty_score"
    if steps is not None and len(steps["t"]) != meta["num_steps"]:
        return False, "timestep_count_mismatch"
    return True, "valid"


def episode_qc(meta: dict, steps: dict, *, min_duration_s: float = 5.0, min_valid_ratio: float = 0.95
               ) -> tuple[bool, str]:
    """Spec 9.2.1 + 9.2.3: terminal state reached and marked on the last step only, at least
    ``min_duration_s`` long, valid-step ratio (all QC flags) >= ``min_valid_ratio``, and
    consistent metadata. Returns (ok, reason); reason names the first failed rule."""
    term = np.asarray(steps["terminal_flags"], bool)
    ttype = np.asarray(steps["terminal_type"])
    if not term[-1] or term[:-1].any():
        return False, "terminal_not_last_step"
    if TERMINAL_TYPES[int(ttype[-1])] != meta.get("terminal_reason") or (ttype[:-1] != 0).any():
        return False, "terminal_type_mismatch"
    if meta["duration"] < min_duration_s:
        return False, "too_short"
    qc = np.asarray(steps["qc_flags"], bool)
    if qc.shape[1] != len(QC_FLAGS):
        return False, "qc_flags_shape"
    ratio = float(qc.all(axis=1).mean())
    if ratio < min_valid_ratio:
        return False, "low_valid_ratio"
    if abs(meta.get("valid_step_ratio", ratio) - ratio) > 1e-6:
        return False, "valid_ratio_mismatch"
    return validate_metadata(meta, steps)
