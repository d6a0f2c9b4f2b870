"""The rapid-app command line: scenes, config show, bench, and the exit-2 errors."""

import json
import subprocess
import sys

import cv2
import pytest

from scene_cache import scene


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "rapid_app.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_scenes_writes_registry_and_picture(tmp_path):
    out = tmp_path / "out"
    r = run("scenes", "--family", "forest", "--seed", "3", "--out", str(out), "--pixels", "400", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    reg = json.loads((out / "scene_registry.json").read_text())
    e = reg["scenes"]["forest_000003"]
    assert e["scene_hash"] == scene("forest", 3).scene_hash and e["family"] == "forest" and e["seed"] == 3
    img = cv2.imread(str(out / e["picture"]))
    assert img.shape == (400, 400, 3) and img.std() > 10
    # A second run adds to the registry instead of replacing it.
    r = run("scenes", "--family", "maze", "--seed", "3", "--out", str(out), "--no-picture", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    reg = json.loads((out / "scene_registry.json").read_text())
    assert set(reg["scenes"]) == {"forest_000003", "maze_000003"}
    assert not list(out.glob(".*tmp*"))


@pytest.mark.parametrize("args, words", [
    (["scenes", "--family", "lava"], ["invalid choice", "lava"]),
    (["scenes", "--family", "forest", "--density", "-3"], ["--density", "-3"]),
    (["scenes", "--family", "forest", "--set", "scenes.families.forest.density=[-2, 10]"],
     ["scenes.families.forest.density", "-2"]),
    (["scenes", "--family", "forest", "--count", "0"], ["--count"]),
    (["scenes", "--family", "forest", "--device", "cuda:7"], ["cuda:7"]),
    (["bench", "nosuch"], ["unknown benchmark", "nosuch"]),
    (["bench", "voxelize", "--size", "1x1x1"], ["unknown size", "1x1x1", "125x125x25"]),
    (["config", "show", "--set", "planner.nope=1"], ["unknown key", "planner.nope"]),
])
def test_bad_input_exits_2_with_clear_message(args, words, tmp_path):
    r = run(*args, "--out", str(tmp_path / "o")) if args[0] == "scenes" else run(*args)
    assert r.returncode == 2, (r.returncode, r.stderr)
    for w in words:
        assert w in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o" / "scene_registry.json").exists()


def test_runs_from_any_directory_on_the_packaged_default(tmp_path):
    # No --config: the default comes from the package data, whatever the working directory.
    r = run("scenes", "--family", "maze", "--seed", "1", "--no-picture", "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "scene_registry.json").exists()


def test_corrupt_registry_and_small_maps_exit_2(tmp_path):
    (tmp_path / "scene_registry.json").write_text("{not json")
    r = run("scenes", "--family", "maze", "--no-picture", "--out", str(tmp_path))
    assert r.returncode == 2 and "not valid JSON" in r.stderr and "Traceback" not in r.stderr
    r = run("scenes", "--family", "cave", "--out", str(tmp_path / "x"), "--set", "scenes.size_easy_medium=[8, 8, 10]")
    assert r.returncode == 2 and "scenes.size_easy_medium" in r.stderr and "[40, 1000]" in r.stderr


def test_unwritable_output_directory_exits_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = run("scenes", "--family", "office", "--out", str(blocker / "sub"))
    assert r.returncode == 2 and "not writable" in r.stderr and str(blocker / "sub") in r.stderr


def test_help_reads_well():
    r = run("--help")
    assert r.returncode == 0 and "scenes" in r.stdout and "bench" in r.stdout and "config" in r.stdout
    for cmd in ("generate", "scenes", "bench"):
        r = run(cmd, "--help")
        assert r.returncode == 0 and "--device" in r.stdout
    r = run("fly")  # no such command
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_config_show_prints_effective_config():
    r = run("config", "show", "--set", "planner.v_max=6", "--format", "json")
    assert r.returncode == 0
    cfg = json.loads(r.stdout)
    assert cfg["planner"]["v_max"] == 6.0 and cfg["scenes"]["families"]["jungle"]["density"] == [40.0, 70.0]


def test_bench_json_reports_device_sizes_median_and_ratio():
    r = run("bench", "voxelize", "scenes", "--quick", "--repeats", "2", "--format", "json", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["device"] == "cpu"
    rows = {(x["benchmark"], x["size"]): x for x in res["results"]}
    v = rows[("voxelize", "125x125x25")]
    assert v["median_s"] > 0 and v["iqr_s"] >= 0 and v["peer"] == "numpy stamp" and v["ratio"] > 0
    assert "M voxels" in v["work"]
    assert rows[("scenes", "office:1")]["median_s"] > 0
    r = run("bench", "--list")
    assert r.returncode == 0 and "voxelize" in r.stdout and "500x500x75" in r.stdout


def test_bench_global_plan_applies_the_set_overrides():
    """--set reaches the config-driven benchmarks: one class a query when every difficulty's
    K is 1 (the packaged default gives warehouse queries 3-4); the JSON records it."""
    args = ("bench", "global-plan", "--size", "warehouse", "--repeats", "1", "--warmup", "0", "--format", "json",
            "--device", "cpu")
    over = [x for k in ("easy", "medium", "hard") for x in ("--set", f"planner.topo_k_{k}=1")]
    r = run(*args, *over)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["overrides"] == [f"planner.topo_k_{k}=1" for k in ("easy", "medium", "hard")]
    d = res["results"][0]["details"]
    assert d["classes per query"] == 1.0
    # One class a query: the time per feasible trajectory is the query's own, for each
    # query that has one.
    pt, q = d["per feasible trajectory"], d["queries"]
    assert pt["n"] == round(d["queries with a feasible class"] * q["n"])
    if pt["n"] == q["n"]:
        assert pt["median_ms"] == pytest.approx(q["median_ms"])
    # one class cannot duplicate another: every feasible one is distinct
    assert d["distinct feasible classes per query"] == d["queries with a feasible class"]
    assert d["per distinct feasible trajectory"] == pt
    r = run(*args)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["results"][0]["details"]["classes per query"] > 1.0


def test_bench_mapping_group_runs_and_skips_heavy_sizes_on_cpu():
    r = run("bench", "mapping", "--quick", "--repeats", "1", "--warmup", "0", "--no-peer", "--format", "json",
            "--device", "cpu")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["results"]
    names = {x["benchmark"] for x in rows}
    assert names == {"esdf", "esdf-incremental", "occupancy", "local-esdf", "local-fleet"}
    assert all(x["median_s"] > 0 for x in rows if "skipped" not in x)
    r = run("bench", "esdf", "--repeats", "1", "--warmup", "0", "--no-peer", "--format", "json", "--device", "cpu")
    skipped = [x for x in json.loads(r.stdout)["results"] if "skipped" in x]
    assert [x["size"] for x in skipped] == ["500x500x100"]


def test_bench_list_and_names_see_every_case_module():
    """The CLI loads the same case modules as run_benchmarks: sim and planner benchmarks
    are listed and can be named directly."""
    r = run("bench", "--list")
    assert r.returncode == 0
    for name in ("sim-fleet", "local-replan", "gate", "global-plan", "voxelize"):
        assert name in r.stdout, name
    r = run("bench", "sim-fleet", "--size", "1:graph", "--repeats", "1", "--warmup", "0", "--device", "cpu",
            "--format", "json")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["results"][0]["benchmark"] == "sim-fleet"


def test_resolve_device_names_and_keeps_the_cuda_memory_pool():
    from rapid_app.config import ConfigError
    from rapid_app.device import available_devices, resolve_device

    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") in available_devices()
    for bad in ("gpu", "cuda:x", "cuda:99"):
        with pytest.raises(ConfigError, match="device"):
            resolve_device(bad)
    if "cuda:0" in available_devices():
        import warp as wp

        assert resolve_device("cuda:0") == "cuda:0"
        if wp.is_mempool_supported("cuda:0"):  # freed image stacks stay in the pool
            assert wp.get_mempool_release_threshold("cuda:0") >= 0.5 * wp.get_device("cuda:0").total_memory
