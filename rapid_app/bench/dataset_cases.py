"""Training-loader benchmark (spec 8.7): samples a second from shards as generate writes
them, ``rapid_app.dataset.RAPIDv2Dataset`` against the naive reader (h5py with its
defaults, the file opened for every sample).

The dataset is made once per process in a temporary directory (removed at exit): E
episodes of T steps at the default schema (K = 4 depth frames of 64 x 64, BEV 100 x 100,
M = 8, N = 20), LZ4 as generate writes, depths of tilted planes with 2 cm noise and 10 %
no-returns (incompressible floats, as real SGM depth is). Sizes:

- ``random:E``: 256 samples at uniformly random steps of E episodes;
- ``sequential:E``: 256 consecutive steps of one episode (a worker walking an episode);
- ``episode:E``: one whole episode (``load_episode``, every field; peer: none).
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import numpy as np

from . import Benchmark, Case, register

SAMPLES = 256
T_STEPS = 400
_MADE: dict[int, Path] = {}


def _dataset(E: int) -> Path:
    """A dataset of E episodes (made once per process)."""
    if E in _MADE:
        return _MADE[E]
    from ..dataset import DatasetWriter, Schema
    from ..dataset.synthetic import make_episode

    root = Path(tempfile.mkdtemp(prefix="rapid_bench_ds_")) / "ds"
    atexit.register(shutil.rmtree, root.parent, True)
    schema = Schema(K=4, M=8, N=20, depth_size=64, bev_size=100, with_bev=True)
    w = DatasetWriter(root, schema)
    T = T_STEPS
    for e in range(E):
        ep = make_episode(schema, e, family="forest", T=T)
        rng = np.random.default_rng(e)
        u = np.linspace(-1, 1, 64, dtype=np.float32)
        plane = 4.0 + 2.0 * u[None, :] + 1.0 * u[:, None]
        d = plane[None, None] + 0.02 * rng.standard_normal((T, 4, 64, 64)).astype(np.float32)
        d[rng.random(d.shape) < 0.1] = 0.0
        ep.steps["depth_seq"] = d
        ep.steps["action/num_valid"][:] = 20
        ok, why = w.add(ep)
        if not ok:
            raise RuntimeError(f"dataset-load: the synthetic episode was refused ({why})")
    w.close()
    _MADE[E] = root
    return root


def _naive(root: Path, rows, picks):
    """The reader a user writes first: open the shard per sample, h5py's default chunk
    cache, the same fields."""
    import h5py
    import hdf5plugin  # noqa: F401

    from ..dataset.loader import _FIELDS

    out = 0.0
    for e, t in picks:
        r = rows[e]
        with h5py.File(root / r["shard_path"], "r") as f:
            g = f[f"episodes/ep_{r['episode_id']}"]
            v = {name: g[name][t] for name in _FIELDS + ("local_esdf_bev",)}
        out += float(v["depth_seq"][0, 0, 0])
    return out


def _case(size: str, device: str) -> Case:
    from ..dataset import load_episode
    from ..dataset.loader import RAPIDv2Dataset

    mode, e_s = size.split(":")
    E = int(e_s)
    root = _dataset(E)
    ds = RAPIDv2Dataset(root)
    rng = np.random.default_rng(0)
    if mode == "episode":
        r = ds.rows[0]
        return Case(size=size, work=f"one episode of {T_STEPS} steps, every field, {E} episodes in the dataset",
                    run=lambda: load_episode(root / r["shard_path"], r["shard_offset"]), items=T_STEPS, unit="steps")
    if mode == "random":
        idx = rng.integers(0, len(ds), SAMPLES)
    else:
        idx = np.arange(SAMPLES) + T_STEPS // 4
    picks = [ds.locate(int(i)) for i in idx]

    def run():
        s = 0.0
        for i in idx:
            s += float(ds[int(i)].depth_seq[0, 0, 0])
        return s

    return Case(size=size, work=f"{SAMPLES} {mode} steps of {E} episodes x {T_STEPS} steps (LZ4, default schema)",
                run=run, peer=lambda: _naive(root, ds.rows, picks), items=SAMPLES, unit="steps")


register(Benchmark(
    name="dataset-load",
    description="training samples from the shards (RAPIDv2Dataset) against h5py opened per sample with its "
                "default chunk cache",
    sizes=["random:2", "sequential:2", "episode:2", "random:8", "sequential:8", "episode:8"],
    quick_sizes=["random:2", "sequential:2", "episode:2"],
    peer_name="h5py per sample",
    prepare=_case,
))
