"""Schema-conformant episodes for the storage tests (the writer's input format):
``rapid_app.dataset.synthetic.make_episode`` and a small schema.

The storage layer is tested on its own here; the end-to-end test of ``rapid-app
generate`` feeds it real episodes."""

from rapid_app.dataset import Schema
from rapid_app.dataset.synthetic import make_episode

SMALL = Schema(K=2, M=8, N=20, depth_size=16, bev_size=10, with_bev=True)

__all__ = ["SMALL", "make_episode"]


def assert_actions_gated(waypoints, num_valid, valid, qc_flags, min_valid=0.9):
    """9.1.1 on a logged episode: every action marked valid keeps the limits waypoint by
    waypoint (the stored heading-frame waypoints from p_0 = 0; float32 storage: 1 % of
    slack for the third differences' rounding), feasible_ok is that verdict, and most
    actions are valid."""
    import numpy as np

    from rapid_kernels.feasibility import VIOLATION_NAMES, Limits, check_waypoints_reference

    ok = np.asarray(valid, bool)
    w = np.asarray(waypoints, np.float64)
    pts = np.concatenate([np.zeros((len(w), 1, 3)), w], axis=1)
    code, _ = check_waypoints_reference(pts[ok], 0.1, np.asarray(num_valid)[ok] + 1, limits=Limits(
        v_max=8.08, a_max=10.1, j_max=30.3, f_max=35.35, f_min=4.95, omega_max=4.04))
    assert (code == 0).all(), [VIOLATION_NAMES[c] for c in code[code != 0]]
    assert (np.asarray(qc_flags)[:, 1] == ok).all()
    assert ok.mean() >= min_valid, ok.mean()


__all__ += ["assert_actions_gated"]
