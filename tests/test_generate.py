"""End to end: ``rapid-app generate`` on a tiny config writes a dataset that reads back
against the schema; running it again resumes without duplicates; bad input exits 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rapid_app.dataset import open_dataset

TINY = str(Path(__file__).parent / "data" / "tiny_generate.yaml")


def _generate(*args):
    return subprocess.run([sys.executable, "-m", "rapid_app.cli", "generate", "--config", TINY, "--device", "cpu",
                           *args], capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "ds"
    r = _generate("--out", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r


def test_generate_writes_a_dataset_that_matches_the_schema(dataset):
    out, r = dataset
    ds = open_dataset(out)
    assert len(ds) >= 1, (out / "metadata" / "dataset_stats.json").read_text()
    assert ds.verify() == []
    for name in ("metadata/scene_registry.json", "metadata/dataset_stats.json", "metadata/generation_config.yaml",
                 "documentation/schema.yaml", "documentation/generation_log.txt"):
        assert (out / name).exists(), name
    row = ds.rows[0]
    ep = ds.load(row["episode_id"])
    m, s = ep.meta, ep.steps
    T = m["num_steps"]
    assert T >= 100 and s["depth_seq"].shape == (T, 4, 64, 64)
    assert s["terminal_flags"][-1] and not s["terminal_flags"][:-1].any()
    assert m["terminal_reason"] in ("GOAL_REACHED", "COLLISION", "TIMEOUT", "EMERGENCY_STOP")
    assert m["success"] == (m["terminal_reason"] == "GOAL_REACHED")
    np.testing.assert_allclose(np.linalg.norm(s["odom/quaternion"], axis=1), 1.0, atol=1e-4)
    assert set(np.unique(s["action/num_valid"])) <= {10, 15, 20}
    assert np.isclose(np.diff(s["t"]), 0.05).all()  # 20 Hz logging on exact times
    assert s["planning/replan_triggered"][::2].all()  # 10 Hz replanning
    assert (s["depth_seq"] >= 0).all() and (s["depth_seq"] <= 10.0).all()
    # The drone really flew towards its goal, tracking its plan closely.
    g = np.linalg.norm(s["goal_vector"], axis=1)
    assert g[-1] < g[0] - 10.0
    assert np.median(s["control/tracking_error"][:, 0]) < 0.3
    stats = json.loads((out / "metadata" / "dataset_stats.json").read_text())
    assert stats["episodes"] == len(ds)
    assert "map 1/1" in r.stdout


def test_generate_resumes_without_duplicates(dataset):
    out, _ = dataset
    before = [row["episode_id"] for row in open_dataset(out).rows]
    r = _generate("--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    after = [row["episode_id"] for row in open_dataset(out).rows]
    assert after == before and len(set(after)) == len(after)
    assert "map 1/1" not in r.stdout  # nothing left to fly


def test_generate_refuses_another_config_and_bad_input(dataset, tmp_path):
    out, _ = dataset
    r = _generate("--out", str(out), "--set", "planner.v_max=5.0")
    assert r.returncode == 2 and "planner.v_max" in r.stderr
    r = _generate("--out", str(tmp_path / "x"), "--maps", "0")
    assert r.returncode == 2 and "--maps" in r.stderr
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("mine")
    r = _generate("--out", str(junk))
    assert r.returncode == 2 and "not a RAPID dataset" in r.stderr
    assert sorted(p.name for p in junk.iterdir()) == ["notes.txt"]  # nothing half-written
    f = tmp_path / "file"
    f.write_text("x")
    r = _generate("--out", str(f))
    assert r.returncode == 2
    r = _generate("--out", str(tmp_path / "y"), "--set", "generate.families=[moon]")
    assert r.returncode == 2 and "moon" in r.stderr
