"""Typed configuration with the spec's tables as defaults, loaded from YAML.

Sources of the defaults: Table 2 (planner), Table 3 (scene families), Section 3.4 and
Table 4 (environment and data generation), Table 6 (action space), Table 14 (domain
randomisation). ``configs/default.yaml`` spells out the same values and is shipped inside
the package (``rapid_app/configs/default.yaml``).

Every field declares what is allowed (a numeric range, a set of choices, or an ordered
pair inside a range); loading rejects unknown keys and bad values with a
:class:`ConfigError` naming the key, the value and what is allowed.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, get_type_hints

import yaml

FAMILIES = ("office", "warehouse", "forest", "urban", "cave", "maze", "mine", "industrial", "ruins", "jungle")
DIFFICULTY = {"office": "easy", "warehouse": "easy", "forest": "medium", "urban": "medium", "cave": "medium",
              "maze": "medium", "mine": "hard", "industrial": "hard", "ruins": "hard", "jungle": "hard"}
TIMES_OF_DAY = ("dawn", "noon", "dusk", "night")


class ConfigError(ValueError):
    """A configuration value or key that is not allowed; the message names both."""


# Keys that were in the config but never acted (each duplicated a key that does): a stored
# config that has them (a dataset's metadata/generation_config.yaml) still loads, without
# them and with a warning; an override that sets one is refused, naming where it lives.
REMOVED_KEYS = {
    "randomization.depth_noise_sigma": "sensor.sigma0 and sensor.sigma0_low_light",
    "randomization.dropout": "sensor.textureless_dropout and sensor.specular_dropout",
    "randomization.wind_speed": "sim.wind_light, sim.wind_strong and their shares",
}


def _f(default, *, range=None, choices=None, pair=None, doc=""):
    """A field with its allowed values: range=(lo, hi) inclusive, choices, or pair=(lo, hi)
    for an ordered [min, max] pair within (lo, hi)."""
    meta = {"range": range, "choices": choices, "pair": pair, "doc": doc}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: copy.deepcopy(d), metadata=meta)
    return field(default=default, metadata=meta)


INF = math.inf


@dataclass
class FamilyParams:
    """Table 3 row of one scene family."""

    density: list = _f([5.0, 10.0], pair=(0.0, 200.0), doc="obstacles per 100 m^2, [min, max]")
    illuminance_lux: list = _f([300.0, 500.0], pair=(0.0, 200000.0), doc="scene illuminance, [min, max] lux")
    fog: list = _f([0.0, 0.0], pair=(0.0, 1.0), doc="fog density, [min, max] (fraction)")
    rain_max: float = _f(0.0, range=(0.0, 1.0), doc="rain intensity upper bound")
    times_of_day: list = _f(list(TIMES_OF_DAY), doc="allowed times of day")


def _fam(density, lux, fog=(0.0, 0.0), rain=0.0, tod=TIMES_OF_DAY):
    return FamilyParams(density=[float(v) for v in density], illuminance_lux=[float(v) for v in lux],
                        fog=[float(v) for v in fog], rain_max=float(rain),
                        times_of_day=list(tod))


def _default_families() -> dict:
    # Table 3. Rain only where the table names it (forest "light", jungle "rain"); the
    # spec's global cap is U(0, 0.5) (section 3.4).
    return {
        "office": _fam((5, 10), (300, 500)),
        "warehouse": _fam((8, 15), (250, 600)),
        "forest": _fam((20, 40), (100, 50000), (0.0, 0.10), 0.2, ("dawn", "noon", "dusk")),
        "urban": _fam((15, 25), (1000, 50000), (0.0, 0.10), 0.0, ("noon", "dusk")),
        "cave": _fam((12, 18), (5, 50), (0.0, 0.20)),
        "maze": _fam((20, 30), (100, 400)),
        "mine": _fam((10, 15), (1, 20), (0.0, 0.10)),
        "industrial": _fam((25, 40), (500, 1000), (0.05, 0.15)),
        "ruins": _fam((30, 50), (50, 500), (0.0, 0.10), 0.0, ("dawn", "noon", "dusk")),
        "jungle": _fam((40, 70), (5000, 70000), (0.0, 0.30), 0.5, ("dawn", "noon", "dusk")),
    }


@dataclass
class ScenesConfig:
    """Procedural environments: Table 3, section 3.4, Table 4 and section 7.3."""

    families: dict = field(default_factory=_default_families, metadata={"doc": "Table 3 per family"})
    seed: int = _f(0, range=(0, 2**63 - 1), doc="base seed of the scene sequence")
    num_maps: int = _f(2000, range=(1, 10**7), doc="training maps (Table 4: 2,000-5,000)")
    family_weights: dict = _f({"easy": 0.2, "medium": 0.4, "hard": 0.4}, doc="Table 10 difficulty shares")
    size_easy_medium: list = _f([50.0, 50.0, 10.0], doc="map L x L x H (m), easy and medium")
    size_hard: list = _f([100.0, 100.0, 15.0], doc="map L x L x H (m), hard")
    clearance: float = _f(0.5, range=(0.0, 5.0), doc="Poisson-disk clearance d_min (m)")
    scale: list = _f([0.7, 1.5], pair=(0.01, 10.0), doc="per-object scale factor U(min, max)")
    tree_tilt_max_deg: float = _f(15.0, range=(0.0, 45.0), doc="max tree tilt from vertical (deg)")
    trap_share: float = _f(0.12, range=(0.0, 1.0), doc="share of maps with a hard trap (Table 4: >= 10%)")
    start_goal_distance: list = _f([30.0, 80.0], pair=(1.0, 1000.0), doc="start-goal distance U(min, max) (m)")
    start_goal_clearance: float = _f(0.5, range=(0.0, 5.0), doc="free-space margin of start and goal (m)")
    dynamic_share: float = _f(0.10, range=(0.0, 1.0), doc="share of episodes with moving obstacles (7.3)")
    dynamic_count: list = _f([1, 3], pair=(1, 100), doc="moving obstacles per such episode")
    linear_speed: list = _f([0.5, 3.0], pair=(0.0, 50.0), doc="linear obstacle speed (m/s), eq. 47")
    oscillation_amplitude: list = _f([1.0, 3.0], pair=(0.0, 50.0), doc="oscillation amplitude A (m), eq. 48")
    oscillation_omega: list = _f([0.1, 0.5], pair=(0.0, 20.0), doc="oscillation frequency (rad/s), eq. 48")
    sun_angular_diameter_deg: list = _f([0.5, 2.0], pair=(0.0, 10.0), doc="shadow sharpness (10.2.3)")
    dynamic_light_share: float = _f(0.2, range=(0.0, 1.0), doc="episodes with moving lights (10.2.3)")
    albedo: list = _f([0.1, 0.9], pair=(0.0, 1.0), doc="PBR albedo U(min, max) (eq. 78)")
    roughness: list = _f([0.2, 0.9], pair=(0.0, 1.0), doc="PBR roughness U(min, max)")
    metallic: list = _f([0.0, 0.3], pair=(0.0, 1.0), doc="PBR metallic U(min, max) (eq. 78)")
    metallic_metal: list = _f([0.7, 1.0], pair=(0.0, 1.0),
                              doc="metallic of glass and metal categories (our extension of eq. 78: "
                                  "Table 3's glass reflections, Table 14's specular dropout)")
    bare_metal_share: float = _f(0.1, range=(0.0, 1.0),
                                 doc="share of the metal-category objects (containers, tanks, cars, ...) that are bare "
                                     "metal (metallic_metal); the rest are painted, a dielectric (eq. 78, which has no "
                                     "specular material at all). Glass is always metallic_metal. 0.1: at 0.3 flights "
                                     "past bare metal failed sensor_ok on 42 % of their steps (docs/sensors.md)")
    glass_building_share: float = _f(0.1, range=(0.0, 1.0),
                                     doc="share of urban buildings with a glass facade (Table 3's glass; metallic_metal); "
                                         "0.1 (0.3 before 2026-12-21: see bare_metal_share)")


@dataclass
class PlannerConfig:
    """Table 2: Fast-Planner configuration."""

    esdf_resolution: float = _f(0.2, range=(0.1, 0.2), doc="ESDF voxel size (m)")
    esdf_rate_hz: float = _f(20.0, range=(1.0, 200.0),
                             doc="local-map update rate (Hz): every data.logging_hz / esdf_rate_hz logged steps "
                                 "the drone's latest frame is integrated and its ESDF updated (a whole divisor of "
                                 "the logging rate)")
    local_esdf_method: str = _f("auto", choices=["auto", "wavefront", "full", "windowed"],
                                doc="local-map ESDF update: the nearest-site wavefront, the full exact transform, "
                                    "or the windowed exact update; auto: the one measured fastest for the device "
                                    "and fleet size (rapid_app.mapping.local_map.resolve_esdf_method)")
    unknown_space: str = _f("optimistic", choices=["optimistic", "pessimistic"],
                            doc="UNKNOWN (never seen) voxels of the local maps enter the ESDF, and so every "
                                "planner query and gate, as free (optimistic) or occupied (pessimistic)")
    local_replan_hz: float = _f(10.0, range=(10.0, 20.0), doc="Table 4: 10-20 Hz")
    horizon_s: float = _f(1.5, range=(1.0, 2.0), doc="receding horizon T_h (s)")
    local_opt_iterations: int = _f(40, range=(1, 100000),
                                   doc="local replan: L-BFGS iterations per attempt (a fixed budget on the device)")
    local_opt_precondition: float = _f(0.1, range=(0.0, 1e6),
                                       doc="local replan: mu of L-BFGS's preconditioner M = 2 w_s D3'D3 + end-point "
                                           "Hessian + mu I (0: plain L-BFGS, which needs ~200 iterations)")
    local_opt_w_smooth: float = _f(10.0, range=(1e-6, 1e6),
                                   doc="local replan: weight of the jerk (third-difference) smoothness term; a "
                                       "retry multiplies it by 4")
    local_opt_w_feasibility: float = _f(300.0, range=(0.0, 1e9),
                                        doc="local replan: weight of the velocity, acceleration and jerk penalties "
                                            "(control points beyond 0.9 x the limits)")
    local_opt_w_end: float = _f(0.5, range=(0.0, 1e6),
                                doc="local replan: weight pulling the horizon's end point to the guide's point")
    local_opt_w_end_vel: float = _f(0.1, range=(0.0, 1e6),
                                    doc="local replan: weight pulling the horizon's end velocity to the guide's")
    v_max: float = _f(8.0, range=(0.1, 50.0), doc="m/s")
    a_max: float = _f(10.0, range=(0.1, 100.0), doc="m/s^2")
    j_max: float = _f(30.0, range=(0.1, 1000.0), doc="m/s^3")
    omega_max: float = _f(4.0, range=(0.1, 50.0), doc="body rate (rad/s)")
    d_min: float = _f(0.5, range=(0.0, 5.0), doc="min clearance (m)")
    f_max: float = _f(35.0, range=(1.0, 500.0), doc="max thrust (N)")
    bspline_degree: int = _f(3, range=(3, 3), doc="cubic B-splines")
    knot_dt: float = _f(0.1, range=(0.01, 1.0), doc="B-spline knot span (s)")
    topo_paths: list = _f([3, 5], pair=(1, 20), doc="topological paths per query")
    global_trajectories_per_map: list = _f([5, 10], pair=(1, 100), doc="Table 4")
    f_min: float = _f(5.0, range=(0.0, 500.0), doc="min thrust (N), section 3.6.1")
    heading_speed_min: float = _f(0.5, range=(0.0, 10.0),
                                  doc="ours: below this horizontal speed (m/s) the heading is held (yaw rate 0)")
    lambda_time: float = _f(10.0, range=(0.0, 10000.0), doc="eq. 1 time weight (Fast-Planner's w_time)")
    kino_resolution: float = _f(0.5, range=(0.02, 2.0),
                                doc="closed-set position grid (m); Algorithm 1 says 0.2, see docs/planner.md")
    kino_durations: list = _f([0.5, 0.5], pair=(0.01, 5.0), doc="primitive durations tried (s): [short, long]")
    kino_acc_levels: int = _f(2, range=(1, 5), doc="acceleration levels per half axis (inputs a_max * k / L)")
    kino_max_expansions: int = _f(20000, range=(1, 10**8), doc="search budget (nodes expanded)")
    kino_geodesic_heuristic: bool = _f(True, choices=[True, False],
                                       doc="raise the heuristic's time bound by a coarse obstacle-aware path length")
    kino_heuristic_weight: float = _f(5.0, range=(1.0, 20.0), doc="weighted A* factor (1: admissible A*; Fast-Planner uses 5)")
    kino_goal_tolerance: float = _f(0.3, range=(0.0, 10.0), doc="epsilon_goal of Algorithm 1 (m)")
    kino_yaw_rate_max: float = _f(3.0, range=(0.1, 1e6),
                                  doc="largest turn rate of the heading along the search's primitives and shot (rad/s; "
                                      "the gate's omega_max less a margin for the roll and pitch rates; 1.0e+6: none)")
    kino_shot_radius: float = _f(10.0, range=(0.0, 1000.0), doc="try the analytic shot within this distance (m)")
    guide_tube: float = _f(2.0, range=(0.1, 100.0), doc="max distance of the search from a guide path (m)")
    lambda_obs: list = _f([0.5, 2.0], pair=(0.0, 100.0), doc="obstacle weight U(min, max) per episode (7.2.2)")
    opt_w_smooth: float = _f(1.0, range=(0.0, 1e6), doc="lambda_s of eq. 10")
    opt_w_collision: float = _f(20.0, range=(0.0, 1e6), doc="lambda_c of eq. 10 (times lambda_obs)")
    opt_w_feasibility: float = _f(0.1, range=(0.0, 1e6), doc="lambda_d of eq. 10 (velocity, acc, jerk terms)")
    opt_clearance_margin: float = _f(0.3, range=(0.0, 5.0), doc="eq. 12 uses d_min + this (m)")
    opt_max_iter: int = _f(200, range=(1, 100000), doc="L-BFGS iterations per optimisation")
    opt_precondition: float = _f(0.01, range=(0.0, 1e6),
                                 doc="mu of L-BFGS's smoothness preconditioner M = 2 lambda_s D2'D2 + mu I "
                                     "(0: plain L-BFGS)")
    opt_ftol: float = _f(1e-4, range=(0.0, 1.0), doc="L-BFGS stops when the cost falls by less than this share "
                                                     "in an iteration (the gate judges the result)")
    opt_retries: int = _f(3, range=(0, 20), doc="Algorithm 4 line 26 retries")
    opt_retry_factor: float = _f(0.85, range=(0.1, 0.99), doc="v_max factor per retry")
    opt_retime_steps: int = _f(3, range=(0, 20),
                               doc="before re-optimising, the optimised spline slowed by 1 / opt_retry_factor up "
                                   "to this many times (time reallocation, no new optimisation)")
    opt_retime_margin: float = _f(0.9, range=(0.1, 1.0),
                                  doc="a re-timed spline is kept when the quantity that failed is within this share "
                                      "of its limit (room for the local replanner that follows it)")
    gate_samples_per_span: int = _f(10, range=(1, 1000), doc="feasibility samples per knot span")
    topo_k_easy: int = _f(5, range=(1, 50), doc="topological classes K per query, easy families (7.1.1: 3-5)")
    topo_k_medium: int = _f(8, range=(1, 50), doc="K, medium families (7.1.1: 5-8)")
    topo_k_hard: int = _f(10, range=(1, 50), doc="K, hard families (7.1.1: 6-10)")
    topo_max_samples: int = _f(1000, range=(1, 10**6), doc="roadmap samples per query (Algorithm 2's N_sample)")
    topo_sample_inflate: list = _f([3.0, 6.0, 2.0], range=(0.0, 100.0),
                                   doc="sampling box growth (m): along start-goal, lateral, vertical (half-extents)")
    topo_max_raw_paths: int = _f(300, range=(1, 10**5), doc="roadmap paths enumerated by the depth-first search")
    topo_max_dfs_steps: int = _f(20_000_000, range=(1, 2**31 - 1),
                                 doc="step budget of that search (a step: one neighbour tried or one back-up; ~250 M "
                                     "a second on one CPU core): the paths found within it are kept")
    topo_vd_clearance: float = _f(0.25, range=(0.0, 5.0), doc="visibility threshold of the VD equivalence test (m)")
    topo_retract_steps: int = _f(-1, range=(-1, 100),
                                 doc="roadmap samples moved this many 0.25 m steps up the ESDF gradient (towards the "
                                     "medial axis: doorways, aisles) before use; -1: by family (office, maze, "
                                     "warehouse, ruins 3; others 0)")
    topo_length_ratio: float = _f(2.5, range=(1.0, 100.0), doc="drop classes longer than this x the shortest")


@dataclass
class DataConfig:
    """Table 4: data collection."""

    avg_velocity: float = _f(7.0, range=(0.1, 50.0), doc="m/s")
    logging_hz: float = _f(20.0, range=(1.0, 200.0))
    controller_hz: float = _f(50.0, range=(1.0, 1000.0))
    physics_hz: float = _f(500.0, range=(50.0, 10000.0))
    episode_duration_s: list = _f([20.0, 60.0], pair=(0.0, 3600.0), doc="complete episodes only")
    timeout_s: float = _f(60.0, range=(1.0, 3600.0))
    perturbation_rad: float = _f(0.3, range=(0.0, 3.1416), doc="roll/yaw perturbation +- (rad)")
    drone_mass_kg: float = _f(1.1, range=(0.05, 100.0), doc="nominal platform mass (Table 4)")


@dataclass
class ActionConfig:
    """Table 6: cylindrical action space."""

    dr_range: list = _f([0.0, 0.8], pair=(0.0, 10.0), doc="waypoint step (m)")
    horizon_n: int = _f(10, range=(10, 20), doc="waypoints per action")
    horizon_n_range: list = _f([10, 20], pair=(1, 100))
    dt: float = _f(0.1, range=(0.01, 1.0), doc="time per waypoint (s)")
    cone_length: float = _f(5.0, range=(0.1, 50.0), doc="eq. 31 forward cone length (m)")
    cone_half_angle_deg: float = _f(30.0, range=(1.0, 90.0), doc="eq. 31 cone half-angle (deg)")
    horizon_clearance: list = _f([3.0, 6.0], pair=(0.0, 100.0), doc="eq. 30 d_clear thresholds (m)")
    horizon_speed: list = _f([5.0, 6.0], pair=(0.0, 100.0), doc="eq. 30 speed thresholds (m/s): long, short")
    straight_heading: float = _f(0.1, range=(0.0, 3.1416), doc="eq. 34: |dpsi| at or below this is straight (rad)")
    clear_speed_distance: list = _f([1.0, 2.0], pair=(0.0, 100.0), doc="eq. 35 clearance thresholds (m)")
    clear_speed_factor: list = _f([0.5, 0.75], pair=(0.0, 1.0), doc="eq. 35 speed factors of v_max")
    speed_cap_to_path: bool = _f(True, choices=[True, False],
                                 doc="ours: the speed profile never exceeds the trajectory's own speed")


@dataclass
class RandomizationConfig:
    """Table 14: domain randomisation of the dynamics, per episode. Table 14's other rows
    live where they act: depth noise sigma in [0.02, 0.05] m is sensor.sigma0 (0.02) and
    sensor.sigma0_low_light (0.05), dropout of 10-30 % of pixels sensor.textureless_dropout
    and sensor.specular_dropout, wind of 0-5 m/s sim.wind_* (7.4.2)."""

    gain_scale: float = _f(0.15, range=(0.0, 1.0), doc="controller gains +- fraction")
    motor_tau: list = _f([0.015, 0.025], pair=(0.0, 1.0), doc="first-order motor lag (s)")
    mass: list = _f([1.0, 1.2], pair=(0.05, 100.0), doc="kg")
    inertia_scale: float = _f(0.10, range=(0.0, 1.0), doc="+- fraction")


@dataclass
class SensorConfig:
    """Depth camera (section 3.5, Table 12) and its noise model (10.2.2). Intrinsics are
    derived from the horizontal FOV (rapid_kernels.camera): fx = fy = 440.4 px at 640 px."""

    width: int = _f(640, range=(16, 4096), doc="raw image width (px)")
    height: int = _f(480, range=(16, 4096), doc="raw image height (px)")
    hfov_deg: float = _f(72.0, range=(10.0, 170.0), doc="horizontal field of view (deg)")
    baseline: float = _f(0.075, range=(0.01, 1.0), doc="stereo baseline (m)")
    min_range: float = _f(0.3, range=(0.0, 5.0), doc="m")
    max_range: float = _f(10.0, range=(0.5, 100.0), doc="m")
    rate_hz: float = _f(20.0, range=(1.0, 200.0))
    output_size: int = _f(64, choices=[64, 128], doc="downsampled depth for training (px)")
    depth_mode: str = _f("sgm", choices=["sgm", "analytic"], doc="stereo matching or ray-cast + eq. 77 noise")
    num_disparities: int = _f(64, choices=[64, 128],
                              doc="SGM disparity range 0 .. n - 1 (px); 64 sees no nearer than f b / 63 (0.52 m at "
                                  "640x480), 128 reaches 0.26 m at twice the matching cost")
    sigma0: float = _f(0.02, range=(0.0, 1.0), doc="eq. 77 base noise (m)")
    k_d: float = _f(0.001, range=(0.0, 0.1), doc="eq. 77 depth-proportional noise")
    sigma0_low_light: float = _f(0.05, range=(0.0, 1.0), doc="sigma0 below low_light_lux (m)")
    low_light_lux: float = _f(100.0, range=(0.0, 1e6))
    dropout: float = _f(0.05, range=(0.0, 1.0), doc="random dropout share (3.5.1)")
    specular_dropout: float = _f(0.30, range=(0.0, 1.0), doc="extra dropout where metallic > specular_metallic")
    specular_metallic: float = _f(0.7, range=(0.0, 1.0))
    textureless_dropout: float = _f(0.10, range=(0.0, 1.0), doc="dropout where |grad I| < textureless_gradient")
    textureless_gradient: float = _f(5.0, range=(0.0, 255.0))
    ir_projector_lux_m2: float = _f(30.0, range=(0.0, 1e5),
                                    doc="the Oak-D Pro's IR dot projector (active stereo): its dots' irradiance at 1 m "
                                        "(lux m^2, ours), seen by the stereo pair over the scene's illuminance; it "
                                        "gives SGM texture in the dark to a few metres and fades in daylight; 0 = off")
    sgm_cost: str = _f("census", choices=["census", "ad_census"],
                       doc="SGM matching cost (rapid_kernels.sgm.SgmParams.cost): the 32-bit census, or census + "
                           "min(|floor(boxL / 27) - floor(boxR / 27)|, 16) on the 3x3 box sums (fewer bad pixels on "
                           "most test rows, CPU-measured in docs/sensors.md; the integer term's GPU speed is not yet "
                           "measured, the float term it replaced ran 2.7x the census's time on an H200)")
    sgm_dropouts: str = _f("specular", choices=["specular", "all", "none"],
                           doc="which of the emulated dropouts (10.2.2) sgm mode also draws: SGM itself fails on "
                               "texture-poor surfaces (the random and textureless terms emulate it for the analytic "
                               "mode), but the renderer has no reflections for it to fail on (specular)")
    edge_jump_m: float = _f(2.0, range=(0.0, 100.0), doc="edge fattening at depth jumps above this (m)")
    frame_delay_s: float = _f(0.05, range=(0.0, 1.0), doc="depth latency (10.2.2), whole frames at rate_hz; 0 = off")
    motion_blur_px_per_mps: float = _f(0.3, range=(0.0, 10.0), doc="blur sigma (px) per m/s of speed, ours")
    rolling_shutter_s: float = _f(0.03, range=(0.0, 0.2))
    shading: str = _f("pbr", choices=["pbr", "lambert"], doc="Lambert x (1 - metallic) + GGX specular, or Lambert only")
    rgb: bool = _f(True, choices=[True, False], doc="render the left camera's RGB image (3.5.3) with each frame "
                                                     "(generate renders it only where generate.log_rgb logs it)")
    rain: bool = _f(True, choices=[True, False], doc="rain streaks at the scene's rain intensity on both eyes (and RGB)")
    rain_drops: int = _f(1500, range=(0, 100000), doc="drops in 0.3-3 m per frame at rain intensity 1, ours")
    rain_alpha: float = _f(0.35, range=(0.0, 1.0), doc="max streak opacity, ours")
    rain_exposure_s: float = _f(0.008, range=(0.0005, 0.05), doc="exposure: streak length = fall speed x this")
    imu_rate_hz: float = _f(200.0, range=(10.0, 2000.0), doc="IMU rate (3.5)")
    sigma_acc: float = _f(0.01, range=(0.0, 10.0), doc="accelerometer white noise (m/s^2)")
    sigma_gyro: float = _f(0.001, range=(0.0, 1.0), doc="gyroscope white noise (rad/s)")
    bias_acc_rw: float = _f(0.001, range=(0.0, 1.0), doc="accelerometer bias random walk (m/s^2/sqrt(s)), ours")
    bias_gyro_rw: float = _f(0.0001, range=(0.0, 1.0), doc="gyroscope bias random walk (rad/s/sqrt(s)), ours")


@dataclass
class GenerateConfig:
    """``rapid-app generate``: where and how the dataset is written (spec 8.2)."""

    out: str = _f("rapid_v2_dataset", doc="dataset directory (created; an existing one is resumed)")
    compression: str = _f("lz4", choices=["lz4", "gzip", "none"], doc="HDF5 filter; gzip needs no plugin to read")
    episodes_per_shard: int = _f(150, range=(1, 100000), doc="spec 8.2.1: ~100-200")
    max_shard_gb: float = _f(2.0, range=(0.0011, 2.0), doc="spec 8.2.1: at most 2 GB (at least 1 MiB)")
    families: list = _f([], choices=list(FAMILIES), doc="restrict the run to these families (empty: all ten, "
                                                            "Table 10 shares)")
    max_episodes: int = _f(0, range=(0, 10**9), doc="stop after this many committed episodes (0: the whole plan)")
    depth_history_k: int = _f(4, range=(1, 16), doc="K depth frames in the state (Table 5: 3-5)")
    motion_history_l: int = _f(8, range=(1, 64), doc="L motion-history rows (Table 5: 5-10)")
    log_bev: bool = _f(True, choices=[True, False], doc="store the 100 x 100 local ESDF BEV per step")
    log_rgb: bool = _f(False, choices=[True, False],
                       doc="store the left camera's RGB per step (3.5.3; sensor.width x height x 3 uint8, synchronised "
                           "with depth_seq's newest frame). Off by default: at 640x480 it is ~0.9 MB a step, about "
                           "100x the rest of a step (Table 8's 150-750 GB has no room for it)")
    min_episode_s: float = _f(5.0, range=(0.0, 3600.0), doc="episode QC minimum duration (eq. 71)")
    min_valid_ratio: float = _f(0.95, range=(0.0, 1.0), doc="episode QC valid-step ratio (eq. 72)")
    cycle_families: bool = _f(False, choices=[True, False],
                              doc="map i gets families[i % n] instead of Table 10's tier shares")
    drones: int = _f(64, range=(1, 100000), doc="drones in flight at once: consecutive maps' episodes share fleets of "
                                                "at most this many")
    plan_workers: int = _f(-1, range=(-1, 256), doc="processes planning maps ahead of the fleet, on the CPU "
                                                     "(0: in the generating process; -1: cores - 1, at most 8); "
                                                     "the dataset does not depend on it")
    spill_gb: float = _f(-1.0, range=(-1.0, 1e6),
                         doc="image fields of a fleet's step records (depth frames, BEV) go to scratch files "
                             "under the output dir while it flies once they would exceed this many GB (-1: a "
                             "quarter of physical memory); the dataset does not depend on it")
    part_index: int = _f(0, range=(0, 4095), doc="this run flies part part_index of part_count (--part K/N): the "
                                                 "work plan's fleets k with k % part_count == part_index")
    part_count: int = _f(1, range=(1, 4096), doc="parts the work plan is split into, one run each (GPUs, nodes); "
                                                 "rapid-app merge joins their directories into the single run's "
                                                 "dataset")
    expert_map_depth: str = _f("analytic", choices=["analytic", "sensor"],
                               doc="depth the expert's local map integrates: analytic (ray cast + eq. 77 noise + "
                                   "artefacts) or sensor (the logged depth, e.g. SGM)")


@dataclass
class SimConfig:
    """Quadrotor fleet in Newton (3.6, 7.4, 10.3; rapid_app.sim, docs/sim.md). Rates are
    data.physics_hz / data.controller_hz; per-episode ranges live in ``randomization``."""

    thrust_range: list = _f([5.0, 35.0], pair=(0.0, 1000.0), doc="collective thrust limits (N), eq. 89")
    rate_limit: float = _f(4.0, range=(0.01, 100.0), doc="body-rate command clip (rad/s), eq. 90")
    rate_loop_gain: float = _f(40.0, range=(0.1, 1000.0), doc="body-rate inner loop bandwidth (1/s), ours")
    torque_limit: list = _f([1.0, 1.0, 0.3], range=(0.0, 100.0), doc="body torque clip (N m), ours")
    inertia: list = _f([0.00971, 0.00971, 0.01922], range=(1e-6, 100.0),
                       doc="nominal inertia diagonal (kg m^2) of the 1.1 kg airframe, see docs/sim.md")
    motor_tau: float = _f(0.02, range=(0.0005, 1.0), doc="nominal motor lag (s), 3.6.1")
    kp: list = _f([5.0, 5.0, 8.0], range=(0.0, 1000.0), doc="nominal position gain (1/s^2), eq. 87")
    kv: list = _f([3.0, 3.0, 4.0], range=(0.0, 1000.0), doc="nominal velocity gain (1/s), eq. 87")
    kr: list = _f([2.5, 2.5, 1.5], range=(0.0, 1000.0), doc="nominal attitude gain (1/s), eq. 87")
    attitude_gain_scale: float = _f(0.10, range=(0.0, 1.0), doc="K_R sigma fraction, eq. 86")
    wind_light_share: float = _f(0.3, range=(0.0, 1.0), doc="episodes with light wind (7.4.2)")
    wind_strong_share: float = _f(0.1, range=(0.0, 1.0), doc="episodes with strong wind (7.4.2)")
    wind_light: list = _f([1.0, 3.0], pair=(0.0, 50.0), doc="light wind speed (m/s)")
    wind_strong: list = _f([3.0, 5.0], pair=(0.0, 50.0), doc="strong wind speed (m/s)")
    turbulence: bool = _f(True, choices=[True, False], doc="Dryden turbulence on top of the mean wind")
    air_density: float = _f(1.225, range=(0.0, 10.0), doc="kg/m^3, eq. 51")
    drag_cd: float = _f(0.5, range=(0.0, 10.0), doc="eq. 51")
    drag_area: float = _f(0.04, range=(0.0, 10.0), doc="m^2, eq. 51")
    vio_drift_rate: float = _f(0.08, range=(0.0, 100.0), doc="VIO drift (m/min), Table 15 real v2")
    vio_sigma_pos: float = _f(0.01, range=(0.0, 10.0), doc="VIO position noise (m), ours")
    vio_sigma_vel: float = _f(0.02, range=(0.0, 10.0), doc="VIO velocity noise (m/s), ours")
    vio_sigma_att: float = _f(0.005, range=(0.0, 1.0), doc="VIO attitude noise (rad), ours")
    vio_drift_walk: float = _f(1e-4, range=(0.0, 1.0), doc="drift velocity random walk (m/s/sqrt(s)), ours")
    collision_distance: float = _f(0.3, range=(0.0, 10.0), doc="terminal: true ESDF distance below this (m)")
    controller_feedback: str = _f("truth", choices=["truth", "vio"], doc="state the controller sees")


@dataclass
class Config:
    device: str = _f("auto", doc="auto | cpu | cuda:N")
    scenes: ScenesConfig = field(default_factory=ScenesConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    data: DataConfig = field(default_factory=DataConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    generate: GenerateConfig = field(default_factory=GenerateConfig)


# ---- validation ------------------------------------------------------------------------
def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_scalar(key: str, value, typ, meta: dict):
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if typ is int:
        if not (isinstance(value, int) and not isinstance(value, bool)):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
    elif typ is float:
        if not _is_num(value) or not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        value = float(value)
    elif typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
    rng = meta.get("range")
    if rng is not None and not (rng[0] <= value <= rng[1]):
        raise ConfigError(f"{key}: {value!r} is out of range; allowed {rng[0]} <= {key.split('.')[-1]} <= {rng[1]}")
    ch = meta.get("choices")
    if ch is not None and value not in ch:
        raise ConfigError(f"{key}: {value!r} is not allowed; choose one of {', '.join(map(str, ch))}")
    return value


def _check_pair(key: str, value, meta: dict, default):
    lo, hi = meta["pair"]
    want_int = all(isinstance(d, int) for d in default)
    if not isinstance(value, (list, tuple)) or len(value) != 2 or not all(_is_num(v) for v in value):
        raise ConfigError(f"{key}: expected a [min, max] pair of numbers, got {value!r}")
    if want_int and not all(isinstance(v, int) for v in value):
        raise ConfigError(f"{key}: expected a [min, max] pair of integers, got {value!r}")
    a, b = value
    if not (lo <= a <= hi and lo <= b <= hi):
        raise ConfigError(f"{key}: {list(value)!r} is out of range; both ends must lie in [{lo}, {hi}]")
    if a > b:
        raise ConfigError(f"{key}: {list(value)!r} has min > max; write it as [min, max]")
    return [type(d)(v) for d, v in zip(default, value)]


def _build(cls, data: Any, prefix: str):
    """Instantiate dataclass ``cls`` from ``data`` (a mapping), starting from its defaults."""
    obj = cls()
    if data is None:
        return obj
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix or 'config'}: expected a mapping, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in data.items():
        full = f"{prefix}.{key}" if prefix else str(key)
        if key not in fields and full in REMOVED_KEYS:
            warnings.warn(f"config key '{full}' is ignored: it never had an effect and is no longer a key "
                          f"(set {REMOVED_KEYS[full]} instead)", stacklevel=2)
            continue
        if key not in fields:
            raise ConfigError(f"unknown key '{full}'; allowed keys here: {', '.join(fields)}")
        f = fields[key]
        typ = hints[key]
        default = getattr(obj, key)
        if dataclasses.is_dataclass(typ):
            setattr(obj, key, _build(typ, value, full))
        elif key == "families" and cls is ScenesConfig:
            setattr(obj, key, _build_families(value, full, default))
        elif f.metadata.get("pair") is not None:
            setattr(obj, key, _check_pair(full, value, f.metadata, default))
        elif isinstance(default, dict):
            setattr(obj, key, _check_dict(full, value, default))
        elif isinstance(default, list) and f.metadata.get("choices"):
            setattr(obj, key, _check_choice_list(full, value, f.metadata["choices"]))
        elif isinstance(default, list):
            setattr(obj, key, _check_list(full, value, default))
        else:
            setattr(obj, key, _check_scalar(full, value, typ, f.metadata))
    return obj


def _check_dict(key: str, value, default: dict) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(f"{key}: expected a mapping, got {value!r}")
    out = dict(default)
    for k, v in value.items():
        if k not in default:
            raise ConfigError(f"unknown key '{key}.{k}'; allowed keys here: {', '.join(default)}")
        out[k] = _check_scalar(f"{key}.{k}", v, float, {"range": (0.0, 1.0)})
    return out


def _check_choice_list(key: str, value, choices) -> list:
    if not isinstance(value, (list, tuple)) or any(v not in choices for v in value):
        raise ConfigError(f"{key}: {value!r} is not a list of allowed values ({', '.join(map(str, choices))})")
    return list(value)


def _check_list(key: str, value, default: list) -> list:
    if not isinstance(value, (list, tuple)) or len(value) != len(default) or not all(_is_num(v) for v in value):
        raise ConfigError(f"{key}: expected a list of {len(default)} numbers, got {value!r}")
    if any(v <= 0 for v in value):
        raise ConfigError(f"{key}: {list(value)!r}: every entry must be > 0")
    return [float(v) for v in value]


def _build_families(value, key: str, default: dict) -> dict:
    if not isinstance(value, dict):
        raise ConfigError(f"{key}: expected a mapping of family -> parameters, got {value!r}")
    out = copy.deepcopy(default)
    for fam, params in value.items():
        if fam not in FAMILIES:
            raise ConfigError(f"unknown scene family '{fam}' in {key}; families: {', '.join(FAMILIES)}")
        if not isinstance(params, dict):
            raise ConfigError(f"{key}.{fam}: expected a mapping, got {params!r}")
        out[fam] = _merge(out[fam], params, f"{key}.{fam}")
        tods = out[fam].times_of_day
        if not tods or any(t not in TIMES_OF_DAY for t in tods):
            raise ConfigError(f"{key}.{fam}.times_of_day: {tods!r}; allowed entries: {', '.join(TIMES_OF_DAY)}")
    return out


def _merge(obj, data: dict, prefix: str):
    """Apply ``data`` onto an existing dataclass instance (validated like _build)."""
    fresh = copy.deepcopy(obj)
    fields = {f.name: f for f in dataclasses.fields(obj)}
    for key, value in data.items():
        full = f"{prefix}.{key}"
        if key not in fields:
            raise ConfigError(f"unknown key '{full}'; allowed keys here: {', '.join(fields)}")
        f = fields[key]
        if key == "times_of_day":
            if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"{full}: expected a list of names, got {value!r}")
            setattr(fresh, key, list(value))
        elif f.metadata.get("pair") is not None:
            setattr(fresh, key, _check_pair(full, value, f.metadata, getattr(fresh, key)))
        else:
            setattr(fresh, key, _check_scalar(full, value, get_type_hints(type(obj))[key], f.metadata))
    return fresh


def _validate_cross(cfg: Config):
    w = cfg.scenes.family_weights
    if abs(sum(w.values()) - 1.0) > 1e-6:
        raise ConfigError(f"scenes.family_weights: {w!r} must sum to 1")
    for name in ("size_easy_medium", "size_hard"):
        s = getattr(cfg.scenes, name)
        if s[0] != s[1]:
            raise ConfigError(f"scenes.{name}: {s!r}: maps are square, L x L x H with equal first two entries")
        if s[0] < 40.0 or s[0] > 1000.0:
            raise ConfigError(f"scenes.{name}: {s!r}: side L must be in [40, 1000] m (layouts need room)")
        if s[2] < 6.0 or s[2] > 100.0:
            raise ConfigError(f"scenes.{name}: {s!r}: height must be in [6, 100] m")
    if not cfg.generate.part_index < cfg.generate.part_count:
        raise ConfigError(f"generate.part_index: {cfg.generate.part_index} must be below generate.part_count = "
                          f"{cfg.generate.part_count} (parts 0..{cfg.generate.part_count - 1})")
    if -1.0 < cfg.generate.spill_gb < 0.0:
        raise ConfigError(f"generate.spill_gb: {cfg.generate.spill_gb!r}: use -1 (a quarter of memory) or a size >= 0")
    # A fleet's local maps (LocalMapFleet: 100 x 100 x 30 voxels each) share one wavefront
    # ESDF, whose queue entries index two key channels in int32 (WavefrontEsdf refuses more).
    voxels = 100 * 100 * 30
    if 2 * cfg.generate.drones * voxels >= 2**31 - 1:
        raise ConfigError(f"generate.drones: {cfg.generate.drones}: a fleet's local maps ({voxels} voxels a drone) "
                          f"would pass int32 indexing; use at most {(2**31 - 2) // (2 * voxels)} drones")
    ratio = cfg.data.logging_hz / cfg.planner.esdf_rate_hz
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise ConfigError(f"planner.esdf_rate_hz: {cfg.planner.esdf_rate_hz!r} must divide data.logging_hz = "
                          f"{cfg.data.logging_hz!r} (the local maps update on logged steps), e.g. "
                          f"{cfg.data.logging_hz!r} or {cfg.data.logging_hz / 2!r}")
    if abs(cfg.sensor.rate_hz - cfg.data.logging_hz) > 1e-9:
        raise ConfigError(f"sensor.rate_hz: {cfg.sensor.rate_hz!r} must equal data.logging_hz = {cfg.data.logging_hz!r}: "
                          f"the camera renders one frame a logged step (spec Algorithm 5, both 20 Hz)")
    steps = cfg.data.physics_hz / cfg.data.logging_hz
    if abs(steps - round(steps)) > 1e-6:
        raise ConfigError(f"data.physics_hz: {cfg.data.physics_hz!r} must be a whole multiple of data.logging_hz = "
                          f"{cfg.data.logging_hz!r} (a logged step is a whole number of physics steps)")
    per = cfg.sensor.imu_rate_hz / cfg.data.logging_hz
    if abs(per - round(per)) > 1e-6 or round(per) < 1 or cfg.sensor.imu_rate_hz > cfg.data.physics_hz:
        raise ConfigError(f"sensor.imu_rate_hz: {cfg.sensor.imu_rate_hz!r} must be a whole multiple of data.logging_hz "
                          f"= {cfg.data.logging_hz!r} (a step logs the samples since the last) and at most "
                          f"data.physics_hz = {cfg.data.physics_hz!r}")
    if cfg.generate.log_rgb and not cfg.sensor.rgb:
        raise ConfigError("generate.log_rgb: true needs sensor.rgb: true (the RGB image is rendered only then)")
    d = cfg.device
    if not (d in ("auto", "cpu") or (d.startswith("cuda") and (d == "cuda" or d[5:].isdigit() and d[4] == ":"))):
        raise ConfigError(f"device: {d!r} is not allowed; use auto, cpu or cuda:N")
    p = cfg.planner
    n_local = int(round(p.horizon_s / p.knot_dt)) + 3
    if p.local_opt_precondition > 0.0 and n_local > 64:  # rapid_kernels.local_opt.PC_MAX
        raise ConfigError(f"planner.local_opt_precondition: {p.local_opt_precondition!r} needs at most 64 local "
                          f"control points, and horizon_s / knot_dt + 3 = {n_local}; raise planner.knot_dt to >= "
                          f"{p.horizon_s / 61:.3f} or set planner.local_opt_precondition: 0")


def load_config(path: str | Path | None = None, overrides: list[str] | None = None, *,
                layers: list[str | Path] = ()) -> Config:
    """Load the packaged default, then each of ``layers`` (YAML, e.g. a preset), then
    ``path`` (YAML) on top, then ``key=value`` overrides."""
    data = default_config_dict()
    for layer in layers:
        data = _deep_merge(data, yaml.safe_load(Path(layer).read_text()) or {})
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as e:
            raise ConfigError(f"config file {str(p)!r} cannot be read: {e.strerror or e}") from None
        try:
            user = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"config file {str(p)!r} is not valid YAML: {e}") from None
        if user is not None and not isinstance(user, dict):
            raise ConfigError(f"config file {str(p)!r}: top level must be a mapping")
        data = _deep_merge(data, user or {})
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected KEY=VALUE, e.g. scenes.trap_share=0.2")
        key, raw = item.split("=", 1)
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            value = raw
        if key.strip() in REMOVED_KEYS:
            raise ConfigError(f"override {item!r}: '{key.strip()}' is no longer a key (it never had an effect); "
                              f"set {REMOVED_KEYS[key.strip()]} instead")
        node = data
        parts = key.strip().split(".")
        for part in parts[:-1]:
            nxt = node.get(part) if isinstance(node, dict) else None
            if not isinstance(nxt, dict):
                raise ConfigError(f"unknown key '{key}' in override {item!r}")
            node = nxt
        if parts[-1] not in node:
            raise ConfigError(f"unknown key '{key}' in override {item!r}")
        node[parts[-1]] = value
    cfg = _build(Config, data, "")
    _validate_cross(cfg)
    return cfg


def _deep_merge(base: dict, top: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k != "family_weights":
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def preset_path(name: str) -> Path:
    """A packaged config layer (rapid_app/configs/NAME.yaml)."""
    return Path(__file__).parent / "configs" / f"{name}.yaml"


def default_config_dict() -> dict:
    """The packaged ``default.yaml`` as a dict."""
    text = resources.files("rapid_app").joinpath("configs/default.yaml").read_text()
    return yaml.safe_load(text) or {}


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def dump_yaml(cfg) -> str:
    return yaml.safe_dump(to_dict(cfg), sort_keys=False, default_flow_style=None, width=100)
