"""``rapid-app merge OUT PART...``: the datasets of ``generate --part K/N`` runs joined into
the one a single run of the same config writes (the same episodes, array for array; the
shards grouped per part).

The parts fly whole fleets of the one work plan (pipeline/run.py), so they share no
episode and their union is the single run's episodes. A merge checks that every part is
a finished dataset (nothing staged) of the same config but for its part, with distinct
parts of one N, and that no episode is in two parts; then it builds OUT in a temporary
directory beside it (the shards hard-linked where the file system allows, copied
otherwise: shards are never modified, so the parts may be deleted afterwards), checks
the result as a resumed run would (every shard opens and holds the episodes its index
rows name), and renames it into place: an interrupted merge leaves no OUT. OUT's config
is the parts' with the part reset to 0/1: ``generate`` on OUT with the unsplit config
resumes it (nothing left when every part was merged; the missing parts' fleets, flown
as the single run would, when some were not).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

from ..dataset.schema import OPTIONAL_PARAMETERS
from ..dataset.writer import (_SHARD_RE, DatasetError, DatasetWriter, atomic_write_bytes, atomic_write_json,
                              read_rejected)
from .run import _MAY_CHANGE, _flat, fleet_groups, read_devices, schema_for

_PART_KEYS = ("generate.part_index",)
# A part stopped by its own budget is no part of a single run: the budget must agree (0).
_COMPARED = ("generate.max_episodes",)


def _part_config(root: Path) -> dict:
    import yaml

    path = root / "metadata" / "generation_config.yaml"
    try:
        return yaml.safe_load(path.read_text()) or {}
    except OSError:
        raise DatasetError(f"{root} has no readable metadata/generation_config.yaml: not a generate run") from None
    except yaml.YAMLError as e:
        raise DatasetError(f"{path} is unreadable ({e})") from None


def _config_of(d: dict):
    """The Config of a stored config dict (a part's generation_config.yaml), or a
    DatasetError naming why this version cannot read it."""
    import tempfile

    import yaml

    from ..config import load_config

    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
        yaml.safe_dump(d, f, sort_keys=False)
    try:
        return load_config(f.name)
    except Exception as e:  # noqa: BLE001 (ConfigError, or a YAML this version cannot take)
        raise DatasetError(f"merge: the parts' config does not load ({e})") from None
    finally:
        os.unlink(f.name)


def merge(out, parts, *, log=print) -> dict:
    """Merge the part directories ``parts`` into the new directory ``out``; returns the
    merged dataset's statistics. Raises DatasetError naming what is wrong (nothing is
    written then)."""
    from ..config import REMOVED_KEYS
    from ..dataset.reader import Dataset

    out = Path(out)
    roots = [Path(p) for p in parts]
    if not roots:
        raise DatasetError("merge: no part directories given")
    if len({r.resolve() for r in roots}) != len(roots):
        raise DatasetError("merge: a part directory is given twice")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"merge: {out} exists and is not an empty directory; merge into a new one")
    for r in roots:
        a, b = out.resolve(), r.resolve()
        if a == b or a.is_relative_to(b) or b.is_relative_to(a):
            # inside a part, deleting the part (which the merge allows) deletes it, and
            # the part's resume would sweep its *.tmp files
            raise DatasetError(f"merge: {out} is {'one of' if a == b else 'inside or around'} the part {r}; merge "
                               f"into a directory of its own")
    cfgs, infos, dsets = [], [], []
    for r in roots:
        if not r.is_dir():
            raise DatasetError(f"merge: part {r} does not exist or is not a directory")
        cfgs.append(_part_config(r))
        dsets.append(Dataset(r))
        staged = sorted((r / "staging").glob("ep_*.h5"))
        if staged:
            raise DatasetError(f"merge: part {r} is not finished ({len(staged)} episodes staged, not yet in shards): "
                               f"run its generate command again to finish it")
        infos.append(json.loads((r / "metadata" / "dataset.json").read_text()))
    ignore = (set(_MAY_CHANGE) - set(_COMPARED)) | set(REMOVED_KEYS) | set(_PART_KEYS)
    base = {k: v for k, v in _flat(cfgs[0]).items() if k not in ignore}
    for r, c, info in zip(roots[1:], cfgs[1:], infos[1:]):
        flat = {k: v for k, v in _flat(c).items() if k not in ignore}
        diff = sorted(k for k in set(base) | set(flat) if base.get(k) != flat.get(k))
        if diff:
            shown = ", ".join(f"{k}: {base.get(k)!r} vs {flat.get(k)!r}" for k in diff[:6])
            raise DatasetError(f"merge: {r} was generated with another config than {roots[0]} ({shown}); only "
                               f"parts of one run can be merged")
        if info != infos[0]:
            raise DatasetError(f"merge: {r} has other dataset settings than {roots[0]} ({info} vs {infos[0]})")
    idx = [int(_flat(c).get("generate.part_index", 0)) for c in cfgs]
    n = int(_flat(cfgs[0]).get("generate.part_count", 1))
    budget = int(_flat(cfgs[0]).get("generate.max_episodes", 0) or 0)
    if budget:
        raise DatasetError(f"merge: the parts ran with generate.max_episodes = {budget}, each its own budget over "
                           f"its first fleets: together they are no single run's episodes; merge parts run without "
                           f"a budget (generate on the merged directory can apply one)")
    if len(set(idx)) != len(idx):
        raise DatasetError(f"merge: two directories are the same part ({sorted(idx)} of {n})")
    seen: dict = {}
    for r, d in zip(roots, dsets):
        for row in d.rows:
            if row["episode_id"] in seen:
                raise DatasetError(f"merge: episode {row['episode_id']} is in both {seen[row['episode_id']]} and {r}")
            seen[row["episode_id"]] = r
    kinds = []
    for r in roots:
        kinds += [k for k in read_devices(r) if k not in kinds]
    mixed = (f"warning: the parts were flown on {len(kinds)} kinds of device ({'; '.join(kinds)}): the merge holds "
             f"the same episodes as a single run, but their arrays are those of the device each part ran on"
             if len(kinds) > 1 else "")
    missing = sorted(set(range(n)) - set(idx))
    incomplete = _incomplete_parts(cfgs[0], roots, dsets, idx, n)
    # The merged config: the parts' own (every key, as generate stored it), unsplit.
    merged_cfg = dict(cfgs[0])
    merged_cfg.setdefault("generate", {})
    merged_cfg["generate"] = dict(merged_cfg["generate"], part_index=0, part_count=1, out=str(out))
    import yaml

    cfg = _config_of(merged_cfg)
    tmp_path = out.parent / f".{out.name}.merge-tmp"
    shutil.rmtree(tmp_path, ignore_errors=True)  # a merge killed before
    try:
        g = cfg.generate
        w = DatasetWriter(tmp_path, schema_for(cfg), compression=infos[0]["compression"],
                          max_shard_bytes=int(g.max_shard_gb * 1e9), episodes_per_shard=g.episodes_per_shard,
                          min_duration_s=g.min_episode_s, min_valid_ratio=g.min_valid_ratio)
        params = w.schema.as_dict()["parameters"]
        extra = [k for k in OPTIONAL_PARAMETERS if k in infos[0] and k not in params]
        if params != {k: infos[0].get(k) for k in params} or extra:
            raise DatasetError(f"merge: the parts' schema {infos[0]} does not follow from their config")
        atomic_write_bytes(tmp_path / "metadata" / "generation_config.yaml",
                           yaml.safe_dump(merged_cfg, sort_keys=False).encode())
        rejected_lines = []
        logs = []
        for r, d, k in sorted(zip(roots, dsets, idx), key=lambda t: t[2]):
            by_shard: dict = {}
            for row in d.rows:
                by_shard.setdefault(row["shard_path"], []).append(row)
            for rel in sorted(by_shard):
                m = _SHARD_RE.search(rel)
                bucket_name = rel.split("/")[1]
                if m is None:
                    raise DatasetError(f"merge: {r / rel} is not named as generate names shards")
                bucket = (bucket_name, float(m["lo"]), float(m["hi"]))
                sid = w._next_shard_id(m["family"], bucket)
                new = f"shards/{bucket_name}/shard_{m['family']}_d{m['lo']}-{m['hi']}_{sid:04d}.h5"
                dst = tmp_path / new
                if not (r / rel).exists():
                    raise DatasetError(f"merge: the index of {r} names shard {rel}, which does not exist")
                try:
                    os.link(r / rel, dst)
                except OSError as e:
                    if e.errno not in (errno.EXDEV, errno.EPERM, errno.EMLINK, errno.ENOTSUP, errno.EACCES):
                        raise
                    # another file system (or no links there): a copy, renamed into place complete
                    part = dst.with_name(dst.name + ".tmp")
                    shutil.copyfile(r / rel, part)
                    os.replace(part, dst)
                w.rows.extend(dict(row, shard_path=new) for row in by_shard[rel])
            w.scenes.update(json.loads((r / "metadata" / "scene_registry.json").read_text()).get("scenes", {})
                            if (r / "metadata" / "scene_registry.json").exists() else {})
            for rec in read_rejected(r):
                if rec["episode_id"] not in w.rejected:
                    w.rejected[rec["episode_id"]] = rec["reason"]
                    rejected_lines.append(json.dumps(rec))
            lg = r / "documentation" / "generation_log.txt"
            logs.append(f"==== part {k}/{n}: {r} ====\n" + (lg.read_text() if lg.exists() else ""))
        if kinds:
            atomic_write_json(tmp_path / "metadata" / "devices.json", {"devices": kinds})
        if rejected_lines:
            atomic_write_bytes(tmp_path / "metadata" / "rejected.jsonl", ("\n".join(rejected_lines) + "\n").encode())
        atomic_write_bytes(tmp_path / "documentation" / "generation_log.txt", "".join(logs).encode())
        w.rows.sort(key=lambda row: (row["shard_path"], row["shard_offset"]))
        w._write_index()
        w.log(f"merged parts {sorted(idx)} of {n} from {', '.join(str(r) for r in roots)}"
              + (f"; parts {missing} not merged" if missing else "")
              + (f"; parts {incomplete} unfinished" if incomplete else "")
              + ("; generate with the unsplit config flies what is missing" if missing or incomplete else ""))
        if mixed:
            w.log(f"merge: {mixed}")
        # As a resumed run would: every shard opens and holds what the index says.
        stats = DatasetWriter(tmp_path, w.schema, compression=w.compression).stats()
        if stats["episodes"] != len(seen):
            raise DatasetError(f"merge: {stats['episodes']} episodes indexed, the parts hold {len(seen)}")
        if out.exists():
            out.rmdir()
        os.replace(tmp_path, out)
    except BaseException:
        shutil.rmtree(tmp_path, ignore_errors=True)
        raise
    if mixed:
        log(f"merge: {mixed}")
    log(f"merge: {stats['episodes']} episodes in {stats['shards']} shards from parts {sorted(idx)} of {n} -> {out}"
        + (f" (parts {missing} missing)" if missing else "")
        + (f" (parts {incomplete} unfinished: killed runs)" if incomplete else "")
        + (f"; generate on {out} with the unsplit config flies what is missing" if missing or incomplete else ""))
    return stats


def _incomplete_parts(cfg_dict: dict, roots, dsets, idx, n) -> list:
    """Part indices whose fleets (the work plan's, as generate groups it) hold an episode
    that is neither in the part nor rejected there: a part killed between fleets leaves
    nothing staged and looks finished otherwise."""
    from .workplan import make_workplan

    cfg = _config_of(cfg_dict)
    g = cfg.generate
    groups = fleet_groups(make_workplan(cfg, families=g.families or None), g.drones)
    out = []
    for r, d, k in zip(roots, dsets, idx):
        have = {row["episode_id"] for row in d.rows} | {rec["episode_id"] for rec in read_rejected(r)}
        want = {e for j, grp in enumerate(groups) if j % n == k for job in grp for e in job.episode_ids()}
        if want - have:
            out.append(k)
    return sorted(out)
