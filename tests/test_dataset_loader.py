"""The training loader (rapid_app.dataset.loader, spec 8.7): samples equal the shards'
arrays at the step they name, the filters and QC selection pick the right steps, the
depth augmentation follows its ranges and its seed, and the dataset works in forked
and spawned worker processes (as a DataLoader's) and, where torch is installed, in a
DataLoader itself."""

import multiprocessing as mp
import pickle

import numpy as np
import pytest

from rapid_app.dataset import ABSORBING_REWARD, DatasetError, DatasetWriter, load_episode, open_dataset
from rapid_app.dataset.loader import DepthAugment, RAPIDv2Dataset, Step

from dataset_fixtures import SMALL, make_episode

# (family, terminal reason, invalid steps, steps)
EPISODES = [("office", "GOAL_REACHED", 0, 101), ("forest", "COLLISION", 3, 120), ("mine", "GOAL_REACHED", 4, 110),
            ("forest", "TIMEOUT", 0, 105), ("jungle", "GOAL_REACHED", 2, 130)]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("loader") / "ds"
    w = DatasetWriter(root, SMALL, episodes_per_shard=2)
    rng = np.random.default_rng(5)
    for s, (fam, reason, bad, T) in enumerate(EPISODES):
        ep = make_episode(SMALL, s, family=fam, reason=reason, invalid_steps=bad, T=T)
        ep.meta["absorbing_reward"] = ABSORBING_REWARD[reason]
        # depths as the camera logs them: in [0, 10] m, 0 where there is no return
        d = rng.uniform(0.5, 9.0, ep.steps["depth_seq"].shape).astype(np.float32)
        d[rng.random(d.shape) < 0.2] = 0.0
        ep.steps["depth_seq"] = d
        ep.steps["action/num_valid"][:] = 15
        ep.steps["action/valid"][5] = False  # one gate failure, with passing QC flags
        assert w.add(ep) == (True, "valid")
    w.close()
    return root


def _reference(root, row, t):
    ep = load_episode(root / row["shard_path"], row["shard_offset"])
    return ep.meta, {k: v[t] for k, v in ep.steps.items()}


def test_samples_are_the_shards_steps_in_index_order(root):
    ds = RAPIDv2Dataset(root)
    rows = open_dataset(root).rows
    assert len(ds) == sum(r["num_steps"] for r in rows) == sum(e[3] for e in EPISODES)
    rng = np.random.default_rng(0)
    # the first and last step of every episode, and random ones
    ends = np.cumsum([r["num_steps"] for r in rows])
    picks = sorted(set(np.concatenate([[0], ends[:-1], ends - 1, rng.integers(0, len(ds), 20)]).tolist()))
    for i in picks:
        e = int(np.searchsorted(ends, i, side="right"))
        t = i - (int(ends[e - 1]) if e else 0)
        assert ds.locate(i) == (e, t)
        meta, ref = _reference(root, rows[e], t)
        s = ds[i]
        assert isinstance(s, Step)
        np.testing.assert_array_equal(s.depth_seq, ref["depth_seq"])
        np.testing.assert_array_equal(s.odom, np.concatenate([ref["odom/velocity_body"], ref["odom/quaternion"]]))
        np.testing.assert_array_equal(s.history, ref["delta_history"])
        np.testing.assert_array_equal(s.esdf, ref["local_esdf_bev"])
        np.testing.assert_array_equal(s.goal, ref["goal_vector"])
        for k in ("delta_r", "delta_psi", "waypoints", "num_valid", "valid"):
            np.testing.assert_array_equal(s.action[k], ref[f"action/{k}"])
        last = t == rows[e]["num_steps"] - 1
        assert bool(s.terminal["done"]) == last and int(s.terminal["type"]) == int(ref["terminal_type"])
        assert float(s.terminal["reward"]) == (meta["absorbing_reward"] if last else 0.0)
        assert s.depth_seq.shape == (2, 16, 16) and s.odom.shape == (7,) and s.history.shape == (8, 9)
        assert s.esdf.shape == (10, 10) and s.action["waypoints"].shape == (20, 3)
    assert ds[-1].terminal["done"] and ds.locate(-1) == ds.locate(len(ds) - 1)
    for bad in (len(ds), -len(ds) - 1):
        with pytest.raises(IndexError):
            ds[bad]
    assert float(ds[len(ds) - 1].terminal["reward"]) == ABSORBING_REWARD[rows[-1]["terminal_reason"]]


def test_filters_and_qc_selection(root):
    rows = open_dataset(root).rows
    fam = RAPIDv2Dataset(root, families=["forest"])
    assert len(fam) == sum(r["num_steps"] for r in rows if r["scene_family"] == "forest")
    assert {r["scene_family"] for r in fam.rows} == {"forest"}
    ok = RAPIDv2Dataset(root, success=True, families="jungle")
    assert [r["scene_family"] for r in ok.rows] == ["jungle"] and len(ok) == 130
    lo, hi = sorted(r["difficulty_score"] for r in rows)[1:3]
    band = RAPIDv2Dataset(root, difficulty_range=(lo, hi))
    assert [r["difficulty_score"] for r in band.rows] == [lo]
    assert len(RAPIDv2Dataset(root, terminal_reasons=["COLLISION", "TIMEOUT"]).rows) == 2
    # qc_only: the first `invalid` steps of each episode fail a QC flag, step 5 the gate
    qc = RAPIDv2Dataset(root, qc_only=True)
    assert len(qc) == sum(T - bad - (1 if bad <= 5 else 0) for _, _, bad, T in EPISODES)
    for e, r in enumerate(qc.rows):
        bad = next(b for (f, rs, b, T) in EPISODES if T == r["num_steps"])
        first = qc.locate(int(qc._ends[e - 1]) if e else 0)
        assert first == (e, bad if bad != 5 else 6)
        steps = [qc.locate(i)[1] for i in range(int(qc._ends[e - 1]) if e else 0, int(qc._ends[e]))]
        assert 5 not in steps and min(steps) >= bad and steps == sorted(steps)
        assert qc[int(qc._ends[e]) - 1].terminal["done"]  # the terminal step passes QC here
    with pytest.raises(DatasetError, match="no episode .* matches"):
        RAPIDv2Dataset(root, families="maze")
    with pytest.raises(DatasetError, match="unknown families \\['mazes'\\]"):
        RAPIDv2Dataset(root, families=["mazes"])
    with pytest.raises(DatasetError, match="unknown terminal reasons"):
        RAPIDv2Dataset(root, terminal_reasons="CRASH")
    with pytest.raises(DatasetError, match="success must be"):
        RAPIDv2Dataset(root, success="false")
    assert RAPIDv2Dataset(root, qc_only=True)._files == {}  # the scan's handles are closed
    # spec 8.7's constructor
    spec = RAPIDv2Dataset(shard_dir=root / "shards", index_path=root / "metadata" / "global_index.parquet",
                          difficulty_range=(0.0, 1.0))
    assert len(spec) == len(RAPIDv2Dataset(root))


def test_bad_arguments_and_files_name_what_is_wrong(root, tmp_path):
    with pytest.raises(DatasetError, match="lo 0.6 > hi 0.3"):
        RAPIDv2Dataset(root, difficulty_range=(0.6, 0.3))
    with pytest.raises(DatasetError, match="expected \\(lo, hi\\)"):
        RAPIDv2Dataset(root, difficulty_range=0.3)
    with pytest.raises(DatasetError, match="root\\) or index_path"):
        RAPIDv2Dataset()
    with pytest.raises(DatasetError, match="is not DATASET/metadata"):
        RAPIDv2Dataset(index_path=tmp_path / "global_index.parquet")
    with pytest.raises(DatasetError, match="shard_dir"):
        RAPIDv2Dataset(root, shard_dir=tmp_path)
    with pytest.raises(DatasetError, match="not a RAPID dataset"):
        RAPIDv2Dataset(tmp_path)
    with pytest.raises(DatasetError, match="dropout"):
        RAPIDv2Dataset(root, augment=DepthAugment(dropout=(0.5, 1.5)))
    with pytest.raises(DatasetError, match="augment"):
        RAPIDv2Dataset(root, augment="yes")
    with pytest.raises(DatasetError, match="seed"):
        RAPIDv2Dataset(root, seed=-1)
    # a shard that is not HDF5 (copied dataset, truncated file): the error names it
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(root, broken)
    ds = RAPIDv2Dataset(broken)
    (broken / ds.rows[0]["shard_path"]).write_bytes(b"not hdf5")
    with pytest.raises(DatasetError, match="not a readable HDF5 shard"):
        ds[0]


def test_depth_augmentation_follows_its_ranges_and_seed(root):
    plain = RAPIDv2Dataset(root)
    a = RAPIDv2Dataset(root, augment=True, seed=3)
    b = RAPIDv2Dataset(root, augment=True, seed=3)
    assert a.augment == DepthAugment()
    d0 = np.stack([plain[i].depth_seq for i in range(0, 400, 7)])
    da = np.stack([a[i].depth_seq for i in range(0, 400, 7)])
    np.testing.assert_array_equal(da, np.stack([b[i].depth_seq for i in range(0, 400, 7)]))  # same seed, same draw
    a.set_epoch(1)
    assert not np.array_equal(da, np.stack([a[i].depth_seq for i in range(0, 400, 7)]))  # another epoch
    assert (da[d0 == 0] == 0).all()  # no return stays no return
    assert da.min() >= 0 and da.max() <= 10.0 and da.dtype == np.float32
    kept = (d0 > 0) & (da > 0)
    dropped = ((d0 > 0) & (da == 0)).sum() / (d0 > 0).sum()
    assert 0.02 < dropped < 0.08  # U(0, 0.1) a frame: ~5 %
    # noise: sigma0 ~ U(0.02, 0.05) plus 0.001 d, so the normalised error has unit spread
    z = (da[kept] - d0[kept]) / (0.035 + 0.001 * d0[kept])
    assert abs(z.mean()) < 0.05 and 0.85 < z.std() < 1.2
    # augmentation changes depth only
    s0, sa = plain[17], RAPIDv2Dataset(root, augment=True)[17]
    np.testing.assert_array_equal(s0.odom, sa.odom)
    np.testing.assert_array_equal(s0.action["delta_r"], sa.action["delta_r"])


def _read(args):
    ds, idx = args
    return [(ds[i].depth_seq.sum(), float(ds[i].goal.sum())) for i in idx]


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_worker_processes_read_the_same_samples(root, method):
    # What a DataLoader does with num_workers > 0: the dataset is forked (Linux default)
    # or pickled (spawn) into workers, after the parent has opened shards.
    ds = RAPIDv2Dataset(root, qc_only=True)
    idx = [0, 3, 101, 250, 400, len(ds) - 1]
    want = _read((ds, idx))
    assert ds._files  # the parent holds open handles
    state = pickle.loads(pickle.dumps(ds))
    assert state._files == {} and len(state) == len(ds)
    with mp.get_context(method).Pool(2) as pool:
        got = pool.map(_read, [(ds, idx[:3]), (ds, idx[3:])])
    assert got[0] + got[1] == want


def _persistent_worker(ds, todo, done):
    for idx in iter(todo.get, None):
        done.put(np.stack([ds[i].depth_seq for i in idx]))


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_persistent_workers_see_the_parents_epoch(root, method):
    # A DataLoader with persistent_workers=True makes its workers once, with the dataset as
    # an argument, and set_epoch runs in the parent between epochs.
    ds = RAPIDv2Dataset(root, augment=True, seed=2)
    idx = [0, 7, 250, len(ds) - 1]
    ctx = mp.get_context(method)
    todo, done = ctx.Queue(), ctx.Queue()
    w = ctx.Process(target=_persistent_worker, args=(ds, todo, done))
    w.start()
    try:
        for epoch in (0, 3, 1):
            ds.set_epoch(epoch)
            todo.put(idx)
            got = done.get(timeout=120)
            np.testing.assert_array_equal(got, np.stack([ds[i].depth_seq for i in idx]))
        assert not np.array_equal(got, np.stack([RAPIDv2Dataset(root, augment=True, seed=2)[i].depth_seq for i in idx]))
    finally:
        todo.put(None)
        w.join(60)
    # pickled other than into a new process, the epoch travels as a value
    copy = pickle.loads(pickle.dumps(ds))
    assert copy.epoch == 1
    copy.set_epoch(5)
    assert ds.epoch == 1
    with pytest.raises(DatasetError, match="epoch"):
        ds.set_epoch(-1)


def test_a_torch_dataloader_batches_the_spec_tuple(root):
    torch = pytest.importorskip("torch")
    from torch.utils.data import DataLoader

    ds = RAPIDv2Dataset(root, difficulty_range=(0.0, 1.0), augment=True)
    loader = DataLoader(ds, batch_size=16, num_workers=2, shuffle=True, generator=torch.Generator().manual_seed(0))
    n = 0
    for depth_seq, odom, history, esdf, goal, action, terminal in loader:
        B = depth_seq.shape[0]
        assert depth_seq.shape[1:] == (2, 16, 16) and depth_seq.dtype == torch.float32
        assert odom.shape == (B, 7) and history.shape == (B, 8, 9) and esdf.shape == (B, 10, 10)
        assert goal.shape == (B, 3) and action["waypoints"].shape == (B, 20, 3) and action["num_valid"].dtype == torch.int64
        assert terminal["done"].dtype == torch.bool and terminal["reward"].shape == (B,)
        n += B
    assert n == len(ds)
    pairs = DataLoader(RAPIDv2Dataset(root, window=2, qc_only=True), batch_size=8, num_workers=2)
    depth_seq, odom, history, esdf, goal, action, terminal = next(iter(pairs))
    assert depth_seq.shape == (8, 2, 2, 16, 16) and action["delta_r"].shape == (8, 2, 20)
    assert terminal["done"].shape == (8, 2) and esdf.shape == (8, 2, 10, 10)
    # persistent workers draw each epoch's augmentation
    sub = torch.utils.data.Subset(ds, range(0, 64, 4))
    kept = DataLoader(sub, batch_size=8, num_workers=2, persistent_workers=True)
    for epoch in (0, 1):
        ds.set_epoch(epoch)
        got = torch.cat([b[0] for b in kept]).numpy()
        np.testing.assert_array_equal(got, np.stack([ds[i].depth_seq for i in range(0, 64, 4)]))


def test_shards_past_the_open_limit_are_closed_and_reopened(root, monkeypatch):
    from rapid_app.dataset import loader

    monkeypatch.setattr(loader, "MAX_OPEN", 1)
    ds, ref = RAPIDv2Dataset(root), RAPIDv2Dataset(root)
    assert len({r["shard_path"] for r in ds.rows}) >= 3
    order = [len(ds) - 1, 0, 250, 0, len(ds) - 1]
    for i in order:
        np.testing.assert_array_equal(ds[i].depth_seq, _reference(root, ds.rows[ds.locate(i)[0]], ds.locate(i)[1])[1]["depth_seq"])
        assert len(ds._files) == 1 and all(k[0] in ds._files for k in ds._datasets)
    assert [float(ds[i].goal.sum()) for i in order] == [float(ref[i].goal.sum()) for i in order]


def test_the_loader_benchmark_runs_at_its_quick_sizes():
    # rows only, no timing claims (speed is the benchmark's to show); its synthetic
    # dataset passes the reader's schema check
    from rapid_app.bench import dataset_cases, run_benchmarks

    rows = run_benchmarks(["dataset-load"], "cpu", repeats=1, warmup=0, quick=True)
    assert [r["size"] for r in rows] == ["random:2", "sequential:2", "episode:2"]
    assert all(r["median_s"] > 0 and r["unit"] == "steps" for r in rows)
    assert [r["peer"] for r in rows] == ["h5py per sample", "h5py per sample", None]
    assert open_dataset(dataset_cases._dataset(2)).verify() == []


def test_windows_are_consecutive_steps_of_one_episode(root):
    rows = open_dataset(root).rows
    ds = RAPIDv2Dataset(root, window=5, stride=3)
    assert len(ds) == sum((r["num_steps"] - 5) // 3 + 1 for r in rows)
    ends = np.cumsum([(r["num_steps"] - 5) // 3 + 1 for r in rows])
    for i in [0, 1, int(ends[0]) - 1, int(ends[0]), len(ds) - 1, 77]:
        e, t = ds.locate(i)
        assert t % 3 == 0 and t + 5 <= rows[e]["num_steps"]
        ep = load_episode(root / rows[e]["shard_path"], rows[e]["shard_offset"])
        w = ds[i]
        np.testing.assert_array_equal(w.depth_seq, ep.steps["depth_seq"][t:t + 5])
        np.testing.assert_array_equal(w.odom[:, 3:], ep.steps["odom/quaternion"][t:t + 5])
        np.testing.assert_array_equal(w.esdf, ep.steps["local_esdf_bev"][t:t + 5])
        np.testing.assert_array_equal(w.action["num_valid"], ep.steps["action/num_valid"][t:t + 5])
        assert w.depth_seq.shape == (5, 2, 16, 16) and w.history.shape == (5, 8, 9) and w.goal.shape == (5, 3)
        last = np.arange(t, t + 5) == rows[e]["num_steps"] - 1
        np.testing.assert_array_equal(w.terminal["done"], last)
        np.testing.assert_array_equal(w.terminal["reward"], np.where(last, ep.meta["absorbing_reward"], 0.0))
    # transitions, QC-clean: both steps pass; the windows containing a bad step are gone
    tr = RAPIDv2Dataset(root, window=2, qc_only=True)
    # bad steps 0..bad-1 and 5: runs of good steps bad..4 and 6..T-1 hold (4 - bad) + (T - 7) pairs
    assert len(tr) == sum(T - 7 + max(4 - bad, 0) for _, _, bad, T in EPISODES)
    for i in range(0, len(tr), 37):
        e, t = tr.locate(i)
        bad = next(b for (f, rs, b, T) in EPISODES if T == tr.rows[e]["num_steps"])
        assert t >= bad and t not in (4, 5)
    assert len(RAPIDv2Dataset(root, window=131)) == 0  # longer than every episode: no window
    with pytest.raises(DatasetError, match="window"):
        RAPIDv2Dataset(root, window=0)
    with pytest.raises(DatasetError, match="stride"):
        RAPIDv2Dataset(root, stride=1.5)
    # a window keeps its augmentation per step and frame, and its draw
    a = RAPIDv2Dataset(root, window=3, augment=True, seed=1)
    np.testing.assert_array_equal(a[10].depth_seq, RAPIDv2Dataset(root, window=3, augment=True, seed=1)[10].depth_seq)
    assert (a[10].depth_seq[RAPIDv2Dataset(root, window=3)[10].depth_seq == 0] == 0).all()


def test_balance_weights_follow_the_target_shares(root):
    ds = RAPIDv2Dataset(root)
    w = ds.balance_weights()  # tiers: office easy, forest medium, mine and jungle hard
    fam = np.repeat([r["scene_family"] for r in ds.rows], np.diff(np.concatenate([[0], ds._ends])))
    tier = {"office": "easy", "forest": "medium", "mine": "hard", "jungle": "hard"}
    got = {t: w[np.array([tier[f] == t for f in fam])].sum() for t in ("easy", "medium", "hard")}
    assert abs(w.sum() - 1) < 1e-12 and all(abs(got[t] - s) < 1e-12 for t, s in
                                            (("easy", 0.2), ("medium", 0.4), ("hard", 0.4)))
    for t in ("easy", "medium", "hard"):  # equal within a group
        m = np.array([tier[f] == t for f in fam])
        assert np.ptp(w[m]) < 1e-15
    f = ds.balance_weights(by="family", target={"forest": 1.0, "jungle": 1.0, "maze": 2.0})
    assert abs(f[fam == "forest"].sum() - 0.5) < 1e-12 and (f[fam == "office"] == 0).all()  # maze absent
    with pytest.raises(DatasetError, match="by="):
        ds.balance_weights(by="size")
    with pytest.raises(DatasetError, match="no sample"):
        ds.balance_weights(by="family", target={"maze": 1.0})
