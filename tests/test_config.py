import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from rapid_app.config import FAMILIES, Config, ConfigError, dump_yaml, load_config, to_dict

ROOT = Path(__file__).resolve().parents[1]


def test_yaml_defaults_equal_dataclass_defaults():
    assert to_dict(load_config()) == to_dict(Config())
    # The repo copy and the packaged copy are the same file content.
    assert (ROOT / "configs/default.yaml").read_text() == (ROOT / "rapid_app/configs/default.yaml").read_text()
    # ... and it names every key (a key left out would silently take the dataclass default).

    def keys(d, prefix=""):
        return {k for name, v in d.items() for k in (keys(v, f"{prefix}{name}.") if isinstance(v, dict) and v and
                                                   prefix != "scenes.families." and name != "families"
                                                   else {f"{prefix}{name}"})}

    written = yaml.safe_load((ROOT / "configs/default.yaml").read_text())
    assert keys(written) == keys(to_dict(Config()))


def test_spec_table_values():
    c = load_config()
    p = c.planner  # Table 2
    assert (p.v_max, p.a_max, p.j_max, p.omega_max, p.d_min, p.f_max) == (8.0, 10.0, 30.0, 4.0, 0.5, 35.0)
    assert p.bspline_degree == 3 and p.knot_dt == 0.1 and p.topo_paths == [3, 5]
    fam = c.scenes.families  # Table 3
    expected = {"office": [5, 10], "warehouse": [8, 15], "forest": [20, 40], "urban": [15, 25], "cave": [12, 18],
                "maze": [20, 30], "mine": [10, 15], "industrial": [25, 40], "ruins": [30, 50], "jungle": [40, 70]}
    assert {f: fam[f].density for f in FAMILIES} == expected
    assert fam["cave"].illuminance_lux == [5, 50] and fam["jungle"].fog == [0.0, 0.3]
    assert c.scenes.size_easy_medium == [50, 50, 10] and c.scenes.size_hard == [100, 100, 15]  # 3.4
    assert c.scenes.scale == [0.7, 1.5] and c.scenes.tree_tilt_max_deg == 15 and c.scenes.clearance == 0.5
    assert c.scenes.trap_share >= 0.10 and c.scenes.dynamic_share == 0.10  # Table 4, 7.3
    d = c.data  # Table 4
    assert (d.avg_velocity, d.logging_hz, d.controller_hz, d.timeout_s) == (7.0, 20.0, 50.0, 60.0)
    assert c.action.dr_range == [0.0, 0.8] and c.action.dt == 0.1  # Table 6
    r = c.randomization  # Table 14
    assert r.motor_tau == [0.015, 0.025] and r.mass == [1.0, 1.2]
    s = c.sensor  # Table 12, 3.5.1, 10.2.2
    assert (s.width, s.height, s.hfov_deg, s.baseline, s.min_range, s.max_range) == (640, 480, 72.0, 0.075, 0.3, 10.0)
    assert (s.sigma0, s.k_d, s.sigma0_low_light, s.dropout, s.specular_dropout) == (0.02, 0.001, 0.05, 0.05, 0.3)
    assert s.depth_mode == "sgm" and s.output_size == 64


@pytest.mark.parametrize("override, words", [
    ("scenes.families.forest.density=[-1, 5]", ["scenes.families.forest.density", "-1", "[0.0, 200.0]"]),
    ("planner.v_max=-2", ["planner.v_max", "-2", "0.1"]),
    ("scenes.bogus=1", ["unknown key", "scenes.bogus"]),
    ("scenes.families.lava={}", ["unknown key", "lava"]),
    ("action.horizon_n=2.5", ["action.horizon_n", "integer", "2.5"]),
    ("scenes.scale=[1.5, 0.7]", ["scenes.scale", "min > max"]),
    ("device=gpu", ["device", "gpu", "cuda:N"]),
    ("sensor.depth_mode=lidar", ["sensor.depth_mode", "lidar", "sgm"]),
    ("sensor.sgm_cost=adcensus", ["sensor.sgm_cost", "adcensus", "census", "ad_census"]),
    ("generate.drones=4096", ["generate.drones", "4096", "int32", "at most 3579"]),
    ("planner.knot_dt=0.02", ["planner.local_opt_precondition", "at most 64", "= 78", "knot_dt to >= 0.025"]),
    ("planner.esdf_rate_hz=7", ["planner.esdf_rate_hz", "7", "divide data.logging_hz", "20.0"]),
    ("planner.esdf_rate_hz=40", ["planner.esdf_rate_hz", "40", "divide data.logging_hz"]),
    ("sensor.rate_hz=10", ["sensor.rate_hz", "10", "equal data.logging_hz"]),
    ("planner.local_esdf_method=octree", ["planner.local_esdf_method", "octree", "wavefront"]),
    ("planner.unknown_space=maybe", ["planner.unknown_space", "maybe", "pessimistic"]),
])
def test_bad_values_name_key_value_and_range(override, words):
    with pytest.raises(ConfigError) as e:
        load_config(overrides=[override])
    for w in words:
        assert w in str(e.value)


def test_fine_knots_load_without_the_local_preconditioner():
    c = load_config(overrides=["planner.knot_dt=0.02", "planner.local_opt_precondition=0"])
    assert c.planner.knot_dt == 0.02 and c.planner.local_opt_precondition == 0.0


def test_logged_rgb_needs_the_rendered_rgb():
    with pytest.raises(ConfigError, match="generate.log_rgb: true needs sensor.rgb: true"):
        load_config(overrides=["generate.log_rgb=true", "sensor.rgb=false"])
    assert load_config(overrides=["generate.log_rgb=true"]).generate.log_rgb


def test_unknown_key_in_file(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("planner:\n  v_maxx: 3\n")
    with pytest.raises(ConfigError, match="unknown key 'planner.v_maxx'"):
        load_config(f)


def test_file_override_and_show_roundtrip(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("scenes:\n  families:\n    forest:\n      density: [25, 30]\nplanner:\n  v_max: 6\n")
    c = load_config(f)
    assert c.scenes.families["forest"].density == [25.0, 30.0] and c.planner.v_max == 6.0
    assert c.scenes.families["jungle"].density == [40.0, 70.0]  # untouched
    out = subprocess.run([sys.executable, "-m", "rapid_app.cli", "config", "show", "--config", str(f)],
                         capture_output=True, text=True, check=True).stdout
    again = tmp_path / "again.yaml"
    again.write_text(out)
    assert to_dict(load_config(again)) == to_dict(c)
    assert yaml.safe_load(dump_yaml(c))["planner"]["v_max"] == 6.0


def test_bad_config_file_exit_2(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("scenes: [1, 2\n")
    r = subprocess.run([sys.executable, "-m", "rapid_app.cli", "config", "show", "--config", str(f)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "not valid YAML" in r.stderr
    r = subprocess.run([sys.executable, "-m", "rapid_app.cli", "config", "show", "--config", str(tmp_path / "nope.yaml")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "cannot be read" in r.stderr


def test_every_field_declares_what_is_allowed():
    def walk(cls):
        for f in dataclasses.fields(cls):
            if dataclasses.is_dataclass(f.type) or f.name in ("families", "times_of_day", "family_weights",
                                                               "size_easy_medium", "size_hard", "device", "out"):
                continue
            meta = f.metadata
            assert meta.get("range") is not None or meta.get("pair") is not None or meta.get("choices"), \
                f"{cls.__name__}.{f.name} has no allowed range"
    from rapid_app import config as m
    for cls in (m.ScenesConfig, m.PlannerConfig, m.DataConfig, m.ActionConfig, m.RandomizationConfig, m.FamilyParams,
                m.SensorConfig, m.GenerateConfig):
        walk(cls)


def test_removed_keys_load_from_a_stored_config_and_are_refused_as_overrides(tmp_path):
    # A dataset started before randomization.{depth_noise_sigma, dropout, wind_speed} were
    # removed (they never acted) keeps them in metadata/generation_config.yaml: it must still
    # load (viewer, resume) and resume against today's config; a new override is refused.
    from rapid_app.config import REMOVED_KEYS
    from rapid_app.pipeline.run import _check_same_config

    old = to_dict(Config())
    old["randomization"].update(depth_noise_sigma=[0.02, 0.05], dropout=[0.1, 0.3], wind_speed=[0.0, 5.0])
    meta = tmp_path / "metadata"
    meta.mkdir()
    (meta / "generation_config.yaml").write_text(yaml.safe_dump(old))
    with pytest.warns(UserWarning) as rec:
        c = load_config(str(meta / "generation_config.yaml"))
    assert sorted(str(w.message).split("'")[1] for w in rec) == sorted(REMOVED_KEYS)
    assert to_dict(c) == to_dict(Config())
    _check_same_config(tmp_path, Config())  # no difference
    for key, where in REMOVED_KEYS.items():
        with pytest.raises(ConfigError, match=f"set {where.split()[0]}"):
            load_config(None, [f"{key}=[0.1, 0.2]"])
    # another changed key is still a difference
    cfg = Config()
    cfg.randomization.mass = [1.0, 1.3]
    with pytest.raises(Exception, match="randomization.mass"):
        _check_same_config(tmp_path, cfg)


def test_local_map_keys_reach_the_fleet():
    from rapid_app.mapping.local_map import resolve_esdf_method

    c = load_config(overrides=["planner.esdf_rate_hz=10", "planner.unknown_space=pessimistic"])
    assert c.planner.esdf_rate_hz == 10.0 and c.planner.unknown_space == "pessimistic"
    assert load_config().planner.local_esdf_method == "auto"
    # auto: the update measured fastest (docs/benchmarks.md); a named method stays itself.
    assert resolve_esdf_method("auto", "cpu", 4) == resolve_esdf_method("auto", "cpu", 1024) == "wavefront"
    assert resolve_esdf_method("auto", "cuda:0", 16) == "full"
    assert resolve_esdf_method("auto", "cuda:0", 1024) == "full"
    assert resolve_esdf_method("windowed", "cuda:0", 16) == "windowed"


def test_a_dataset_from_before_a_new_key_resumes_at_its_default(tmp_path):
    """A stored generation config without a key added since (generate.log_rgb) is the same
    config as one with the key at its default, and another one than the key set otherwise."""
    from rapid_app.dataset.writer import DatasetError
    from rapid_app.pipeline.run import _check_same_config

    (tmp_path / "metadata").mkdir()
    old = yaml.safe_load(dump_yaml(load_config()))
    del old["generate"]["log_rgb"]
    (tmp_path / "metadata" / "generation_config.yaml").write_text(yaml.safe_dump(old))
    _check_same_config(tmp_path, load_config())
    with pytest.raises(DatasetError, match="generate.log_rgb: False -> True"):
        _check_same_config(tmp_path, load_config(overrides=["generate.log_rgb=true"]))
