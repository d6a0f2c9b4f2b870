"""``rapid-app generate``: the whole run (work plan -> maps -> episodes -> shards), resumable.

Episodes fly in fleets of at most ``generate.drones``: consecutive map jobs share a fleet
while their episode slots (pairs x class slots, known from the work plan before any
planning) fit (:func:`fleet_groups`); a map with more slots than that flies alone, its
planned episodes cut into fleets of ``generate.drones``. The partition depends on the
work plan only, so a resumed run flies the same fleets as an uninterrupted one.

Running the same command on the same directory again continues where it stopped: fleets
whose every episode is committed, staged or recorded as skipped/rejected are not redone;
a fleet that was in flight has its maps planned again (deterministically) and flies in
full, and only its missing episodes are written. The dataset keeps the config it was started with
(metadata/generation_config.yaml); a resume with a different config is refused, naming
the keys that differ (``generate.max_episodes``, ``generate.plan_workers`` and ``device``
may change).

Maps are planned ahead of the fleet in ``generate.plan_workers`` processes
(rapid_app.pipeline.planpool): while one fleet flies, the next fleets' maps are planned.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import replace
from pathlib import Path

from ..config import REMOVED_KEYS, Config, dump_yaml, to_dict
from ..dataset.schema import Schema
from ..dataset.writer import DatasetError, DatasetWriter, atomic_write_bytes, atomic_write_json
from .workplan import make_workplan

_MAY_CHANGE = ("generate.max_episodes", "device", "generate.out", "generate.plan_workers", "generate.spill_gb")


def schema_for(cfg: Config) -> Schema:
    g = cfg.generate
    return Schema(K=g.depth_history_k, M=g.motion_history_l, N=int(cfg.action.horizon_n_range[1]),
                  depth_size=cfg.sensor.output_size, bev_size=100, with_bev=g.log_bev,
                  imu_samples=int(round(cfg.sensor.imu_rate_hz / cfg.data.logging_hz)),
                  rgb_hw=(cfg.sensor.height, cfg.sensor.width) if g.log_rgb else (0, 0))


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
    # A key added since (e.g. generate.log_rgb) reads as its default in the old run: added
    # keys default to what the code did before them. A key removed since (it never acted)
    # is no difference.
    a = {**{k: v for k, v in _flat(to_dict(Config())).items() if k not in a}, **a}
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k) and k not in _MAY_CHANGE and k not in REMOVED_KEYS)
    if diff:
        shown = ", ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in diff[:6])
        raise DatasetError(f"{root} was generated with another config ({shown}{', ...' if len(diff) > 6 else ''}); "
                           f"resume with the same config or use another directory")


def fleet_groups(jobs, drones: int) -> list:
    """Consecutive map jobs (list of lists) whose episode slots (num_pairs x
    classes_per_pair each) add up to at most ``drones``; a job with more slots than that is
    a group of its own. From the work plan alone (no planning), so it is the same in every
    run of the same config, interrupted or not."""
    groups, used = [], 0
    for job in jobs:
        slots = job.num_pairs * job.classes_per_pair
        if not groups or used + slots > drones:
            groups.append([])
            used = 0
        groups[-1].append(job)
        used += slots
    return groups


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


def read_devices(root) -> list:
    """The device kinds (rapid_app.device.device_kind) that flew fleets into the dataset
    at ``root``, in the order they first did: metadata/devices.json, [] when it has none
    (a dataset from before it was kept)."""
    path = Path(root) / "metadata" / "devices.json"
    if not path.exists():
        return []
    try:
        kinds = json.loads(path.read_text())["devices"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise DatasetError(f"{path} is unreadable ({e})") from None
    if not (isinstance(kinds, list) and all(isinstance(k, str) for k in kinds)):
        raise DatasetError(f"{path}: 'devices' is not a list of device names")
    return kinds


def _record_device(writer, device: str, say) -> None:
    """Add this run's device kind to metadata/devices.json before it flies: episodes of one
    config and seed are the same only on one kind of device, and a resume or a part may run
    on another (a merge warns when its parts mix kinds)."""
    from ..device import device_kind

    kinds = read_devices(writer.root)
    kind = device_kind(device)
    if kind in kinds:
        return
    if kinds:
        say(f"generate: warning: this dataset's episodes so far were flown on {', '.join(kinds)}; this run flies on "
            f"{kind}: the same config gives the same episodes only on one kind of device (they differ in the last "
            f"bits, and a trajectory can then branch)")
    atomic_write_json(writer.meta_dir / "devices.json", {"devices": kinds + [kind]})


def generate(cfg: Config, *, device: str, out=None, log=print) -> dict:
    """Run the work plan of ``cfg`` into ``out`` (default cfg.generate.out); returns the
    dataset statistics. Ctrl-C or a kill leaves a consistent, resumable directory."""
    from .loop import fly
    from .planpool import MapPlanner

    g = cfg.generate
    root = Path(out or g.out)
    jobs = make_workplan(cfg, families=g.families or None)
    schema = schema_for(cfg)
    writer = DatasetWriter(root, schema, compression=g.compression, max_shard_bytes=int(g.max_shard_gb * 1e9),
                           episodes_per_shard=g.episodes_per_shard, min_duration_s=g.min_episode_s,
                           min_valid_ratio=g.min_valid_ratio)
    _check_same_config(root, cfg)
    # Scratch files of the fleet in flight (pipeline/spill.py); a killed run leaves its own.
    scratch = root / "scratch"
    shutil.rmtree(scratch, ignore_errors=True)
    spill = None if g.spill_gb < 0 else int(g.spill_gb * 1e9)

    def say(msg):
        log(msg)
        writer.log(msg)

    n_plan = len(jobs)
    groups = fleet_groups(jobs, g.drones)
    part = ""
    if g.part_count > 1:
        # Whole fleets, not maps: a fleet's composition fixes its drones' noise streams, so
        # the parts fly exactly the fleets one run would, and their merge is that run's data.
        groups = [grp for k, grp in enumerate(groups) if k % g.part_count == g.part_index]
        jobs = [job for grp in groups for job in grp]
        part = f" (part {g.part_index}/{g.part_count}: {len(groups)} of the plan's fleets)"
    say(f"generate: {len(jobs)} maps{part} on {device}; {len(writer.rows)} episodes committed, {len(writer.pending)} "
        f"staged, {len(writer.rejected)} rejected/skipped so far")
    progress = Progress(len(jobs), log)
    committed = len(writer.rows) + len(writer.pending)
    done0 = writer.done_ids | set(writer.rejected)
    todo = [k for k, grp in enumerate(groups) if not all(i in done0 for job in grp for i in job.episode_ids())]
    if todo:
        _record_device(writer, device, say)
    planner = MapPlanner(cfg, device, g.plan_workers)
    ahead = max(2 * planner.workers, 1)  # maps queued beyond the fleet in flight
    try:
        for k, group in enumerate(groups):
            if g.max_episodes and committed >= g.max_episodes:
                say(f"generate: reached generate.max_episodes = {g.max_episodes}")
                break
            done = writer.done_ids | set(writer.rejected)
            if all(i in done for job in group for i in job.episode_ids()):
                for _ in group:
                    progress.map_done(skipped=True)
                continue
            queued = [job for kk in todo if kk >= k for job in groups[kk]]
            planner.prefetch(queued[:len(group) + ahead])
            t0 = time.perf_counter()
            plans = []
            for plan in planner.plans(group):
                writer.add_scene(plan.scene.scene_id, plan.scene.registry_entry())
                for ep_id, reason in plan.skipped.items():
                    if ep_id not in done:
                        writer.reject(ep_id, reason)
                plans.append(plan)
            t1 = time.perf_counter()
            if len(plans) == 1:
                # One map with up to generate.drones slots, or more: its planned episodes cut
                # into fixed fleets (same in a resumed run, so the same noise is drawn).
                eps = plans[0].episodes
                fleets = [[replace(plans[0], episodes=eps[c:c + g.drones])] for c in range(0, len(eps), g.drones)]
            else:
                fleets = [plans]
            owner = {e.episode_id: j for j, p in enumerate(plans) for e in p.episodes}
            outcomes = [{} for _ in plans]
            for fleet in fleets:
                if all(e.episode_id in done for p in fleet for e in p.episodes):
                    continue
                for ep in fly(fleet, cfg, schema, device=device, progress=progress.tick, scratch=scratch,
                              spill_bytes=spill):
                    ep_id = ep.meta["episode_id"]
                    if ep_id in done:
                        continue  # finished before an interruption: flown again only to keep the fleet
                    if g.max_episodes and committed >= g.max_episodes:
                        continue  # over the budget: not written, so a later run flies this fleet again
                    ok, reason = writer.add(ep)
                    key = ep.meta["terminal_reason"] if ok else f"rejected:{reason}"
                    out = outcomes[owner[ep_id]]
                    out[key] = out.get(key, 0) + 1
                    committed += ok
                    progress.episode(ok and ep.meta["success"], ok)
                ep = None  # the last episode's maps would hold this fleet's scratch space while the next flies
            t2 = time.perf_counter()
            for plan, out in zip(plans, outcomes):
                progress.map_done()
                say(f"map {plan.job.index + 1}/{n_plan} {plan.job.family}/{plan.job.scene_seed}: "
                    f"{len(plan.episodes)} flown ({', '.join(f'{k} {v}' for k, v in sorted(out.items())) or 'none new'}), "
                    f"{len(plan.skipped)} skipped (no feasible class or a duplicate one); fleet of {len(plans)} map(s): plan (waited) {t1 - t0:.1f} s, "
                    f"fly {t2 - t1:.1f} s")
    except BaseException:
        # Interrupted or failed (Ctrl-C, full disk): no more writing. Staged episodes stay
        # staged; the next run shards them.
        progress.close()
        raise
    finally:
        planner.close()
        shutil.rmtree(scratch, ignore_errors=True)
    progress.close()
    writer.close()
    stats = writer.stats()
    say(f"generate: done: {stats['episodes']} episodes in {stats['shards']} shards, {stats['rejected']} "
        f"rejected/skipped -> {root}")
    return stats
