"""The work plan: Table 10 shares, determinism, prefix stability, family restriction."""

import collections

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
