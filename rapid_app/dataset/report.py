"""The dataset quality scorecard of spec 9.4.1 and the dataset-level checks of 9.3
(``rapid-app info DATASET --report``).

From the index and statistics alone: episodes collected (committed + rejected) and
passing QC, the rejections by reason, the scene tiers against Table 10 (20 / 40 / 40 %,
within 5 points), the success rate against eq. 75 (85-90 %), the homotopy diversity of
9.3.1 (classes a start-goal pair; pairs with fewer than 3 classes under 10 % of them),
the difficulty coverage of eq. 74 (each tenth of [0, 1] within 5 % of N / 10). Reading
each episode's ``t`` and ``qc_flags`` (``steps=True``): the timestep-level pass rate of
every QC flag (Table 9) and the time-order check of eq. 76. The checks are the spec's
targets for a full dataset: a small or family-restricted run fails some by design, and
the report says which.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from ..config import DIFFICULTY
from .schema import QC_FLAGS

TIER_TARGET = {"easy": 0.2, "medium": 0.4, "hard": 0.4}  # Table 10
SUCCESS_BAND = (0.85, 0.90)  # eq. 75
MIN_CLASSES, PAIRS_SHORT_MAX = 3, 0.10  # 9.3.1 item 3
BIN_TOLERANCE, TIER_TOLERANCE = 0.05, 0.05  # eq. 74; Table 10's "19.8 % actual" reads as a few points
QC_PASS_ALERT = 0.95  # 9.5: a pass rate below this suggests corruption


def quality_report(ds, *, steps: bool = True) -> dict:
    """The scorecard of an opened dataset (``reader.Dataset``): a dict of figures and
    ``checks`` {name: (passed, text)}; ``passed`` is their conjunction."""
    import json

    rows = ds.rows
    n = len(rows)
    stats = json.loads((ds.root / "metadata" / "dataset_stats.json").read_text())
    rejected = stats.get("rejected_by_reason", {})
    n_rej = int(sum(rejected.values()))
    out: dict = {"episodes": n, "collected": n + n_rej, "rejected_by_reason": rejected}
    checks: dict = {}
    # Table 10 tiers
    tiers = Counter(DIFFICULTY[r["scene_family"]] for r in rows)
    out["tiers"] = {t: (tiers.get(t, 0) / n if n else 0.0) for t in TIER_TARGET}
    off = {t: out["tiers"][t] - TIER_TARGET[t] for t in TIER_TARGET}
    checks["scene_tiers"] = (n > 0 and all(abs(v) <= TIER_TOLERANCE for v in off.values()),
                             ", ".join(f"{t} {out['tiers'][t]:.1%} (target {TIER_TARGET[t]:.0%})" for t in TIER_TARGET))
    # eq. 75
    rate = sum(1 for r in rows if r["success"]) / n if n else 0.0
    out["success_rate"] = rate
    checks["success_rate"] = (SUCCESS_BAND[0] <= rate <= SUCCESS_BAND[1],
                              f"{rate:.1%} (target {SUCCESS_BAND[0]:.0%}-{SUCCESS_BAND[1]:.0%})")
    # 9.3.1 item 3: distinct homotopy classes a start-goal pair (scene, pair)
    pairs: dict = {}
    for r in rows:
        pairs.setdefault((r["scene_family"], r["scene_seed"], r["pair_id"]), set()).add(r["homotopy_id"])
    per = [len(v) for v in pairs.values()]
    short = sum(1 for k in per if k < MIN_CLASSES) / len(per) if per else 0.0
    out.update(pairs=len(per), classes_per_pair=float(np.mean(per)) if per else 0.0, pairs_short=short)
    checks["homotopy_diversity"] = (bool(per) and short < PAIRS_SHORT_MAX,
                                    f"{out['classes_per_pair']:.1f} classes a pair; pairs with < {MIN_CLASSES}: "
                                    f"{short:.1%} (threshold < {PAIRS_SHORT_MAX:.0%})")
    # eq. 74: ten bins [0, 0.1), ..., [0.9, 1.0]
    d = np.array([r["difficulty_score"] for r in rows], np.float64)
    bins = np.minimum((d * 10).astype(int), 9) if n else np.zeros(0, int)
    counts = np.bincount(bins, minlength=10)
    dev = (counts - n / 10) / n if n else np.zeros(10)
    out["difficulty_bins"] = counts.tolist()
    worst = int(np.argmin(dev))
    ok_bins = int(np.sum(np.abs(dev) < BIN_TOLERANCE))
    checks["difficulty_coverage"] = (n > 0 and ok_bins == 10,
                                     f"bins within {BIN_TOLERANCE:.0%}: {ok_bins}/10; most underrepresented "
                                     f"[{worst / 10:.1f}-{(worst + 1) / 10:.1f}) at {dev[worst]:+.1%}")
    if steps:
        import h5py

        try:
            import hdf5plugin  # noqa: F401
        except ImportError:
            pass
        passed = np.zeros(len(QC_FLAGS), np.int64)
        total, disorder = 0, []
        by_shard: dict = {}
        for r in rows:
            by_shard.setdefault(r["shard_path"], []).append(r["episode_id"])
        for rel, ids in by_shard.items():
            with h5py.File(ds.root / rel, "r") as f:
                for ep in ids:
                    g = f[f"episodes/ep_{ep}"]
                    q = g["qc_flags"][()]
                    passed += q.sum(axis=0)
                    total += len(q)
                    if not (np.diff(g["t"][()]) > 0).all():
                        disorder.append(ep)
        out["qc_pass_rate"] = {k: (float(passed[i]) / total if total else 0.0) for i, k in enumerate(QC_FLAGS)}
        out["steps"] = total
        low = [k for k, v in out["qc_pass_rate"].items() if v < QC_PASS_ALERT]
        checks["qc_pass_rates"] = (not low, ", ".join(f"{k} {v:.1%}" for k, v in out["qc_pass_rate"].items())
                                   + (f" (below {QC_PASS_ALERT:.0%}: {', '.join(low)})" if low else ""))
        checks["time_order"] = (not disorder, "t strictly increasing in every episode (eq. 76)" if not disorder
                                else f"{len(disorder)} episodes with t not increasing, e.g. {disorder[0]}")
    out["checks"] = checks
    out["passed"] = all(ok for ok, _ in checks.values())
    return out


def format_report(rep: dict) -> str:
    """The scorecard as text, in the layout of spec 9.4.1."""
    n, c = rep["episodes"], rep["collected"]
    lines = ["Quality Control Report", f"Total episodes collected: {c}",
             f"Episodes passing QC: {n} ({n / c:.1%})" if c else "Episodes passing QC: 0"]
    if rep["rejected_by_reason"]:
        lines.append("Rejection Breakdown:")
        lines += [f"  {k}: {v} ({v / c:.1%})" for k, v in sorted(rep["rejected_by_reason"].items(), key=lambda kv: -kv[1])]
    for name, (ok, text) in rep["checks"].items():
        lines.append(f"[{'ok' if ok else 'FAIL'}] {name.replace('_', ' ')}: {text}")
    lines.append("Final Dataset Status: " + ("PASSED ALL CHECKS" if rep["passed"] else
                                             "FAILED " + ", ".join(k for k, (ok, _) in rep["checks"].items() if not ok)))
    return "\n".join(lines)
