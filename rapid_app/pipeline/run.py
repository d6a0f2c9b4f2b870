"""``rapid-app generate``: the whole run (work plan -> maps -> episodes -> shards), resumable.

Running the same command on the same directory again continues where it stopped: map
jobs whose every episode is committed, staged or recorded as skipped/rejected are not
redone; a map that was in flight is planned again (deterministically) and only its
missing episodes fly. The dataset keeps the config it was started with
(metadata/generation_config.yaml); a resume with a different config is refused, naming
the keys that differ (``generate.max_episodes`` and ``device`` may change).
"""

from __future__ import annotations

import time
from pathlib import Path

from ..config import Config, dump_yaml, to_dict
from ..dataset.schema import Schema
from ..dataset.writer import DatasetError, DatasetWriter, atomic_write_bytes
from .workplan import make_workplan

_MAY_CHANGE = ("generate.max_episodes", "device", "generate.out")


def schema_for(cfg: Config) -> Schema:
    g = cfg.generate
    return Schema(K=g.depth_history_k, M=g.motion_history_l, N=int(cfg.action.horizon_n_range[1]),
                  depth_size=cfg.sensor.output_size, bev_size=100, with_bev=g.log_bev)


def _flat(d, prefix=""):
    """Nested config dict -> {"section.key": value}."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _check_same_config(root: Path, cfg: Config):
    import yaml

    path = root / "metadata" / "generation_config.yaml"
    if not path.exists():
        atomic_write_bytes(path, dump_yaml(cfg).encode())
        return
    try:
        old = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise DatasetError(f"{path} is unreadable ({e})") from None
    a, b = _flat(old), _flat(to_dict(cfg))
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k) and k not in _MAY_CHANGE)
    if diff:
        shown = ", ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in diff[:6])
        raise DatasetError(f"{root} was generated with another config ({shown}{', ...' if len(diff) > 6 else ''}); "
                           f"resume with the same config or use another directory")


def generate(cfg: Config, *, device: str, out=None, log=print) -> dict:
    """Run the work plan of ``cfg`` into ``out`` (default cfg.generate.out); returns the
    dataset statistics. Ctrl-C or a kill leaves a consistent, resumable directory."""
    from .loop import fly, plan_map

    g = cfg.generate
    root = Path(out or g.out)
    jobs = make_workplan(cfg, families=g.families or None)
    schema = schema_for(cfg)
    writer = DatasetWriter(root, schema, compression=g.compression, max_shard_bytes=int(g.max_shard_gb * 1e9),
                           episodes_per_shard=g.episodes_per_shard, min_duration_s=g.min_episode_s,
                           min_valid_ratio=g.min_valid_ratio)
    _check_same_config(root, cfg)

    def say(msg):
        log(msg)
        writer.log(msg)

    say(f"generate: {len(jobs)} maps on {device}; {len(writer.rows)} episodes committed, {len(writer.pending)} "
        f"staged, {len(writer.rejected)} rejected/skipped so far")
    committed = len(writer.rows) + len(writer.pending)
    try:
        for job in jobs:
            if g.max_episodes and committed >= g.max_episodes:
                say(f"generate: reached generate.max_episodes = {g.max_episodes}")
                break
            done = writer.done_ids | set(writer.rejected)
            ids = job.episode_ids()
            if all(i in done for i in ids):
                continue
            t0 = time.perf_counter()
            plan = plan_map(job, cfg, device=device, skip_ids=frozenset(done), log=lambda m: None)
            writer.add_scene(plan.scene.scene_id, plan.scene.registry_entry())
            for ep_id, reason in plan.skipped.items():
                writer.reject(ep_id, reason)
            t1 = time.perf_counter()
            episodes = fly(plan, cfg, schema, device=device)
            outcomes: dict = {}
            for ep in episodes:
                ok, reason = writer.add(ep)
                key = ep.meta["terminal_reason"] if ok else f"rejected:{reason}"
                outcomes[key] = outcomes.get(key, 0) + 1
                committed += ok
            say(f"map {job.index + 1}/{len(jobs)} {job.family}/{job.scene_seed}: {len(plan.episodes)} flown "
                f"({', '.join(f'{k} {v}' for k, v in sorted(outcomes.items())) or 'none'}), "
                f"{len(plan.skipped)} without a feasible class; plan {t1 - t0:.1f} s, fly "
                f"{time.perf_counter() - t1:.1f} s")
    finally:
        writer.close()
    stats = writer.stats()
    say(f"generate: done: {stats['episodes']} episodes in {stats['shards']} shards, {stats['rejected']} "
        f"rejected/skipped -> {root}")
    return stats
