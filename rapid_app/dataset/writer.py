"""Crash-safe writer of the sharded dataset (spec 8.2, 8.3).

Directory (``root``)::

    metadata/dataset.json          schema parameters and compression (written first)
    metadata/global_index.parquet  one row per committed episode (8.2.2)
    metadata/scene_registry.json   scenes used (seed, family, hash, replay overrides)
    metadata/dataset_stats.json    totals, outcomes, QC rejections by reason
    metadata/rejected.jsonl        episodes QC rejected (id, reason): not regenerated on resume
    shards/{easy,medium,hard}/shard_{family}_d{lo}-{hi}_{id:04d}.h5
    staging/ep_{uuid}.h5           finished episodes not yet in a shard
    documentation/schema.yaml, documentation/generation_log.txt

Every file is written under ``*.tmp`` and renamed when complete (``os.replace``, atomic
on POSIX). A finished episode is first *staged* in its own small HDF5 file; staged
episodes of one (family, difficulty bucket) are copied into a shard once there are enough
of them (or at the end), then the index is rewritten, then the staged files go. A kill
at any point leaves only complete files, and reopening the directory recovers: ``*.tmp``
files are removed, shards missing from the index are indexed, staged episodes already in
a shard are deleted. So no finished episode is lost, none is duplicated, and the index
only ever names shards that exist.
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .qc import episode_qc
from .schema import (ABSORBING_REWARD, BUCKETS, EPISODE_FIELDS, OPTIONAL_PARAMETERS, QC_FLAGS, SCHEMA_VERSION, Schema,
                     bucket_of)

INDEX_COLUMNS = ("episode_id", "shard_path", "shard_offset", "scene_family", "scene_seed", "pair_id", "homotopy_id",
                 "success", "terminal_reason", "difficulty_score", "duration", "avg_speed", "has_moving_obstacles",
                 "wind_speed", "num_steps", "data_size_bytes")
COMPRESSIONS = ("lz4", "gzip", "none")
_SHARD_RE = re.compile(r"shard_(?P<family>[a-z_]+)_d(?P<lo>[0-9.]+)-(?P<hi>[0-9.]+)_(?P<sid>\d{4,})\.h5$")


class DatasetError(ValueError):
    """A dataset directory or file that cannot be used, with what is wrong."""


@dataclass
class Episode:
    """One episode: metadata (spec 8.1.1 keys, see schema.EPISODE_FIELDS) and step arrays
    (schema field name -> [T, ...] array)."""

    meta: dict
    steps: dict = field(default_factory=dict)


def compression_kwargs(name: str) -> dict:
    if name == "lz4":
        import hdf5plugin

        return dict(hdf5plugin.LZ4())
    if name == "gzip":
        return {"compression": "gzip", "compression_opts": 4}
    if name == "none":
        return {}
    raise DatasetError(f"compression {name!r} is not one of {', '.join(COMPRESSIONS)}")


def _fsync_file(path: Path):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path):
    try:
        _fsync_file(path)
    except OSError:  # some filesystems cannot fsync a directory; the rename is still atomic
        pass


def atomic_write_bytes(path: Path, data: bytes):
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def atomic_write_json(path: Path, obj):
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=True, default=_json_default) + "\n").encode())


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _attr_value(v):
    if isinstance(v, dict):
        return json.dumps(v, sort_keys=True, default=_json_default)
    if isinstance(v, bool):
        return np.bool_(v)
    if isinstance(v, (list, tuple)):
        return np.asarray(v)
    return v


# The config keys behind metadata/dataset.json's entries (named in a refused resume).
_SET_BY = {"K": " (generate.depth_history_k)", "M": " (generate.motion_history_l)", "N": " (action.horizon_n_range)",
           "depth_size": " (sensor.output_size)", "with_bev": " (generate.log_bev)",
           "imu_samples": " (sensor.imu_rate_hz / data.logging_hz)",
           "rgb_hw": " (generate.log_rgb, sensor.height x width)", "compression": " (generate.compression)"}


def write_episode_group(g, ep: Episode, schema: Schema, comp: dict):
    """Write one episode into HDF5 group ``g``: attributes + chunked step datasets."""
    for k, v in ep.meta.items():
        g.attrs[k] = _attr_value(v)
    fm = schema.field_map()
    for name, f in fm.items():
        a = np.ascontiguousarray(np.asarray(ep.steps[name]).astype(f.dtype, copy=False))
        step_bytes = max(1, a[0].nbytes if a.shape[0] else 1)
        # Chunks of about 1 MiB along time: whole steps stay together (temporal access).
        ct = int(max(1, min(a.shape[0], (1 << 20) // step_bytes)))
        g.create_dataset(name, data=a, chunks=(ct,) + f.shape, **comp)


def _storage_bytes(g) -> int:
    import h5py

    total = 0

    def visit(_, obj):
        nonlocal total
        if isinstance(obj, h5py.Dataset):
            total += obj.id.get_storage_size()

    g.visititems(visit)
    return int(total)


def read_meta(g) -> dict:
    """Episode metadata from a group's attributes (nested profiles parsed back)."""
    out = {}
    for k, v in g.attrs.items():
        typ = EPISODE_FIELDS.get(k, (None,))[0]
        if typ is dict and isinstance(v, str):
            v = json.loads(v)
        elif isinstance(v, np.bool_):
            v = bool(v)
        elif isinstance(v, np.integer):
            v = int(v)
        elif isinstance(v, np.floating):
            v = float(v)
        elif isinstance(v, np.ndarray):
            v = v.tolist()
        out[k] = v
    return out


def read_rejected(root) -> list[dict]:
    """The records of ROOT/metadata/rejected.jsonl, in order ([] without the file); a line
    torn by a kill is skipped (that episode is simply redone)."""
    path = Path(root) / "metadata" / "rejected.jsonl"
    out = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
    return out


def index_row(meta: dict, size: int) -> dict:
    row = {k: meta[k] for k in INDEX_COLUMNS if k in meta}
    row["data_size_bytes"] = int(size)
    return row


class DatasetWriter:
    """Commit episodes into a dataset directory; reopening the same directory resumes.

    schema: the step layout; compression lz4 (default, needs hdf5plugin to read), gzip
    (level 4, readable by any HDF5) or none; a shard closes at ``episodes_per_shard``
    episodes or ``max_shard_bytes`` (spec: <= 2 GB, ~100-200 episodes).
    ``done_ids``: episodes committed or staged; ``rejected``: id -> QC reason.
    """

    def __init__(self, root, schema: Schema, *, compression: str = "lz4", max_shard_bytes: int = 2 * 10**9,
                 episodes_per_shard: int = 150, min_duration_s: float = 5.0, min_valid_ratio: float = 0.95):
        self.root = Path(root)
        self.schema = schema
        self.compression = compression
        self.comp = compression_kwargs(compression)
        if not 1 <= int(episodes_per_shard) <= 100000:
            raise DatasetError(f"episodes_per_shard {episodes_per_shard!r} must be in [1, 100000]")
        if not 1 << 20 <= int(max_shard_bytes) <= 2 * 10**9:
            raise DatasetError(f"max_shard_bytes {max_shard_bytes!r} must be in [1 MiB, 2 GB]")
        self.episodes_per_shard = int(episodes_per_shard)
        self.max_shard_bytes = int(max_shard_bytes)
        self.min_duration_s = float(min_duration_s)
        self.min_valid_ratio = float(min_valid_ratio)
        self.rows: list[dict] = []
        self.pending: dict[str, dict] = {}  # staged episode id -> {path, family, bucket, size, row, seq}
        self.rejected: dict[str, str] = {}
        self.scenes: dict[str, dict] = {}
        self._open_dir()
        self._recover()

    # -- directory ----------------------------------------------------------------------
    @property
    def meta_dir(self) -> Path:
        return self.root / "metadata"

    def _open_dir(self):
        r = self.root
        if r.exists() and not r.is_dir():
            raise DatasetError(f"{r} exists and is not a directory")
        marker = self.meta_dir / "dataset.json"
        want = {"format": "rapid-expert-data", "schema_version": SCHEMA_VERSION, "compression": self.compression,
                **self.schema.as_dict()["parameters"]}
        if r.exists() and any(r.iterdir()) and not marker.exists():
            raise DatasetError(f"{r} is not empty and is not a RAPID dataset (no metadata/dataset.json): "
                               f"choose a new or empty directory")
        if marker.exists():
            try:
                have = json.loads(marker.read_text())
            except (OSError, ValueError) as e:
                raise DatasetError(f"{marker} is unreadable ({e})") from None
            diff = {k: (have.get(k), v) for k, v in want.items() if have.get(k) != v}
            diff.update({k: (have[k], None) for k in OPTIONAL_PARAMETERS if k in have and k not in want})
            if diff:
                items = ", ".join(f"{k}{_SET_BY.get(k, '')}: dataset has {a!r}, this run wants {b!r}"
                                  for k, (a, b) in diff.items())
                raise DatasetError(f"{r} was written with other settings ({items}); use another directory")
        for d in ("metadata", "staging", "documentation", *[f"shards/{b}" for b, _, _ in BUCKETS]):
            (r / d).mkdir(parents=True, exist_ok=True)
        if not marker.exists():
            atomic_write_json(marker, want)
            import yaml

            atomic_write_bytes(r / "documentation" / "schema.yaml",
                               yaml.safe_dump(self.schema.as_dict(), sort_keys=False).encode())

    def _recover(self):
        import h5py

        r = self.root
        for tmp in r.rglob("*.tmp"):  # incomplete writes of a killed run
            tmp.unlink()
        idx = self.meta_dir / "global_index.parquet"
        if idx.exists():
            import pyarrow.parquet as pq

            try:
                self.rows = pq.read_table(idx).to_pylist()
            except Exception as e:  # noqa: BLE001 (pyarrow raises several types)
                raise DatasetError(f"{idx} is not a readable Parquet index ({e})") from None
        indexed = {row["shard_path"] for row in self.rows}
        by_shard: dict = {}
        for row in self.rows:
            by_shard.setdefault(row["shard_path"], {})[int(row["shard_offset"])] = row["episode_id"]
        for p in sorted(indexed):
            if not (r / p).exists():
                raise DatasetError(f"the index names shard {p}, which does not exist in {r}")
            # A shard is only ever renamed into place complete; one that does not open or
            # disagrees with the index was damaged afterwards. Stop before writing anything.
            try:
                with h5py.File(r / p, "r") as f:
                    ids = [x.decode() for x in f["shard_metadata/episode_ids"][()]]
            except (OSError, KeyError) as e:
                raise DatasetError(f"shard {r / p} is corrupt ({e}); restore or delete it (and its index rows) "
                                   f"before resuming") from None
            if any(off >= len(ids) or ids[off] != ep for off, ep in by_shard[p].items()):
                raise DatasetError(f"shard {r / p} does not hold the episodes the index lists; restore it before "
                                   f"resuming")
        added = False
        for shard in sorted((r / "shards").glob("*/*.h5")):
            rel = shard.relative_to(r).as_posix()
            if rel in indexed:
                continue
            # Renamed into place before a kill, but not yet indexed: index it now.
            try:
                with h5py.File(shard, "r") as f:
                    for name, g in f["episodes"].items():
                        meta = read_meta(g)
                        row = index_row(meta, _storage_bytes(g))
                        row.update(shard_path=rel, shard_offset=int(g.attrs["shard_offset"]))
                        self.rows.append(row)
            except (OSError, KeyError) as e:
                raise DatasetError(f"shard {shard} is unreadable ({e})") from None
            added = True
        self.rows.sort(key=lambda row: (row["shard_path"], row["shard_offset"]))
        done = {row["episode_id"] for row in self.rows}
        for staged in sorted((r / "staging").glob("ep_*.h5")):
            ep_id = staged.stem[3:]
            if ep_id in done:
                staged.unlink()  # already copied into a shard before the kill
                continue
            try:
                with h5py.File(staged, "r") as f:
                    g = f[f"episodes/ep_{ep_id}"]
                    meta = read_meta(g)
                    size = _storage_bytes(g)
                    seq = int(f.attrs["seq"])
            except (OSError, KeyError) as e:
                raise DatasetError(f"staged episode {staged} is unreadable ({e})") from None
            self._add_pending(ep_id, staged, meta, size, seq)
        for d in read_rejected(r):
            self.rejected[d["episode_id"]] = d["reason"]
        reg = self.meta_dir / "scene_registry.json"
        if reg.exists():
            self.scenes = json.loads(reg.read_text()).get("scenes", {})
        if added:
            self._write_index()
            self.log("recovered shards that were not yet indexed")

    # -- bookkeeping --------------------------------------------------------------------
    @property
    def done_ids(self) -> set:
        return {row["episode_id"] for row in self.rows} | set(self.pending)

    def _add_pending(self, ep_id, path, meta, size, seq):
        name, lo, hi = bucket_of(meta["difficulty_score"])
        self.pending[ep_id] = {"path": Path(path), "family": meta["scene_family"], "bucket": (name, lo, hi),
                               "size": size, "row": index_row(meta, size), "seq": seq}

    def log(self, msg: str):
        line = f"{time.strftime('%Y-%m-%dT%H:%M:%S%z')} {msg}\n"
        with open(self.root / "documentation" / "generation_log.txt", "a") as f:
            f.write(line)

    def add_scene(self, key: str, entry: dict):
        """Record a scene in metadata/scene_registry.json, at once (atomically): a map whose
        episodes are all staged when a run is killed is not flown again, so its scene
        must already be registered."""
        if self.scenes.get(str(key)) != entry:
            self.scenes[str(key)] = entry
            atomic_write_json(self.meta_dir / "scene_registry.json", {"scenes": self.scenes})

    # -- episodes -----------------------------------------------------------------------
    def add(self, ep: Episode) -> tuple[bool, str]:
        """QC the episode (spec 9.2) and stage it, or record the rejection.

        Returns (committed, reason). A malformed episode (wrong fields or shapes) raises
        ValueError: that is a bug in the producer, not a QC outcome.
        """
        import h5py

        meta = dict(ep.meta)
        bad = sorted(k for k, v in ep.steps.items()
                     if np.asarray(v).dtype.kind == "f" and not np.isfinite(np.asarray(v)).all())
        if bad and "episode_id" in meta:
            # A diverged simulation is a QC outcome, not a producer bug: rejecting it keeps a
            # deterministic run from stopping at the same episode on every resume.
            self.reject(meta["episode_id"], f"non_finite:{bad[0]}", meta)
            return False, f"non_finite:{bad[0]}"
        T = self.schema.check_steps(ep.steps)
        missing = sorted(set(EPISODE_FIELDS) - set(meta))
        if missing:
            raise ValueError(f"episode metadata: missing {missing}")
        if meta["num_steps"] != T:
            raise ValueError(f"episode metadata: num_steps {meta['num_steps']} but the steps hold {T}")
        ep_id = meta["episode_id"]
        if ep_id in self.done_ids:
            raise ValueError(f"episode {ep_id} is already in the dataset")
        meta["absorbing_reward"] = ABSORBING_REWARD.get(meta["terminal_reason"], meta.get("absorbing_reward"))
        ok, reason = episode_qc(meta, ep.steps, min_duration_s=self.min_duration_s,
                                min_valid_ratio=self.min_valid_ratio)
        if not ok:
            self.reject(ep_id, reason, meta, steps=ep.steps)
            return False, reason
        path = self.root / "staging" / f"ep_{ep_id}.h5"
        tmp = path.with_name(path.name + ".tmp")
        seq = time.time_ns()
        try:
            with h5py.File(tmp, "w") as f:
                f.attrs["seq"] = seq
                g = f.create_group(f"episodes/ep_{ep_id}")
                write_episode_group(g, Episode(meta, ep.steps), self.schema, self.comp)
                size = _storage_bytes(g)
        except BaseException:
            tmp.unlink(missing_ok=True)  # a failed write (full disk) leaves nothing behind
            raise
        _fsync_file(tmp)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
        self._add_pending(ep_id, path, meta, size, seq)
        self.flush(final=False)
        return True, "valid"

    # Episode metadata copied into a QC rejection's line, so users can see what was lost.
    REJECT_DETAILS = ("scene_family", "scene_seed", "pair_id", "homotopy_id", "terminal_reason", "duration",
                      "num_steps", "valid_step_ratio", "distance_traveled")

    def reject(self, ep_id: str, reason: str, meta: dict | None = None, *, steps: dict | None = None):
        """Record that episode ``ep_id`` is not in the dataset and why (QC, or no plan):
        counted in the statistics and not attempted again on resume. ``meta``: the flown
        episode's metadata, whose REJECT_DETAILS join the line; ``steps``: its step
        fields, whose ``qc_flags`` (T, 5) give ``qc_fail_share``, each flag's share of
        failing steps (which check made the valid-step ratio low)."""
        if ep_id in self.done_ids:
            raise ValueError(f"episode {ep_id} is already in the dataset")
        self.rejected[ep_id] = reason
        rec = {"episode_id": ep_id, "reason": reason}
        for k in self.REJECT_DETAILS if meta else ():
            if k in meta:
                v = meta[k]
                rec[k] = v.item() if isinstance(v, np.generic) else v
        flags = None if steps is None else steps.get("qc_flags")  # (T, 5), checked by Schema.check_steps
        if flags is not None and len(flags):
            fail = 1.0 - np.asarray(flags, bool).mean(axis=0)
            rec["qc_fail_share"] = {name: round(float(fail[j]), 4) for j, name in enumerate(QC_FLAGS)}
        with open(self.meta_dir / "rejected.jsonl", "a") as f:
            f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def flush(self, *, final: bool = False):
        """Write shards from staged episodes: full shards only, or everything if ``final``."""
        groups: dict = {}
        for ep_id, p in sorted(self.pending.items(), key=lambda kv: kv[1]["seq"]):
            groups.setdefault((p["family"], p["bucket"]), []).append(ep_id)
        for (family, bucket), ids in groups.items():
            while ids:
                take, size = [], 0
                for i in ids:
                    s = self.pending[i]["size"]
                    if take and (len(take) >= self.episodes_per_shard or size + s > self.max_shard_bytes):
                        break
                    take.append(i)
                    size += s
                full = len(take) < len(ids) or len(take) >= self.episodes_per_shard or size >= self.max_shard_bytes
                if not (full or final):
                    break
                self._write_shard(family, bucket, take)
                ids = ids[len(take):]

    def _next_shard_id(self, family: str, bucket) -> int:
        name, lo, hi = bucket
        used = [-1]
        for p in (self.root / "shards" / name).glob(f"shard_{family}_d*.h5"):
            m = _SHARD_RE.match(p.name)
            if m and m["family"] == family:
                used.append(int(m["sid"]))
        return max(used) + 1

    def _write_shard(self, family: str, bucket, ids: list):
        name, lo, hi = bucket
        sid = self._next_shard_id(family, bucket)
        rel = f"shards/{name}/shard_{family}_d{lo:.1f}-{hi:.1f}_{sid:04d}.h5"
        path = self.root / rel
        tmp = path.with_name(path.name + ".tmp")
        rows = []
        try:
            self._copy_into_shard(tmp, ids, rel, rows)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        _fsync_file(tmp)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
        self.rows.extend(rows)
        self._write_index()
        for ep_id in ids:
            self.pending.pop(ep_id)["path"].unlink()
        self.log(f"wrote {rel}: {len(ids)} episodes")

    def _copy_into_shard(self, tmp, ids, rel, rows):
        import h5py

        with h5py.File(tmp, "w") as dst:
            eps = dst.create_group("episodes")
            steps = 0
            for off, ep_id in enumerate(ids):
                p = self.pending[ep_id]
                with h5py.File(p["path"], "r") as src:
                    src.copy(src[f"episodes/ep_{ep_id}"], eps, name=f"ep_{ep_id}")
                eps[f"ep_{ep_id}"].attrs["shard_offset"] = off
                row = dict(p["row"], shard_path=rel, shard_offset=off)
                rows.append(row)
                steps += int(row["num_steps"])
            sm = dst.create_group("shard_metadata")
            sm.attrs["creation_timestamp"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            sm.attrs["num_episodes"] = len(ids)
            sm.attrs["total_steps"] = steps
            sm.attrs["schema_version"] = SCHEMA_VERSION
            # Offset -> episode id, so a reader finds an episode by shard_offset directly.
            sm.create_dataset("episode_ids", data=np.array(ids, dtype=h5py.string_dtype()))

    def _write_index(self):
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols = {c: [row.get(c) for row in self.rows] for c in INDEX_COLUMNS}
        types = {"episode_id": pa.string(), "shard_path": pa.string(), "shard_offset": pa.int32(),
                 "scene_family": pa.string(), "scene_seed": pa.int64(), "pair_id": pa.int32(),
                 "homotopy_id": pa.int32(), "success": pa.bool_(), "terminal_reason": pa.string(),
                 "difficulty_score": pa.float32(), "duration": pa.float32(), "avg_speed": pa.float32(),
                 "has_moving_obstacles": pa.bool_(), "wind_speed": pa.float32(), "num_steps": pa.int32(),
                 "data_size_bytes": pa.int64()}
        table = pa.table({c: pa.array(cols[c], type=types[c]) for c in INDEX_COLUMNS})
        path = self.meta_dir / "global_index.parquet"
        tmp = path.with_name(path.name + ".tmp")
        pq.write_table(table, tmp)
        _fsync_file(tmp)
        os.replace(tmp, path)
        _fsync_dir(path.parent)
        self._write_stats()
        atomic_write_json(self.meta_dir / "scene_registry.json", {"scenes": self.scenes})

    def stats(self) -> dict:
        rows = self.rows
        n = len(rows)
        by = lambda key: {k: sum(1 for r in rows if r[key] == k) for k in sorted({r[key] for r in rows})}  # noqa: E731
        rej: dict = {}
        for reason in self.rejected.values():
            rej[reason] = rej.get(reason, 0) + 1
        return {
            "episodes": n,
            "successful": sum(1 for r in rows if r["success"]),
            "failure_share": (sum(1 for r in rows if not r["success"]) / n) if n else 0.0,
            "steps": sum(int(r["num_steps"]) for r in rows),
            "bytes": sum(int(r["data_size_bytes"]) for r in rows),
            "shards": len({r["shard_path"] for r in rows}),
            "by_family": by("scene_family"),
            "by_terminal_reason": by("terminal_reason"),
            "mean_duration_s": float(np.mean([r["duration"] for r in rows])) if n else 0.0,
            "mean_difficulty": float(np.mean([r["difficulty_score"] for r in rows])) if n else 0.0,
            "with_moving_obstacles": sum(1 for r in rows if r["has_moving_obstacles"]),
            "with_wind": sum(1 for r in rows if r["wind_speed"] > 0),
            "rejected": len(self.rejected),
            "rejected_by_reason": rej,
            "staged_not_sharded": len(self.pending),
        }

    def _write_stats(self):
        atomic_write_json(self.meta_dir / "dataset_stats.json", self.stats())

    def close(self):
        """Shard everything staged and write the final index and statistics."""
        self.flush(final=True)
        self._write_index()
