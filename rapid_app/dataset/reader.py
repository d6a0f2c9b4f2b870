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
                             with_bev=p["with_bev"], imu_samples=p.get("imu_samples", 0),
                             rgb_hw=tuple(p.get("rgb_hw", (0, 0))))

    def __len__(self):
        return len(self.rows)

    def query(self, *, family=None, success=None, terminal_reason=None, difficulty=None) -> list[dict]:
        """Index rows matching the filters: family and terminal_reason a name or a
        collection of names; difficulty (lo, hi) with lo <= d < hi, closed at 1 (scores
        are clipped to [0, 1] and the hard bucket is [0.6, 1.0])."""
        fams = None if family is None else ({family} if isinstance(family, str) else set(family))
        reasons = None if terminal_reason is None else (
            {terminal_reason} if isinstance(terminal_reason, str) else set(terminal_reason))
        out = []
        for r in self.rows:
            if fams is not None and r["scene_family"] not in fams:
                continue
            if success is not None and bool(r["success"]) != bool(success):
                continue
            if reasons is not None and r["terminal_reason"] not in reasons:
                continue
            if difficulty is not None:
                d, (lo, hi) = r["difficulty_score"], difficulty
                if not (lo <= d < hi or d == hi == 1.0):
                    continue
            out.append(r)
        return out

    def load(self, episode_id: str, *, fields=None) -> Episode:
        if episode_id not in self._by_id:
            raise DatasetError(f"episode {episode_id} is not in {self.root}")
        r = self._by_id[episode_id]
        return load_episode(self.root / r["shard_path"], r["shard_offset"], fields=fields)

    def check_shards(self) -> list[str]:
        """The cheap, read-only check (``rapid-app info``): every indexed shard exists,
        opens and holds the episodes its index rows name at their offsets; shards on disk
        that the index lacks and episodes still staged are named too (a run that was
        interrupted: running it again finishes them). Returns a list of problems."""
        import h5py

        try:
            import hdf5plugin  # noqa: F401
        except ImportError:
            pass
        problems = []
        by_shard: dict = {}
        for r in self.rows:
            by_shard.setdefault(r["shard_path"], {})[int(r["shard_offset"])] = r["episode_id"]
        for rel in sorted(by_shard):
            path = self.root / rel
            if not path.exists():
                problems.append(f"{rel}: named by the index, missing on disk")
                continue
            try:
                with h5py.File(path, "r") as f:
                    ids = [x.decode() for x in f["shard_metadata/episode_ids"][()]]
                    bad = [ep for off, ep in by_shard[rel].items()
                           if off >= len(ids) or ids[off] != ep or f"ep_{ep}" not in f["episodes"]]
            except (OSError, KeyError) as e:
                problems.append(f"{rel}: unreadable ({e})")
                continue
            if bad:
                problems.append(f"{rel}: does not hold {len(bad)} of the episodes the index lists there")
        on_disk = {p.relative_to(self.root).as_posix() for p in (self.root / "shards").glob("*/*.h5")}
        for rel in sorted(on_disk - set(by_shard)):
            problems.append(f"{rel}: on disk but not in the index (an interrupted run: running it again indexes it)")
        staged = len(list((self.root / "staging").glob("ep_*.h5"))) if (self.root / "staging").is_dir() else 0
        if staged:
            problems.append(f"{staged} episodes staged, not yet in shards (an interrupted run: running it again "
                            f"shards them)")
        return problems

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

