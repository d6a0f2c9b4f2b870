"""The work plan: Table 10 shares, determinism, prefix stability, family restriction."""

import collections

import numpy as np

import pytest

from rapid_app.config import DIFFICULTY, Config
from rapid_app.pipeline.workplan import make_workplan, tier_sequence


def test_tier_shares_follow_table_10_on_every_prefix():
    seq = tier_sequence(1000, {"easy": 0.2, "medium": 0.4, "hard": 0.4})
    for n in (5, 10, 37, 1000):
        c = collections.Counter(seq[:n])
        assert abs(c["easy"] - 0.2 * n) <= 1 and abs(c["medium"] - 0.4 * n) <= 1 and abs(c["hard"] - 0.4 * n) <= 1


def test_workplan_is_deterministic_and_prefix_stable():
    cfg = Config()
    a = make_workplan(cfg)
    cfg.scenes.num_maps = 10
    b = make_workplan(cfg)
    assert a[:10] == b  # map i does not depend on the run length
    cfg.scenes.seed = 1
    assert make_workplan(cfg) != b
    fams = collections.Counter(j.family for j in a)
    assert len(fams) == 10
    for j in a[:50]:
        assert 5 <= j.num_pairs <= 10 and 3 <= j.classes_per_pair <= 5
        ids = j.episode_ids()
        assert len(ids) == len(set(ids)) == j.num_pairs * j.classes_per_pair


def test_workplan_family_restriction():
    cfg = Config()
    cfg.scenes.num_maps = 20
    jobs = make_workplan(cfg, families=["forest", "office"])
    assert {j.family for j in jobs} == {"forest", "office"}
    # Only easy and medium families given: their shares renormalise (1/3 : 2/3).
    assert sum(DIFFICULTY[j.family] == "easy" for j in jobs) in (6, 7)
    with pytest.raises(ValueError, match="moon"):
        make_workplan(cfg, families=["moon"])


def test_moving_obstacles_follow_each_pairs_route():
    """7.3's share is of episodes and a map's drones share one world: a map is dynamic
    with probability dynamic_share, and then every start-goal pair has obstacles along
    its own route (the first 1-3, as a one-pair map always had, the others one each),
    deterministic per (map, pair)."""
    from rapid_app.config import Config
    from rapid_app.pipeline.loop import _pair_rng, pair_obstacles
    from rapid_app.pipeline.workplan import MapJob
    from rapid_app.scenes.dynamic import CROSSING, sample_dynamic_obstacles

    cfg = Config()
    rng = np.random.default_rng(0)
    dynamic = crossing = 0
    for m in range(400):
        job = MapJob(m, "forest", 1000 + m, 6, 3)
        starts = [tuple(rng.uniform(-20, 20, 3) * [1, 1, 0] + [0, 0, 3] for _ in range(2)) for _ in range(job.num_pairs)]
        dyn = pair_obstacles(job, cfg, starts, L=50.0)
        np.testing.assert_array_equal(dyn.p0, pair_obstacles(job, cfg, starts, L=50.0).p0)
        first = sample_dynamic_obstacles(cfg.scenes, _pair_rng(job, 0, 4), *starts[0], L=50.0,
                                         speed=cfg.data.avg_velocity)
        np.testing.assert_array_equal(dyn.p0[:first.count], first.p0)  # the first pair's draw as before
        if not dyn.count:
            continue
        dynamic += 1
        assert 1 <= first.count <= 3 and dyn.count == first.count + job.num_pairs - 1
        # each further obstacle is drawn for its own pair's route: a crossing one meets
        # the drone there, flying the straight route at avg_velocity
        t = np.linspace(0.0, 15.0, 3001)
        pos = dyn.positions(t)
        for k, (s_, g) in enumerate(starts[1:]):
            j = first.count + k
            if dyn.kind[j] == CROSSING:
                f = np.minimum(t * cfg.data.avg_velocity / np.linalg.norm(g - s_), 1.0)
                drone = s_ + f[:, None] * (g - s_)
                assert np.linalg.norm(pos[:, j, :2] - drone[:, :2], axis=-1).min() < 0.1
                crossing += 1
    assert abs(dynamic / 400 - cfg.scenes.dynamic_share) < 0.04, dynamic
    assert crossing >= 10
