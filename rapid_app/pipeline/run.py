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


class Progress:
    """Episodes done, simulated steps per second, success rate so far and an ETA: one
    refreshed line on a terminal, nothing between the per-map log lines otherwise."""

    def __init__(self, maps: int, log):
        import sys

        self.tty = sys.stdout.isatty()
        self.maps, self.maps_done, self.log = maps, 0, log
        self.t0 = time.perf_counter()
        self.steps = 0
        self.episodes = self.successes = self.committed = 0
        self.work_maps = 0  # maps flown in this run (not skipped as done)

    def tick(self, steps: int):
        self.steps += steps
        self._show()

    def episode(self, success: bool, committed: bool):
        self.episodes += 1
        self.successes += success
        self.committed += committed

    def map_done(self, skipped: bool = False):
        self.maps_done += 1
        self.work_maps += not skipped
        self._show()

    def _show(self):
        if not self.tty:
            return
        dt = max(time.perf_counter() - self.t0, 1e-9)
        rate = f"{self.successes / self.episodes:.0%}" if self.episodes else "-"
        eta = "-"
        if self.work_maps:
            left = (self.maps - self.maps_done) * dt / self.work_maps
            eta = f"{left / 3600:.1f} h" if left > 5400 else f"{left / 60:.0f} min"
        print(f"\r{self.maps_done}/{self.maps} maps, {self.committed} episodes ({rate} success), "
              f"{self.steps / dt:.0f} steps/s, ETA {eta}   ", end="", flush=True)

    def close(self):
        if self.tty:
            print()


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
    progress = Progress(len(jobs), log)
    committed = len(writer.rows) + len(writer.pending)
    try:
        for job in jobs:
            if g.max_episodes and committed >= g.max_episodes:
                say(f"generate: reached generate.max_episodes = {g.max_episodes}")
                break
            done = writer.done_ids | set(writer.rejected)
            if all(i in done for i in job.episode_ids()):
                progress.map_done(skipped=True)
                continue
            t0 = time.perf_counter()
            plan = plan_map(job, cfg, device=device, log=lambda m: None)
            writer.add_scene(plan.scene.scene_id, plan.scene.registry_entry())
            for ep_id, reason in plan.skipped.items():
                if ep_id not in done:
                    writer.reject(ep_id, reason)
            t1 = time.perf_counter()
            outcomes: dict = {}
            everything = plan.episodes
            # Fleets of at most generate.drones, a fixed partition of the map's episodes, so a
            # resumed run flies the same fleets (and draws the same noise) as an uninterrupted one.
            for c0 in range(0, len(everything), g.drones):
                chunk = everything[c0:c0 + g.drones]
                if all(e.episode_id in done for e in chunk):
                    continue
                plan.episodes = chunk
                for ep in fly(plan, cfg, schema, device=device, progress=progress.tick):
                    if ep.meta["episode_id"] in done:
                        continue  # finished before an interruption: flown again only to keep the fleet
                    ok, reason = writer.add(ep)
                    key = ep.meta["terminal_reason"] if ok else f"rejected:{reason}"
                    outcomes[key] = outcomes.get(key, 0) + 1
                    committed += ok
                    progress.episode(ok and ep.meta["success"], ok)
            plan.episodes = everything
            progress.map_done()
            say(f"map {job.index + 1}/{len(jobs)} {job.family}/{job.scene_seed}: {len(everything)} flown "
                f"({', '.join(f'{k} {v}' for k, v in sorted(outcomes.items())) or 'none new'}), "
                f"{len(plan.skipped)} without a feasible class; plan {t1 - t0:.1f} s, fly "
                f"{time.perf_counter() - t1:.1f} s")
    except BaseException:
        # Interrupted or failed (Ctrl-C, full disk): no more writing. Staged episodes stay
        # staged; the next run shards them.
        progress.close()
        raise
    progress.close()
    writer.close()
    stats = writer.stats()
    say(f"generate: done: {stats['episodes']} episodes in {stats['shards']} shards, {stats['rejected']} "
        f"rejected/skipped -> {root}")
    return stats
