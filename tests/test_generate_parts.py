"""Scale-out (``generate --part K/N`` and ``rapid-app merge``): two parts of a two-fleet
plan, merged, are the single run's dataset episode for episode and array for array; a
merge of a subset resumes to it; the merge refuses what cannot be one run's data and
writes nothing then. Its own file so that pytest-xdist runs it beside the rest."""

import json
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rapid_app.dataset import open_dataset

from dataset_fixtures import assert_actions_gated

CFG = str(Path(__file__).parent / "data" / "tiny_generate_2maps.yaml")
GPU = "cuda sm_90 (NVIDIA H100 80GB HBM3)"  # a device kind as rapid_app.device.device_kind names one


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "rapid_app.cli", *args], capture_output=True, text=True, timeout=900)


def _generate(out, *args):
    # drones 1: each of the two maps is a fleet of its own, so each part gets one
    r = _cli("generate", "--config", CFG, "--device", "cpu", "--drones", "1", "--out", str(out), *args)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def _episodes(root):
    ds = open_dataset(root)
    return {r["episode_id"]: ds.load(r["episode_id"]) for r in ds.rows}


def _same(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].meta == b[k].meta, k
        assert sorted(a[k].steps) == sorted(b[k].steps)
        for name in a[k].steps:
            np.testing.assert_array_equal(a[k].steps[name], b[k].steps[name], err_msg=f"{k} {name}")


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("parts")
    single, p0, p1 = base / "single", base / "p0", base / "p1"
    _generate(single)
    r0 = _generate(p0, "--part", "0/2")
    _generate(p1, "--part", "1/2")
    assert "part 0/2: 1 of the plan's fleets" in r0.stdout
    return base, single, p0, p1


def test_merged_parts_are_the_single_run(runs):
    base, single, p0, p1 = runs
    a, b0, b1 = _episodes(single), _episodes(p0), _episodes(p1)
    for ep in a.values():  # office's tight rooms need the rescaled actions (the test of 9.1.1 end to end)
        st = ep.steps
        assert_actions_gated(st["action/waypoints"], st["action/num_valid"], st["action/valid"], st["qc_flags"])
    assert sum(ep.meta["num_actions_rescaled"] for ep in a.values()) > 0
    assert len(b0) >= 1 and len(b1) >= 1 and not set(b0) & set(b1)
    assert {open_dataset(p0).rows[0]["scene_family"], open_dataset(p1).rows[0]["scene_family"]} == \
        {r["scene_family"] for r in open_dataset(single).rows}
    out = base / "merged"
    p1c = base / "p1_copy"  # merged, then deleted: the merge keeps its own links or copies
    shutil.copytree(p1, p1c)
    r = _cli("merge", str(out), str(p1c), str(p0))
    shutil.rmtree(p1c)
    assert r.returncode == 0, r.stderr
    assert "from parts [0, 1] of 2" in r.stdout
    _same(_episodes(out), a)
    ds = open_dataset(out)
    assert ds.verify() == []
    assert not list(out.parent.glob(".merged.merge-*"))
    stats = (out / "metadata" / "dataset_stats.json").read_text()
    assert '"episodes": %d' % len(a) in stats
    assert "part_count: 1" in (out / "metadata" / "generation_config.yaml").read_text()
    log = (out / "documentation" / "generation_log.txt").read_text()
    assert "==== part 0/2" in log and "==== part 1/2" in log and "merged parts [0, 1] of 2" in log
    cpu = [f"cpu {platform.machine()}"]
    for d in (single, p0, p1, out):  # the kind of device that flew it
        assert json.loads((d / "metadata" / "devices.json").read_text()) == {"devices": cpu}
    assert "warning" not in r.stdout
    # the merged dataset is complete for the unsplit config: generate finds nothing to fly
    again = _generate(out)
    assert "map 1/2" not in again.stdout and "map 2/2" not in again.stdout
    _same(_episodes(out), a)


def test_a_merged_subset_resumes_to_the_single_run(runs, tmp_path):
    base, single, p0, p1 = runs
    out = tmp_path / "half"
    r = _cli("merge", str(out), str(p0))
    assert r.returncode == 0, r.stderr
    assert "parts [1] missing" in r.stdout
    assert sorted(_episodes(out)) == sorted(_episodes(p0))
    # as if part 0 had flown on a GPU: the resume on the CPU says so and records both kinds
    (out / "metadata" / "devices.json").write_text(json.dumps({"devices": [GPU]}))
    g = _generate(out)  # the unsplit config flies the missing part's fleet, as the single run did
    _same(_episodes(out), _episodes(single))
    assert f"flown on {GPU}; this run flies on cpu" in g.stdout
    assert json.loads((out / "metadata" / "devices.json").read_text())["devices"] == [GPU, f"cpu {platform.machine()}"]


def test_device_kinds_are_recorded_and_mixing_them_is_named(runs, tmp_path):
    base, single, p0, p1 = runs
    gpu = GPU
    p1g = tmp_path / "p1_gpu"  # as if flown on a GPU
    shutil.copytree(p1, p1g)
    (p1g / "metadata" / "devices.json").write_text(json.dumps({"devices": [gpu]}))
    out = tmp_path / "mixed"
    r = _cli("merge", str(out), str(p0), str(p1g))
    assert r.returncode == 0, r.stderr
    assert "warning: the parts were flown on 2 kinds of device" in r.stdout and gpu in r.stdout
    assert gpu in (out / "documentation" / "generation_log.txt").read_text()
    assert json.loads((out / "metadata" / "devices.json").read_text()) == {"devices": [f"cpu {platform.machine()}", gpu]}
    info = _cli("info", str(out))
    assert info.returncode == 0 and f"flown on: cpu {platform.machine()}; {gpu} (mixed kinds" in info.stdout
    (p1g / "metadata" / "devices.json").write_text("{")
    r = _cli("merge", str(tmp_path / "m"), str(p0), str(p1g))
    assert r.returncode == 2 and "devices.json is unreadable" in r.stderr


def test_merge_refuses_what_is_not_one_runs_parts(runs, tmp_path):
    base, single, p0, p1 = runs

    def refused(out, *parts, match):
        before = sorted(out.iterdir()) if out.exists() else None
        r = _cli("merge", str(out), *map(str, parts))
        assert r.returncode == 2 and match in r.stderr, (r.returncode, r.stderr)
        assert (sorted(out.iterdir()) if out.exists() else None) == before  # nothing written
        assert not list(out.parent.glob(f".{out.name}.merge-*"))

    refused(tmp_path / "m1", p0, p0, match="given twice")
    refused(tmp_path / "m2", p0, tmp_path / "nope", match="does not exist")
    # another config: the single run (part 0/1 of an unsplit plan) holds part 0's episodes
    refused(tmp_path / "m3", p0, single, match="another config")
    # the same part twice (a copy): distinct parts only
    cp = tmp_path / "p0_copy"
    shutil.copytree(p0, cp)
    refused(tmp_path / "m4", p0, cp, match="same part")
    # an unfinished part (an episode still staged)
    st = tmp_path / "p1_staged"
    shutil.copytree(p1, st)
    (st / "staging" / "ep_00000000-0000-0000-0000-000000000000.h5").write_bytes(b"")
    refused(tmp_path / "m5", p0, st, match="not finished")
    # an output that holds something
    full = tmp_path / "m6"
    full.mkdir()
    (full / "x").write_text("keep")
    refused(full, p0, p1, match="not an empty directory")
    assert (full / "x").read_text() == "keep"
    # OUT inside a part (deleting the part would delete it)
    refused(p0 / "merged", p0, p1, match="inside or around the part")
    # parts that ran with a budget are no single run's episodes
    b0, b1 = tmp_path / "b0", tmp_path / "b1"
    for src, dst in ((p0, b0), (p1, b1)):
        shutil.copytree(src, dst)
        c = dst / "metadata" / "generation_config.yaml"
        c.write_text(c.read_text().replace("max_episodes: 0", "max_episodes: 1"))
    refused(tmp_path / "m7", b0, b1, match="max_episodes = 1")
    r = _cli("generate", "--config", CFG, "--device", "cpu", "--part", "2/2", "--out", str(tmp_path / "g"))
    assert r.returncode == 2 and "--part" in r.stderr


def test_a_part_killed_between_fleets_is_named_unfinished(runs, tmp_path):
    # Killed after its last shard was written and before its next fleet landed, a part
    # has nothing staged; the merge names it from the work plan's fleets.
    from rapid_app.dataset import DatasetWriter
    from rapid_app.pipeline.run import schema_for
    from rapid_app.config import load_config

    base, single, p0, p1 = runs
    cut = tmp_path / "p1_cut"
    shutil.copytree(p1, cut)
    cfg = load_config(str(cut / "metadata" / "generation_config.yaml"))
    w = DatasetWriter(cut, schema_for(cfg), episodes_per_shard=cfg.generate.episodes_per_shard)
    w.rows = []
    w._write_index()
    for sh in (cut / "shards").glob("*/*.h5"):
        sh.unlink()
    r = _cli("merge", str(tmp_path / "m"), str(p0), str(cut))
    assert r.returncode == 0, r.stderr
    assert "parts [1] unfinished" in r.stdout and "flies what is missing" in r.stdout
