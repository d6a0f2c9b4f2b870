"""End to end: ``rapid-app generate`` on a tiny config writes a dataset that reads back
against the schema; running it again resumes without duplicates; bad input exits 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rapid_app.dataset import open_dataset

from dataset_fixtures import assert_actions_gated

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


def test_dataset_reads_back_with_h5py_and_pyarrow_alone(dataset):
    """The format as documented (docs/dataset-format.md), read without our reader: index
    rows match shard contents, time strictly increases (eq. 76), terminal only at the end,
    and the actions agree with the positions flown (9.3.2)."""
    import h5py
    import hdf5plugin  # noqa: F401  (the LZ4 filter)
    import pyarrow.parquet as pq

    out, _ = dataset
    idx = pq.read_table(out / "metadata" / "global_index.parquet").to_pylist()
    assert idx
    for row in idx:
        with h5py.File(out / row["shard_path"], "r") as f:
            ep_id = f["shard_metadata/episode_ids"][row["shard_offset"]].decode()
            assert ep_id == row["episode_id"]
            g = f[f"episodes/ep_{ep_id}"]
            T = row["num_steps"]
            assert g.attrs["num_steps"] == T and g.attrs["terminal_reason"] == row["terminal_reason"]
            assert g["depth_seq"].shape == (T, 4, 64, 64) and g["depth_seq"].dtype == np.float32
            assert g["odom/quaternion"].shape == (T, 4) and g["delta_history"].shape == (T, 8, 9)
            assert g["local_esdf_bev"].shape == (T, 100, 100) and g["qc_flags"].shape == (T, 5)
            assert g["action/delta_r"].shape == (T, 20) and g["action/waypoints"].shape == (T, 20, 3)
            t = g["t"][:]
            assert (np.diff(t) > 0).all()
            term = g["terminal_flags"][:]
            assert term[-1] and not term[:-1].any()
            # 9.3.2: the first waypoint (0.1 s ahead, heading frame of the estimate at t)
            # lands where the drone is 0.1 s later.
            pos = g["odom/position"][:].astype(np.float64)
            q = g["odom/quaternion"][:].astype(np.float64)  # w, x, y, z
            yaw = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
            w = g["action/waypoints"][:, 0, :].astype(np.float64)
            c, s_ = np.cos(yaw), np.sin(yaw)
            world = pos + np.stack([c * w[:, 0] - s_ * w[:, 1], s_ * w[:, 0] + c * w[:, 1], w[:, 2]], 1)
            later = g["ground_truth/position"][2:].astype(np.float64)
            err = np.linalg.norm(world[:-2] - later, axis=1)
            assert np.median(err) < 0.3, np.median(err)
            nv = g["action/num_valid"][:]
            dr = g["action/delta_r"][:]
            assert all((dr[i, nv[i]:] == 0).all() for i in range(T))  # zero-padded beyond the horizon
            assert (dr >= 0).all() and (dr <= 8.0 * 0.1 + 1e-5).all()  # Table 6: [0, v_max dt]
            assert_actions_gated(g["action/waypoints"][:], nv, g["action/valid"][:], g["qc_flags"][:])
            # temporal_ok (9.1.2): the last K = 4 frames all present and passing the depth
            # check (sensor_ok); none at step 0 (the 50 ms delay), so false until step 4.
            qf = g["qc_flags"][:]
            want = [t >= 3 and qf[t - 3:t + 1, 2].all() for t in range(T)]
            np.testing.assert_array_equal(qf[:, 0], want)
            assert not qf[:4, 0].any() and qf[:, 0].mean() > 0.9
            # IMU: 10 samples a step at 200 Hz, hovering-like specific force along body z.
            acc = g["imu/accel"][:]
            assert acc.shape == (T, 10, 3) and g["imu/gyro"].shape == (T, 10, 3) and (acc[0] == 0).all()
            assert 7.0 < np.median(acc[1:, :, 2]) < 13.0 and np.abs(np.median(acc[1:, :, :2])) < 1.0
            # RGB (3.5.3, generate.log_rgb): the left camera at the sensor's 160x120, the
            # capture of the newest depth frame, so none at step 0 (the 50 ms delay).
            rgb = g["rgb"][:]
            assert rgb.shape == (T, 120, 160, 3) and rgb.dtype == np.uint8
            assert (rgb[0] == 0).all() and all(rgb[k].std() > 5.0 for k in range(1, T))
            moving = np.linalg.norm(np.diff(g["ground_truth/position"][:], axis=0), axis=1) > 0.1
            change = np.abs(np.diff(rgb[1:].astype(np.int16), axis=0)).mean(axis=(1, 2, 3))
            assert np.median(change[moving[1:]]) > 1.0  # the view changes as the drone flies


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
    r = _generate("--out", str(out), "--set", "generate.log_rgb=false")  # the dataset's episodes have rgb
    assert r.returncode == 2 and "generate.log_rgb" in r.stderr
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


def test_episode_keeps_its_global_plan(dataset):
    """The class's global B-spline is in the metadata (the viewer draws it): it starts at
    the episode's start and ends at its goal."""
    from rapid_app.viewer.geometry import global_plan_points

    out, _ = dataset
    ds = open_dataset(out)
    ep = ds.load(ds.rows[0]["episode_id"], fields=[])
    pts = global_plan_points(ep.meta["global_plan"])
    np.testing.assert_allclose(pts[0], ep.meta["start_pose"]["position"], atol=1e-3)
    np.testing.assert_allclose(pts[-1], ep.meta["goal_pose"]["position"], atol=0.5)


def test_the_documented_reading_example_runs_without_pandas(dataset):
    """docs/dataset-format.md's reading example, as written (DATASET -> the tiny dataset),
    in a process where pandas and our package cannot be imported: the doc's promise that
    h5py, hdf5plugin and pyarrow suffice."""
    import re

    import pyarrow.parquet as pq

    out, _ = dataset
    doc = (Path(__file__).parents[1] / "docs" / "dataset-format.md").read_text()
    code = re.search(r"## Reading\s+```python\n(.*?)```", doc, re.S).group(1)
    rows = pq.read_table(out / "metadata" / "global_index.parquet").to_pylist()
    lo, hi = re.search(r"(\d\.\d) <= r\[\"difficulty_score\"\] < (\d\.\d)", code).groups()
    if not any(float(lo) <= r["difficulty_score"] < float(hi) and r["success"] for r in rows):
        # the tiny dataset's scores are fixed by its seed; widen only the example's bounds
        code = code.replace(f"{lo} <= ", "0.0 <= ").replace(f"< {hi}", "<= 1.0")
    code = code.replace("DATASET", str(out))
    guard = ("import sys\n"
             "class _No:\n"
             "    def find_spec(self, name, path=None, target=None):\n"
             "        if name.split('.')[0] in ('pandas', 'rapid_app', 'rapid_kernels'):\n"
             "            raise ModuleNotFoundError(name)\n"
             "sys.meta_path.insert(0, _No())\n")
    probe = "\nprint(depth.shape[1:], depth.dtype, type(meta).__name__, 'pandas' in sys.modules)\n"
    r = subprocess.run([sys.executable, "-c", guard + code + probe], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().endswith("(4, 64, 64) float32 dict False"), r.stdout
