"""Dataset storage: schema, QC, shards + Parquet index, reading back, crash safety."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

from rapid_app.dataset import DatasetError, DatasetWriter, difficulty, episode_uuid, open_dataset
from rapid_app.dataset.schema import Schema

from dataset_fixtures import SMALL, make_episode


def test_episode_ids_are_deterministic_uuids():
    a = episode_uuid("forest", 3, 1, 2)
    assert a == episode_uuid("forest", 3, 1, 2) and a != episode_uuid("forest", 3, 1, 3)
    import uuid

    assert str(uuid.UUID(a)) == a


def test_difficulty_matches_eqs_54_to_58():
    d = difficulty("mine", 4.0, 2, 2.5)
    assert d["D_scene"] == 0.9 and d["D_speed"] == 0.5 and d["D_dynamic"] == 1.0 and d["D_wind"] == 0.5
    assert d["difficulty_score"] == pytest.approx(0.4 * 0.9 + 0.3 * 0.5 + 0.2 * 1.0 + 0.1 * 0.5)
    assert difficulty("office", 0.0, 0, 0.0)["difficulty_score"] == pytest.approx(0.04)
    assert difficulty("forest", 1.0, 1, 0.0)["D_dynamic"] == 0.5
    with pytest.raises(ValueError, match="family"):
        difficulty("moon", 1.0, 0, 0.0)


@pytest.mark.parametrize("compression", ["lz4", "gzip"])
def test_write_and_read_back(tmp_path, compression):
    w = DatasetWriter(tmp_path / "ds", SMALL, compression=compression, episodes_per_shard=3)
    eps = [make_episode(SMALL, s, family=f, reason=r, wind=wind, moving=mv)
           for s, (f, r, wind, mv) in enumerate([("office", "GOAL_REACHED", 0, 0), ("office", "COLLISION", 2, 0),
                                                 ("office", "GOAL_REACHED", 0, 0), ("office", "TIMEOUT", 0, 0),
                                                 ("mine", "GOAL_REACHED", 4, 3), ("forest", "GOAL_REACHED", 0, 0)])]
    for ep in eps:
        assert w.add(ep) == (True, "valid")
    w.close()
    root = tmp_path / "ds"
    shards = sorted(p.relative_to(root).as_posix() for p in (root / "shards").rglob("*.h5"))
    # Three easy office episodes fill one shard; the fourth starts the next.
    assert "shards/easy/shard_office_d0.0-0.3_0000.h5" in shards
    assert "shards/easy/shard_office_d0.0-0.3_0001.h5" in shards
    assert any(s.startswith("shards/hard/shard_mine_d0.6-1.0_") for s in shards)
    assert not list((root / "staging").iterdir())
    ds = open_dataset(root)
    assert len(ds) == 6
    idx = pq.read_table(root / "metadata" / "global_index.parquet")
    assert {"episode_id", "shard_path", "shard_offset", "difficulty_score", "num_steps",
            "data_size_bytes"} <= set(idx.column_names)
    for ep in eps:
        got = ds.load(ep.meta["episode_id"])
        for k, v in ep.steps.items():
            np.testing.assert_array_equal(got.steps[k], np.asarray(v).astype(got.steps[k].dtype))
        assert got.meta["controller_profile"] == ep.meta["controller_profile"]
        assert got.meta["terminal_reason"] == ep.meta["terminal_reason"]
    assert ds.verify() == []
    assert [r["episode_id"] for r in ds.query(success=False)] == [eps[1].meta["episode_id"], eps[3].meta["episode_id"]]
    assert len(ds.query(difficulty=(0.6, 1.0))) == 1
    stats = json.loads((root / "metadata" / "dataset_stats.json").read_text())
    assert stats["episodes"] == 6 and stats["by_terminal_reason"]["COLLISION"] == 1
    with h5py.File(root / shards[0], "r") as f:
        assert f["shard_metadata"].attrs["num_episodes"] >= 1
        ds0 = next(iter(f["episodes"].values()))["depth_seq"]
        assert ds0.chunks[1:] == ds0.shape[1:]  # chunked along time, whole frames together
        if compression == "gzip":
            assert ds0.compression == "gzip"
    schema = (root / "documentation" / "schema.yaml").read_text()
    assert "depth_seq" in schema and "terminal_types" in schema
    # spec 8.4.1: the writer sets the absorbing reward from the terminal type
    want = {"GOAL_REACHED": 0.0, "COLLISION": -2.0, "TIMEOUT": -0.5}
    for ep in eps:
        got = ds.load(ep.meta["episode_id"]).meta
        assert got["absorbing_reward"] == want[got["terminal_reason"]]


def test_shards_stop_at_max_shard_bytes(tmp_path):
    # 8.2.1's size cap (2 GB by default), here at its 1 MiB floor: incompressible depth of
    # ~0.35 MB an episode, so a shard takes two and the five episodes of one family and
    # bucket make three shards, none over the cap by more than HDF5's own overhead
    rng = np.random.default_rng(0)
    cap = 1 << 20
    w = DatasetWriter(tmp_path / "ds", SMALL, max_shard_bytes=cap, episodes_per_shard=100)
    for s in range(5):
        ep = make_episode(SMALL, s, family="office", T=120)
        ep.steps["depth_seq"] = rng.uniform(0.3, 10.0, ep.steps["depth_seq"].shape).astype(np.float32)
        assert w.add(ep) == (True, "valid")
    w.close()
    shards = sorted((tmp_path / "ds" / "shards").rglob("*.h5"))
    counts = [len(h5py.File(p, "r")["episodes"]) for p in shards]
    assert len(shards) == 3 and sorted(counts) == [1, 2, 2], counts
    assert all(p.stat().st_size <= 1.1 * cap for p in shards)
    assert len(open_dataset(tmp_path / "ds")) == 5


def test_emergency_stop_is_absorbed_as_a_collision(tmp_path):
    w = DatasetWriter(tmp_path / "ds", SMALL)
    ep = make_episode(SMALL, 9, reason="EMERGENCY_STOP")
    assert w.add(ep) == (True, "valid")
    w.close()
    assert open_dataset(tmp_path / "ds").load(ep.meta["episode_id"]).meta["absorbing_reward"] == -2.0


def test_scene_registry_is_written_when_a_scene_is_added(tmp_path):
    w = DatasetWriter(tmp_path / "ds", SMALL)
    w.add_scene("forest_000001", {"family": "forest", "seed": 1})
    reg = json.loads((tmp_path / "ds" / "metadata" / "scene_registry.json").read_text())
    assert reg["scenes"]["forest_000001"]["seed"] == 1  # before any shard exists


def test_qc_rejects_and_counts_by_reason(tmp_path):
    w = DatasetWriter(tmp_path / "ds", SMALL)
    assert w.add(make_episode(SMALL, 1, T=60)) == (False, "too_short")
    assert w.add(make_episode(SMALL, 2, invalid_steps=10)) == (False, "low_valid_ratio")
    bad = make_episode(SMALL, 3)
    bad.steps["terminal_flags"][-1] = False
    assert w.add(bad) == (False, "terminal_not_last_step")
    bad = make_episode(SMALL, 4)
    bad.meta["success"] = False
    assert w.add(bad) == (False, "inconsistent_failure_flag")
    assert w.add(make_episode(SMALL, 5, invalid_steps=5))[0]  # 5 of 101 invalid: ratio 0.95 passes
    w.close()
    stats = json.loads((tmp_path / "ds" / "metadata" / "dataset_stats.json").read_text())
    assert stats["episodes"] == 1 and stats["rejected"] == 4
    assert stats["rejected_by_reason"] == {"too_short": 1, "low_valid_ratio": 1, "terminal_not_last_step": 1,
                                           "inconsistent_failure_flag": 1}
    # Rejections are remembered: a resumed run does not redo them.
    assert len(DatasetWriter(tmp_path / "ds", SMALL).rejected) == 4
    # Each line says what was lost: the episode's terminal, duration and where it was flown.
    lines = [json.loads(x) for x in (tmp_path / "ds" / "metadata" / "rejected.jsonl").read_text().splitlines()]
    short = next(x for x in lines if x["reason"] == "too_short")
    ep1 = make_episode(SMALL, 1, T=60).meta
    assert short["duration"] == pytest.approx(ep1["duration"]) and short["duration"] < 5.0
    for k in ("scene_family", "scene_seed", "pair_id", "homotopy_id", "terminal_reason", "num_steps"):
        assert short[k] == ep1[k], k
    # ... and which QC flag made its valid-step ratio low.
    low = next(x for x in lines if x["reason"] == "low_valid_ratio")
    flags = make_episode(SMALL, 2, invalid_steps=10).steps["qc_flags"]
    assert low["qc_fail_share"] == {k: pytest.approx(1 - flags[:, j].mean(), abs=1e-4)
                                    for j, k in enumerate(("temporal_ok", "feasible_ok", "sensor_ok", "tracking_ok",
                                                           "esdf_ok"))}
    assert max(low["qc_fail_share"].values()) > 0


def test_malformed_episode_is_an_error_naming_the_field(tmp_path):
    w = DatasetWriter(tmp_path / "ds", SMALL)
    ep = make_episode(SMALL, 1)
    ep.steps["depth_seq"] = ep.steps["depth_seq"][:, :1]
    with pytest.raises(ValueError, match="depth_seq"):
        w.add(ep)
    ep = make_episode(SMALL, 2)
    ep.steps["goal_vector"][3, 0] = np.nan  # a diverged simulation: rejected, counted, not fatal
    assert w.add(ep) == (False, "non_finite:goal_vector")
    ep = make_episode(SMALL, 3)
    del ep.meta["wind_speed"]
    with pytest.raises(ValueError, match="wind_speed"):
        w.add(ep)


def test_bad_directories_give_clear_errors(tmp_path):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "a.txt").write_text("x")
    with pytest.raises(DatasetError, match="not a RAPID dataset"):
        DatasetWriter(tmp_path / "junk", SMALL)
    with pytest.raises(DatasetError, match="not a RAPID dataset"):
        open_dataset(tmp_path / "junk")
    with pytest.raises(DatasetError, match="does not exist"):
        open_dataset(tmp_path / "nowhere")
    DatasetWriter(tmp_path / "ds", SMALL)
    with pytest.raises(DatasetError, match="depth_size"):
        DatasetWriter(tmp_path / "ds", Schema(depth_size=64))
    with pytest.raises(DatasetError, match="compression"):
        DatasetWriter(tmp_path / "ds2", SMALL, compression="zip")
    w = DatasetWriter(tmp_path / "ds3", SMALL, episodes_per_shard=1)
    w.add(make_episode(SMALL, 1))
    shard = next((tmp_path / "ds3" / "shards").rglob("*.h5"))
    shard.unlink()
    with pytest.raises(DatasetError, match="does not exist"):
        DatasetWriter(tmp_path / "ds3", SMALL)


_KILL_CHILD = textwrap.dedent("""
    import sys
    sys.path.insert(0, {tests!r})
    from dataset_fixtures import SMALL, make_episode
    from rapid_app.dataset import DatasetWriter
    w = DatasetWriter({root!r}, SMALL, episodes_per_shard=4)
    for seed in range({n}):
        ep = make_episode(SMALL, seed, family=["office", "forest"][seed % 2])
        if ep.meta["episode_id"] in w.done_ids or ep.meta["episode_id"] in w.rejected:
            continue
        w.add(ep)
        print(ep.meta["episode_id"], flush=True)
    w.close()
    print("DONE", flush=True)
""")


def test_killed_writer_loses_and_duplicates_nothing(tmp_path):
    """SIGKILL the writer at arbitrary moments, reopen, repeat, then finish: every episode
    reported finished before a kill survives, none twice, and every file is complete."""
    root = str(tmp_path / "ds")
    n = 240
    code = _KILL_CHILD.format(tests=os.path.dirname(__file__), root=root, n=n)
    finished = set()
    rng = np.random.default_rng(0)
    kills = 0
    for attempt in range(6):
        p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        time.sleep(rng.uniform(0.8, 2.0))  # after start-up, somewhere inside the writing loop
        p.send_signal(signal.SIGKILL)
        out = p.communicate()[0].split()
        kills += "DONE" not in out
        finished |= {x for x in out if x != "DONE"}
        w = DatasetWriter(root, SMALL, episodes_per_shard=4)
        assert finished <= w.done_ids, "an episode reported finished was lost"
        assert len(w.rows) == len({r["episode_id"] for r in w.rows}), "duplicate index rows"
    assert kills >= 3  # the kills really landed mid-run
    p = subprocess.run([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, check=True)
    assert p.stdout.split()[-1] == "DONE"
    ds = open_dataset(root)
    ids = [r["episode_id"] for r in ds.rows]
    assert len(ids) == len(set(ids)) == n
    assert ds.verify() == []
    assert not list((tmp_path / "ds").rglob("*.tmp")) and not list((tmp_path / "ds" / "staging").iterdir())


def test_corrupt_shard_on_resume_is_a_clear_error_and_nothing_is_touched(tmp_path):
    root = tmp_path / "ds"
    w = DatasetWriter(root, SMALL, episodes_per_shard=1)
    for s in range(3):
        w.add(make_episode(SMALL, s, family="office"))
    w.close()
    shards = sorted((root / "shards").rglob("*.h5"))
    assert len(shards) == 3
    data = shards[1].read_bytes()
    shards[1].write_bytes(data[: len(data) // 3])  # damaged after it was written
    before = {p: p.read_bytes() for p in shards}
    with pytest.raises(DatasetError, match=shards[1].name):
        DatasetWriter(root, SMALL, episodes_per_shard=1)
    assert {p: p.read_bytes() for p in shards} == before  # nothing rewritten or removed


def test_info_reports_contents_and_names_damage(tmp_path, capsys):
    """``rapid-app info``: statistics and the read-only shard check (exit 0), and each kind
    of damage named with exit 2: a missing shard, a truncated one, a shard the index
    lacks, staged episodes; --verify reads every episode against the schema."""
    import json
    import shutil

    from rapid_app.cli import main

    root = tmp_path / "ds"
    w = DatasetWriter(root, SMALL, episodes_per_shard=1)
    for s, fam in enumerate(["office", "forest", "mine"]):
        assert w.add(make_episode(SMALL, s, family=fam))[0]
    w.close()
    assert main(["info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "3 episodes in 3 shards" in out and "families: forest 1, mine 1, office 1" in out and "ok:" in out
    assert main(["info", str(root), "--verify", "--format", "json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["stats"]["episodes"] == 3 and d["problems"] == [] and d["verified"]
    rows = open_dataset(root).rows

    def damaged(make, words, verify=False):
        bad = tmp_path / f"bad{len(list(tmp_path.iterdir()))}"
        shutil.copytree(root, bad)
        make(bad)
        assert main(["info", str(bad)] + (["--verify"] if verify else [])) == 2
        out = capsys.readouterr().out
        assert words in out and "FAILED" in out, out

    damaged(lambda b: (b / rows[0]["shard_path"]).unlink(), "missing on disk")
    damaged(lambda b: (b / rows[1]["shard_path"]).write_bytes((b / rows[1]["shard_path"]).read_bytes()[:4096]),
            "unreadable")
    damaged(lambda b: shutil.copy(b / rows[2]["shard_path"], b / rows[2]["shard_path"].replace("_0000", "_0007")),
            "not in the index")
    damaged(lambda b: (b / "staging" / "ep_x.h5").write_bytes(b""), "1 episodes staged")

    def wrong_shape(b):
        import h5py

        with h5py.File(b / rows[0]["shard_path"], "r+") as f:
            g = f[f"episodes/ep_{rows[0]['episode_id']}"]
            del g["goal_vector"]
            g["goal_vector"] = np.zeros((3, 2), np.float32)
    damaged(wrong_shape, rows[0]["episode_id"], verify=True)
    assert main(["info", str(tmp_path)]) == 2
    assert "not a RAPID dataset" in capsys.readouterr().err


def test_quality_report_scores_a_known_dataset(tmp_path, capsys):
    """Spec 9.4.1's scorecard and 9.3's checks on a dataset of known make-up: tiers 20 /
    40 / 40 (met), 9 of 10 successful (eq. 75's band, met), 2 / 4 / 4 classes in three
    start-goal pairs (a third of the pairs under 3: failed), one episode with 4 steps
    failing temporal_ok, then one whose time runs backwards (eq. 76: failed)."""
    import h5py

    from rapid_app.cli import main
    from rapid_app.dataset.report import quality_report

    root = tmp_path / "ds"
    w = DatasetWriter(root, SMALL)
    plan = [("office", 0, 2), ("forest", 1, 4), ("mine", 2, 4)]
    k = 0
    for fam, seed, classes in plan:
        for h in range(1, classes + 1):
            reason = "COLLISION" if (fam, h) == ("mine", 4) else "GOAL_REACHED"
            ep = make_episode(SMALL, seed, family=fam, homotopy=h, reason=reason, invalid_steps=4 if k == 0 else 0)
            if reason != "GOAL_REACHED":
                ep.meta["absorbing_reward"] = -2.0
            assert w.add(ep)[0], k
            k += 1
    w.close()
    rep = quality_report(open_dataset(root))
    assert rep["episodes"] == rep["collected"] == 10
    assert rep["tiers"] == {"easy": 0.2, "medium": 0.4, "hard": 0.4} and rep["checks"]["scene_tiers"][0]
    assert rep["success_rate"] == 0.9 and rep["checks"]["success_rate"][0]
    assert rep["pairs"] == 3 and rep["classes_per_pair"] == 10 / 3 and abs(rep["pairs_short"] - 1 / 3) < 1e-12
    assert not rep["checks"]["homotopy_diversity"][0]
    d = [r["difficulty_score"] for r in open_dataset(root).rows]
    assert rep["difficulty_bins"] == [sum(1 for x in d if b / 10 <= x < (b + 1) / 10 or (b == 9 and x == 1.0))
                                      for b in range(10)]
    assert rep["steps"] == 10 * 101 and rep["qc_pass_rate"]["temporal_ok"] == 1 - 4 / 1010
    assert rep["qc_pass_rate"]["esdf_ok"] == 1.0 and rep["checks"]["time_order"][0]
    assert not rep["passed"]
    row = open_dataset(root).rows[3]
    with h5py.File(root / row["shard_path"], "r+") as f:
        t = f[f"episodes/ep_{row['episode_id']}/t"]
        t[5] = t[4] - 1.0
    rep = quality_report(open_dataset(root))
    assert not rep["checks"]["time_order"][0] and row["episode_id"] in rep["checks"]["time_order"][1]
    assert main(["info", str(root), "--report"]) == 0  # the report informs; damage is what fails info
    out = capsys.readouterr().out
    assert "Quality Control Report" in out and "[FAIL] homotopy diversity" in out and "[ok] scene tiers" in out
    assert "Final Dataset Status: FAILED" in out
