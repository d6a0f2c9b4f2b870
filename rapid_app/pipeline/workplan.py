"""The work plan of a generation run (spec 4.1, Table 4, Table 10).

With ``generate.cycle_families`` map i simply gets families[i % n] (the quick preset:
every family in any n consecutive maps). Otherwise map i gets its difficulty tier by
largest remainder over the Table 10 shares
(20 % easy, 40 % medium, 40 % hard: exact shares over any prefix of whole maps as far as
rounding allows), its family uniformly within the tier, and its scene seed, all from
(run seed, i) alone: the same run seed gives the same maps on every machine, and map i
does not depend on how many maps the run has. Each map then gets 5-10 start-goal pairs
and each pair 3-5 homotopy-class slots (Table 4, PlannerConfig.topo_paths); an episode
is one (map, pair, class) with a deterministic UUID.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import DIFFICULTY, FAMILIES, Config
from ..dataset.schema import episode_uuid

TIERS = ("easy", "medium", "hard")


@dataclass(frozen=True)
class MapJob:
    index: int
    family: str
    scene_seed: int
    num_pairs: int
    classes_per_pair: int

    def episode_ids(self) -> list[str]:
        """Every episode id this map can produce (pairs x class slots)."""
        return [episode_uuid(self.family, self.scene_seed, p, h) for p in range(self.num_pairs)
                for h in range(1, self.classes_per_pair + 1)]


def tier_sequence(n: int, weights: dict) -> list[str]:
    """Tiers of maps 0..n-1: at each map the tier furthest below its target count."""
    w = np.array([float(weights.get(t, 0.0)) for t in TIERS])
    if (w < 0).any() or w.sum() <= 0:
        raise ValueError(f"scenes.family_weights must be non-negative with a positive sum, got {weights}")
    w = w / w.sum()
    counts = np.zeros(3)
    out = []
    for i in range(n):
        k = int(np.argmax(w * (i + 1) - counts))  # ties: the first tier
        counts[k] += 1
        out.append(TIERS[k])
    return out


def make_workplan(cfg: Config, *, families: list[str] | None = None) -> list[MapJob]:
    """The run's maps (cfg.scenes.num_maps of them), optionally restricted to ``families``."""
    sc = cfg.scenes
    fams = list(families) if families else list(FAMILIES)
    unknown = [f for f in fams if f not in FAMILIES]
    if unknown:
        raise ValueError(f"unknown scene families {unknown}; families: {', '.join(FAMILIES)}")
    if cfg.generate.cycle_families:
        # Map i gets families[i % n]: every family appears in any n consecutive maps.
        jobs = []
        for i in range(sc.num_maps):
            rng = np.random.default_rng(np.random.SeedSequence([int(sc.seed), i, 0x5EED]))
            _ = rng.integers(10)  # the tier draw of the shares mode, kept so seeds match its stream
            jobs.append(_job(i, fams[i % len(fams)], rng, cfg))
        return jobs
    by_tier = {t: [f for f in fams if DIFFICULTY[f] == t] for t in TIERS}
    weights = {t: (sc.family_weights.get(t, 0.0) if by_tier[t] else 0.0) for t in TIERS}
    tiers = tier_sequence(sc.num_maps, weights)
    jobs = []
    for i, tier in enumerate(tiers):
        rng = np.random.default_rng(np.random.SeedSequence([int(sc.seed), i, 0x5EED]))
        family = by_tier[tier][int(rng.integers(len(by_tier[tier])))]
        jobs.append(_job(i, family, rng, cfg))
    return jobs


def _job(i: int, family: str, rng: np.random.Generator, cfg: Config) -> MapJob:
    p_lo, p_hi = cfg.planner.global_trajectories_per_map
    c_lo, c_hi = cfg.planner.topo_paths
    return MapJob(index=i, family=family, scene_seed=int(rng.integers(0, 2**31 - 1)),
                  num_pairs=int(rng.integers(p_lo, p_hi + 1)), classes_per_pair=int(rng.integers(c_lo, c_hi + 1)))
