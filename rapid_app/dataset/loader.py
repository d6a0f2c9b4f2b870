"""Training samples from a RAPID dataset (spec 8.7): state-action pairs for a PyTorch
DataLoader, read straight from the shards.

    from torch.utils.data import DataLoader
    from rapid_app.dataset.loader import RAPIDv2Dataset

    ds = RAPIDv2Dataset("rapid_v2_dataset", difficulty_range=(0.3, 0.6))  # a curriculum stage
    loader = DataLoader(ds, batch_size=128, num_workers=8, shuffle=True, pin_memory=True)
    for depth_seq, odom, history, esdf, goal, action, terminal in loader:
        ...

A map-style dataset (``len``, ``[i]``) of numpy arrays: torch's default collate makes the
batches, and this module needs no torch (nor does anything else of the package). A
sample is one logged step t of one episode (:class:`Step`, the state of spec Table 5,
the action of section 6, the terminal flags of 8.4); frames and units are those of
docs/dataset-format.md:

- depth_seq (K, S, S) float32: the K depth frames (m, 0 = no return), oldest first,
  aligned to the body frame at t;
- odom (7,) float32: body velocity (m/s, body FLU) then attitude [w, x, y, z] (body to
  world), the VIO estimate the policy sees;
- history (L, 9) float32: the normalised motion history (eqs. 20-23);
- esdf (B, B) float32: the BEV of the local ESDF (m), (0, 0) when not logged;
- goal (3,) float32: goal minus position (m, world);
- action: {"delta_r" (N,) m, "delta_psi" (N,) rad (zero beyond num_valid),
  "waypoints" (N, 3) m (heading frame at t), "num_valid" int64, "valid" bool};
- terminal: {"done" bool (the last step only), "type" int64 (index into
  TERMINAL_TYPES), "reward" float32 (the episode's absorbing reward on its last step,
  0 before)}.

With ``window`` W > 1 a sample is W consecutive steps of one episode, every field
with a leading (W,) axis (``RAPIDv2Dataset``).

Steps are numbered episode after episode in index order (filters first), so an index
maps to (episode, t) by a binary search over the episodes' step counts. Each process
opens the shards it reads on first use and keeps them open (a DataLoader worker opens
its own: an HDF5 handle must not cross a fork).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .reader import Dataset
from .writer import DatasetError

_FIELDS = ("depth_seq", "odom/velocity_body", "odom/quaternion", "delta_history", "goal_vector",
           "action/delta_r", "action/delta_psi", "action/waypoints", "action/num_valid", "action/valid",
           "terminal_flags", "terminal_type")


MAX_OPEN = 64  # shards a process keeps open (the least recently read is closed first)
MAX_EPISODES = 64  # episodes whose field handles (and so chunk caches) a process keeps
CHUNK_CACHE = 2 << 20  # bytes of chunk cache a field (h5py sets it per dataset)


class Step(NamedTuple):
    """One training sample (module docstring): unpacks as spec 8.7's batch."""

    depth_seq: np.ndarray
    odom: np.ndarray
    history: np.ndarray
    esdf: np.ndarray
    goal: np.ndarray
    action: dict
    terminal: dict


class DepthAugment(NamedTuple):
    """Per-sample perturbation of the depth frames (``augment=True``), on top of the
    simulated sensor: each frame gets Gaussian noise of sigma0 + k_d d m at depth d with
    sigma0 ~ U(sigma0) and loses a share ~ U(dropout) of its returns (set to 0, the
    dataset's no-return value), the per-frame ranges of spec Table 14. Depths stay in
    [0, max_range]."""

    sigma0: tuple = (0.02, 0.05)
    k_d: float = 0.001
    dropout: tuple = (0.0, 0.1)
    max_range: float = 10.0


def _check_range(name, r):
    if r is None:
        return None
    try:
        lo, hi = (float(x) for x in r)
    except (TypeError, ValueError):
        raise DatasetError(f"{name}: expected (lo, hi), got {r!r}") from None
    if not lo <= hi:
        raise DatasetError(f"{name}: lo {lo} > hi {hi}")
    return lo, hi


class RAPIDv2Dataset:
    """Steps of the episodes of a dataset directory that pass the filters (module
    docstring), as :class:`Step` samples.

    root: the dataset directory (or give spec 8.7's ``index_path``,
    DATASET/metadata/global_index.parquet; ``shard_dir``, DATASET/shards, is then
    optional and only checked). Filters on the index: ``difficulty_range`` (lo, hi) with
    lo <= score < hi, ``families`` (names), ``success`` (bool), ``terminal_reasons``.
    ``qc_only``: only steps whose five QC flags (Table 9) all pass and whose action
    passed the gate; it reads each selected episode's flags once here. ``augment``:
    False, True (:class:`DepthAugment` defaults) or a DepthAugment; the noise of sample
    i is drawn from (seed, epoch, i), so it is the same in any worker and changes with
    :meth:`set_epoch`.

    ``window`` W > 1: a sample is W consecutive steps t..t + W - 1 of one episode (every
    field gains a leading (W,) axis; windows never cross episodes, an episode shorter
    than W gives none; with ``qc_only`` every step of the window passes), a window
    starting every ``stride`` steps (default 1): the trajectory segments of sequence
    models and of IRL on transitions (window 2: (s_t, a_t, s_t+1))."""

    def __init__(self, root=None, *, shard_dir=None, index_path=None, difficulty_range=None, families=None,
                 success=None, terminal_reasons=None, qc_only: bool = False, augment=False, seed: int = 0,
                 window: int = 1, stride: int = 1):
        if root is None:
            if index_path is None:
                raise DatasetError("RAPIDv2Dataset: give the dataset directory (root) or index_path")
            ip = Path(index_path)
            if ip.parent.name != "metadata":
                raise DatasetError(f"RAPIDv2Dataset: index_path {ip} is not DATASET/metadata/global_index.parquet")
            root = ip.parent.parent
        self.ds = Dataset(root)
        self.root = self.ds.root
        if shard_dir is not None and Path(shard_dir).resolve() != (self.root / "shards").resolve():
            raise DatasetError(f"RAPIDv2Dataset: shard_dir {shard_dir} is not {self.root / 'shards'} (the index's "
                               f"shard paths are relative to the dataset directory)")
        self.difficulty_range = _check_range("difficulty_range", difficulty_range)
        fams = None if families is None else ({families} if isinstance(families, str) else set(families))
        reasons = None if terminal_reasons is None else (
            {terminal_reasons} if isinstance(terminal_reasons, str) else set(terminal_reasons))
        from ..config import FAMILIES
        from .schema import TERMINAL_TYPES

        if fams is not None and fams - set(FAMILIES):
            raise DatasetError(f"RAPIDv2Dataset: unknown families {sorted(fams - set(FAMILIES))}; families: "
                               f"{', '.join(FAMILIES)}")
        if reasons is not None and reasons - set(TERMINAL_TYPES[1:]):
            raise DatasetError(f"RAPIDv2Dataset: unknown terminal reasons {sorted(reasons - set(TERMINAL_TYPES[1:]))}; "
                               f"reasons: {', '.join(TERMINAL_TYPES[1:])}")
        if success is not None and not isinstance(success, (bool, np.bool_)):
            raise DatasetError(f"RAPIDv2Dataset: success must be True, False or None, got {success!r}")
        rows = self.ds.query(family=fams, success=success, terminal_reason=reasons, difficulty=self.difficulty_range)
        self.rows = rows
        if not rows:
            raise DatasetError(f"RAPIDv2Dataset: no episode of {self.root} matches the filters (difficulty_range "
                               f"{self.difficulty_range}, families {families}, success {success}, terminal_reasons "
                               f"{terminal_reasons})")
        self.schema = self.ds.schema
        if augment is True:
            augment = DepthAugment()
        if augment is not False and augment is not None and not isinstance(augment, DepthAugment):
            raise DatasetError(f"RAPIDv2Dataset: augment must be a bool or a DepthAugment, got {augment!r}")
        self.augment = augment or None
        if self.augment is not None:
            _check_range("DepthAugment.sigma0", self.augment.sigma0)
            lo, hi = _check_range("DepthAugment.dropout", self.augment.dropout)
            if not 0.0 <= lo <= hi <= 1.0:
                raise DatasetError(f"DepthAugment.dropout: {self.augment.dropout!r} is not within [0, 1]")
        if int(seed) < 0:
            raise DatasetError(f"RAPIDv2Dataset: seed {seed!r} must be >= 0")
        self.seed = int(seed)
        # The epoch in shared memory: worker processes made from this dataset (forked, or
        # spawned with it as an argument, as a DataLoader's are) read the value the parent
        # sets, persistent workers included. Pickled any other way it is a plain int.
        self._epoch = mp.RawValue("q", 0)
        if not (isinstance(window, (int, np.integer)) and window >= 1):
            raise DatasetError(f"RAPIDv2Dataset: window {window!r} must be an integer >= 1")
        if not (isinstance(stride, (int, np.integer)) and stride >= 1):
            raise DatasetError(f"RAPIDv2Dataset: stride {stride!r} must be an integer >= 1")
        self.window, self.stride = int(window), int(stride)
        self._files, self._datasets = {}, {}
        self._pid = None
        # The first step of every sample, per episode: None where they are simply
        # 0, stride, 2 stride, ... (no QC selection), else an index array.
        self._steps = None
        W = self.window
        if qc_only:
            self._steps = [self._good_starts(r) for r in rows]
            counts = np.array([len(s) for s in self._steps], np.int64)
            self.close()  # the scan's handles: workers open their own
        else:
            counts = np.array([max(0, (int(r["num_steps"]) - W) // self.stride + 1) for r in rows], np.int64)
        self._ends = np.cumsum(counts)

    # ---- index -------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self._ends[-1]) if len(self._ends) else 0

    def locate(self, i: int) -> tuple[int, int]:
        """(row of ``self.rows``, step t of that episode) of sample i (its first step)."""
        n = len(self)
        i = int(i)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"sample {i} out of range (0..{n - 1})")
        e = int(np.searchsorted(self._ends, i, side="right"))
        k = i - (int(self._ends[e - 1]) if e else 0)
        t = int(self._steps[e][k]) if self._steps is not None else k * self.stride
        return e, t

    def balance_weights(self, by: str = "tier", target: dict | None = None) -> np.ndarray:
        """(len,) float64 weights, summing to 1, for torch's WeightedRandomSampler: samples
        drawn with spec 9.3.1's balance instead of the dataset's own mix. ``by="tier"``:
        the difficulty tiers of Table 10 in ``target``'s shares (default easy 0.2, medium
        0.4, hard 0.4); ``by="family"``: the families of ``target`` (default: the families
        present, equal shares). Within a group every sample weighs the same (so long
        episodes are not favoured over short ones beyond their steps); a group of the
        target with no sample gives its share to the others, and a sample outside the
        target weighs 0."""
        from ..config import DIFFICULTY

        if by not in ("tier", "family"):
            raise DatasetError(f"balance_weights: by={by!r} is not 'tier' or 'family'")
        if by == "tier":
            key = [DIFFICULTY[r["scene_family"]] for r in self.rows]
            target = {"easy": 0.2, "medium": 0.4, "hard": 0.4} if target is None else dict(target)
        else:
            key = [r["scene_family"] for r in self.rows]
            target = {f: 1.0 for f in sorted(set(key))} if target is None else dict(target)
        if any(not (float(v) >= 0.0) for v in target.values()) or not sum(target.values()) > 0:
            raise DatasetError(f"balance_weights: target {target} needs non-negative shares with a positive sum")
        counts = np.diff(np.concatenate([[0], self._ends]))
        group = np.repeat(np.array(key, dtype=object), counts)
        w = np.zeros(len(self))
        present = {g: int((group == g).sum()) for g in target}
        mass = sum(float(target[g]) for g, c in present.items() if c)
        if mass <= 0:
            raise DatasetError(f"balance_weights: no sample is in any group of {sorted(target)}")
        for g, c in present.items():
            if c:
                w[group == g] = float(target[g]) / mass / c
        return w

    @property
    def epoch(self) -> int:
        e = self._epoch
        return e if isinstance(e, int) else int(e.value)

    def set_epoch(self, epoch: int) -> None:
        """The augmentation's draws depend on the epoch: call it before each
        ``iter(loader)``. Workers share it with the dataset they were made from, so a
        DataLoader's ``persistent_workers=True`` sees it too (its workers start on an
        epoch's samples only at ``iter(loader)``)."""
        if not (isinstance(epoch, (int, np.integer)) and epoch >= 0):
            raise DatasetError(f"RAPIDv2Dataset.set_epoch: epoch {epoch!r} must be an integer >= 0")
        if isinstance(self._epoch, int):
            self._epoch = int(epoch)
        else:
            self._epoch.value = int(epoch)

    # ---- reading -----------------------------------------------------------------------
    def _group(self, row):
        import h5py

        try:
            import hdf5plugin  # noqa: F401  (registers the LZ4 filter)
        except ImportError:  # gzip shards read without it
            pass
        if self._pid != os.getpid():  # a forked worker: the parent's handles are not ours
            self._files, self._datasets, self._pid = {}, {}, os.getpid()
        path = self.root / row["shard_path"]
        f = self._files.pop(path, None)
        if f is None:
            try:
                # A chunk cache that holds a whole chunk of a field (the writer's are ~1 MiB
                # along time): with h5py's 1 MiB default none fits, and each step read
                # decompressed its chunks again (4x slower sequential reads). h5py keeps
                # it per field, so the episodes kept (MAX_EPISODES) bound the memory: a
                # few MiB an episode read, ~200 MiB a process at most.
                if len(self._files) >= MAX_OPEN:
                    old = next(iter(self._files))  # least recently read
                    self._datasets = {k: v for k, v in self._datasets.items() if k[0] != old}
                    self._files.pop(old).close()
                f = h5py.File(path, "r", rdcc_nbytes=CHUNK_CACHE, rdcc_nslots=521)
            except OSError as e:
                raise DatasetError(f"{path} is not a readable HDF5 shard ({e})") from None
        self._files[path] = f  # (re)inserted last: the dicts are LRU orders
        key = (path, row["episode_id"])
        ds = self._datasets.pop(key, None)
        if ds is not None:
            self._datasets[key] = ds
        else:
            try:
                g = f[f"episodes/ep_{row['episode_id']}"]
                names = _FIELDS + (("local_esdf_bev",) if self.schema.with_bev else ())
                ds = {name: g[name] for name in names + ("qc_flags",)}
                ds[".reward"] = float(g.attrs["absorbing_reward"])
            except KeyError as err:
                raise DatasetError(f"{path}: episode {row['episode_id']} is missing or lacks {err} (index and "
                                   f"shard disagree)") from None
            if len(self._datasets) >= MAX_EPISODES:  # the handles of the episodes read last
                self._datasets.pop(next(iter(self._datasets)))
            self._datasets[key] = ds
        return ds

    def _good_starts(self, row) -> np.ndarray:
        g = self._group(row)
        good = g["qc_flags"][()].all(axis=1) & g["action/valid"][()]
        W = self.window
        if len(good) < W:
            return np.zeros(0, np.int64)
        # windows of W passing steps: a run of W ones in the running count
        c = np.concatenate([[0], np.cumsum(good)])
        ok = np.flatnonzero(c[W:] - c[:-W] == W)
        return ok[ok % self.stride == 0] if self.stride > 1 else ok

    def __getitem__(self, i) -> Step:
        i = int(i)
        e, t = self.locate(i)
        if i < 0:
            i += len(self)  # (locate checked the range) the augmentation's key is the index
        row = self.rows[e]
        g = self._group(row)
        W = self.window
        sl = t if W == 1 else slice(t, t + W)  # one step, or a window along time
        v = {name: g[name][sl] for name in _FIELDS}
        bev = g["local_esdf_bev"][sl] if self.schema.with_bev else np.zeros((0, 0) if W == 1 else (W, 0, 0),
                                                                              np.float32)
        depth = np.asarray(v["depth_seq"], np.float32)
        if self.augment is not None:
            depth = self._augment(depth, i)
        done = np.asarray(v["terminal_flags"], bool)
        return Step(
            depth_seq=depth,
            odom=np.concatenate([v["odom/velocity_body"], v["odom/quaternion"]], axis=-1).astype(np.float32),
            history=np.asarray(v["delta_history"], np.float32),
            esdf=np.asarray(bev, np.float32),
            goal=np.asarray(v["goal_vector"], np.float32),
            action={"delta_r": np.asarray(v["action/delta_r"], np.float32),
                    "delta_psi": np.asarray(v["action/delta_psi"], np.float32),
                    "waypoints": np.asarray(v["action/waypoints"], np.float32),
                    "num_valid": np.asarray(v["action/num_valid"], np.int64), "valid": np.asarray(v["action/valid"], bool)},
            terminal={"done": done, "type": np.asarray(v["terminal_type"], np.int64),
                      "reward": np.where(done, np.float32(g[".reward"]), np.float32(0.0))},
        )

    def _augment(self, depth: np.ndarray, i: int) -> np.ndarray:
        a = self.augment
        rng = np.random.default_rng([self.seed, self.epoch, int(i)])
        frames = depth.shape[:-2] + (1, 1)  # (K, 1, 1), or (W, K, 1, 1) for a window
        s0 = rng.uniform(a.sigma0[0], a.sigma0[1], frames)
        drop = rng.uniform(a.dropout[0], a.dropout[1], frames)
        ret = depth > 0
        out = depth + rng.standard_normal(depth.shape) * (s0 + a.k_d * depth)
        out = np.clip(out, 0.0, a.max_range)
        out = np.where(ret & (rng.random(depth.shape) >= drop), out, 0.0)
        return out.astype(np.float32)

    def close(self) -> None:
        self._datasets = {}
        for f in self._files.values():
            f.close()
        self._files = {}

    def __getstate__(self):
        # Pickled into spawned workers: without open handles (each process opens its own).
        d = dict(self.__dict__)
        d["_files"], d["_datasets"], d["_pid"] = {}, {}, None
        from multiprocessing.context import get_spawning_popen

        if get_spawning_popen() is None:  # not a process's argument: shared memory cannot travel
            d["_epoch"] = self.epoch
        return d

    def __del__(self):
        try:
            if self._pid == os.getpid():
                self.close()
        except Exception:  # noqa: BLE001 (interpreter shutdown)
            pass


__all__ = ["DepthAugment", "RAPIDv2Dataset", "Step"]
