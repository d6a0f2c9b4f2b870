"""Reading the dataset: needs only h5py, hdf5plugin (for LZ4 shards) and pyarrow.

    ds = open_dataset("rapid_v2_dataset")
    rows = ds.query(success=True, difficulty=(0.3, 0.6))
    ep = ds.load(rows[0]["episode_id"])   # Episode(meta, steps), one episode read lazily
"""

from __future__ import annotations

import json
from pathlib import Path

from .schema import Schema
from .writer import INDEX_COLUMNS, DatasetError, Episode, read_meta


def load_episode(shard_path, shard_offset: int, *, fields=None) -> Episode:
    """One episode from a shard by its offset (spec 8.2.2's query example).

    fields: optional list of step field names to read (default all)."""
    import h5py

    try:
        import hdf5plugin  # noqa: F401  (registers the LZ4 filter)
    except ImportError:  # gzip shards read without it
        pass
    path = Path(shard_path)
    try:
        with h5py.File(path, "r") as f:
            ids = f["shard_metadata/episode_ids"]
            if not 0 <= int(shard_offset) < len(ids):
                raise DatasetError(f"{path}: shard_offset {shard_offset} out of range (0..{len(ids) - 1})")
            ep_id = ids[int(shard_offset)].decode()
            g = f[f"episodes/ep_{ep_id}"]
            meta = read_meta(g)
            steps = {}

            def visit(name, obj):
                if isinstance(obj, h5py.Dataset) and (fields is None or name in fields):
                    steps[name] = obj[()]

            g.visititems(visit)
    except OSError as e:
        raise DatasetError(f"{path} is not a readable HDF5 shard ({e})") from None
    except KeyError as e:
        raise DatasetError(f"{path} is not a RAPID shard (missing {e})") from None
    return Episode(meta, steps)


class Dataset:
    """A dataset directory opened for reading: the Parquet index in memory, episodes on demand."""

    def __init__(self, root):
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root} does not exist or is not a directory")
        marker = self.root / "metadata" / "dataset.json"
        idx = self.root / "metadata" / "global_index.parquet"
        if not marker.exists():
            raise DatasetError(f"{self.root} is not a RAPID dataset (no metadata/dataset.json)")
        if not idx.exists():
            raise DatasetError(f"{self.root} has no episodes yet (no metadata/global_index.parquet)")
        import pyarrow.parquet as pq

        try:
            self.info = json.loads(marker.read_text())
            table = pq.read_table(idx)
        except Exception as e:  # noqa: BLE001 (pyarrow raises several types)
            raise DatasetError(f"{self.root}: unreadable metadata ({e})") from None
        missing = [c for c in INDEX_COLUMNS if c not in table.column_names]
        if missing:
            raise DatasetError(f"{idx} lacks index columns {missing}")
        self.index = table
        self.rows = table.to_pylist()
        self._by_id = {r["episode_id"]: r for r in self.rows}
        p = self.info
        self.schema = Schema(K=p["K"], M=p["M"], N=p["N"], depth_size=p["depth_size"], bev_size=p["bev_size"],
                             with_bev=p["with_bev"])

    def __len__(self):
        return len(self.rows)

    def query(self, *, family=None, success=None, terminal_reason=None, difficulty=None) -> list[dict]:
        """Index rows matching the filters (difficulty: (lo, hi) with lo <= d < hi)."""
        out = []
        for r in self.rows:
            if family is not None and r["scene_family"] != family:
                continue
            if success is not None and bool(r["success"]) != bool(success):
                continue
            if terminal_reason is not None and r["terminal_reason"] != terminal_reason:
                continue
            if difficulty is not None and not difficulty[0] <= r["difficulty_score"] < difficulty[1]:
                continue
            out.append(r)
        return out

    def load(self, episode_id: str, *, fields=None) -> Episode:
        if episode_id not in self._by_id:
            raise DatasetError(f"episode {episode_id} is not in {self.root}")
        r = self._by_id[episode_id]
        return load_episode(self.root / r["shard_path"], r["shard_offset"], fields=fields)

    def verify(self) -> list[str]:
        """Check every indexed episode against the schema; returns a list of problems."""
        problems = []
        for r in self.rows:
            try:
                ep = self.load(r["episode_id"])
                T = self.schema.check_steps(ep.steps)
                if T != r["num_steps"] or ep.meta["episode_id"] != r["episode_id"]:
                    problems.append(f"{r['episode_id']}: index and shard disagree")
            except (DatasetError, ValueError) as e:
                problems.append(f"{r['episode_id']}: {e}")
        return problems


def open_dataset(root) -> Dataset:
    return Dataset(root)

