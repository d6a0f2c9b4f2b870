# RAPID expert-data engine: default configuration.
# Every value is the spec's default (Tables 2, 3, 4, 6, 12, 14; sections 3.4, 3.5, 3.6, 7.3, 7.4, 10.2, 10.3).
# The same file ships inside the package (rapid_app/configs/default.yaml); a config you
# pass with --config only needs the keys you change. Units: m, s, rad, N, lux.
# Pairs are [min, max] of a uniform range.
device: auto
scenes:
  families:
    office:
      density: [5.0, 10.0]
      illuminance_lux: [300.0, 500.0]
      fog: [0.0, 0.0]
      rain_max: 0.0
      times_of_day: [dawn, noon, dusk, night]
    warehouse:
      density: [8.0, 15.0]
      illuminance_lux: [250.0, 600.0]
      fog: [0.0, 0.0]
      rain_max: 0.0
      times_of_day: [dawn, noon, dusk, night]
    forest:
      density: [20.0, 40.0]
      illuminance_lux: [100.0, 50000.0]
      fog: [0.0, 0.1]
      rain_max: 0.2
      times_of_day: [dawn, noon, dusk]
    urban:
      density: [15.0, 25.0]
      illuminance_lux: [1000.0, 50000.0]
      fog: [0.0, 0.1]
      rain_max: 0.0
      times_of_day: [noon, dusk]
    cave:
      density: [12.0, 18.0]
      illuminance_lux: [5.0, 50.0]
      fog: [0.0, 0.2]
      rain_max: 0.0
      times_of_day: [dawn, noon, dusk, night]
    maze:
      density: [20.0, 30.0]
      illuminance_lux: [100.0, 400.0]
      fog: [0.0, 0.0]
      rain_max: 0.0
      times_of_day: [dawn, noon, dusk, night]
    mine:
      density: [10.0, 15.0]
      illuminance_lux: [1.0, 20.0]
      fog: [0.0, 0.1]
      rain_max: 0.0
      times_of_day: [dawn, noon, dusk, night]
    industrial:
      density: [25.0, 40.0]
      illuminance_lux: [500.0, 1000.0]
      fog: [0.05, 0.15]
      rain_max: 0.0
      times_of_day: [dawn, noon, dusk, night]
    ruins:
      density: [30.0, 50.0]
      illuminance_lux: [50.0, 500.0]
      fog: [0.0, 0.1]
      rain_max: 0.0
      times_of_day: [dawn, noon, dusk]
    jungle:
      density: [40.0, 70.0]
      illuminance_lux: [5000.0, 70000.0]
      fog: [0.0, 0.3]
      rain_max: 0.5
      times_of_day: [dawn, noon, dusk]
  seed: 0
  num_maps: 2000
  family_weights: {easy: 0.2, medium: 0.4, hard: 0.4}
  size_easy_medium: [50.0, 50.0, 10.0]
  size_hard: [100.0, 100.0, 15.0]
  clearance: 0.5
  scale: [0.7, 1.5]
  tree_tilt_max_deg: 15.0
  trap_share: 0.12
  start_goal_distance: [30.0, 80.0]
  start_goal_clearance: 0.5
  dynamic_share: 0.1
  dynamic_count: [1, 3]
  linear_speed: [0.5, 3.0]
  oscillation_amplitude: [1.0, 3.0]
  oscillation_omega: [0.1, 0.5]
  sun_angular_diameter_deg: [0.5, 2.0]
  dynamic_light_share: 0.2
  albedo: [0.1, 0.9]
  roughness: [0.2, 0.9]
  metallic: [0.0, 0.3]
  metallic_metal: [0.7, 1.0]
  bare_metal_share: 0.1
  glass_building_share: 0.1
planner:
  esdf_resolution: 0.2
  esdf_rate_hz: 20.0
  local_esdf_method: auto
  unknown_space: optimistic
  local_replan_hz: 10.0
  horizon_s: 1.5
  local_opt_iterations: 40
  local_opt_precondition: 0.1
  local_opt_w_smooth: 10.0
  local_opt_w_feasibility: 300.0
  local_opt_w_end: 0.5
  local_opt_w_end_vel: 0.1
  v_max: 8.0
  a_max: 10.0
  j_max: 30.0
  omega_max: 4.0
  d_min: 0.5
  f_max: 35.0
  bspline_degree: 3
  knot_dt: 0.1
  topo_paths: [3, 5]
  global_trajectories_per_map: [5, 10]
  f_min: 5.0
  heading_speed_min: 0.5
  lambda_time: 10.0
  kino_resolution: 0.5
  kino_durations: [0.5, 0.5]
  kino_acc_levels: 2
  kino_max_expansions: 20000
  kino_geodesic_heuristic: true
  kino_heuristic_weight: 5.0
  kino_goal_tolerance: 0.3
  kino_yaw_rate_max: 3.0
  kino_shot_radius: 10.0
  guide_tube: 2.0
  lambda_obs: [0.5, 2.0]
  opt_w_smooth: 1.0
  opt_w_collision: 20.0
  opt_w_feasibility: 0.1
  opt_clearance_margin: 0.3
  opt_max_iter: 200
  opt_precondition: 0.01
  opt_ftol: 0.0001
  opt_retries: 3
  opt_retry_factor: 0.85
  opt_retime_steps: 3
  opt_retime_margin: 0.9
  gate_samples_per_span: 10
  topo_k_easy: 5
  topo_k_medium: 8
  topo_k_hard: 10
  topo_max_samples: 1000
  topo_sample_inflate: [3.0, 6.0, 2.0]
  topo_max_raw_paths: 300
  topo_max_dfs_steps: 20000000
  topo_vd_clearance: 0.25
  topo_retract_steps: -1
  topo_length_ratio: 2.5
data:
  avg_velocity: 7.0
  logging_hz: 20.0
  controller_hz: 50.0
  physics_hz: 500.0
  episode_duration_s: [20.0, 60.0]
  timeout_s: 60.0
  perturbation_rad: 0.3
  drone_mass_kg: 1.1
action:
  dr_range: [0.0, 0.8]
  horizon_n: 10
  horizon_n_range: [10, 20]
  dt: 0.1
  cone_length: 5.0
  cone_half_angle_deg: 30.0
  horizon_clearance: [3.0, 6.0]
  horizon_speed: [5.0, 6.0]
  straight_heading: 0.1
  clear_speed_distance: [1.0, 2.0]
  clear_speed_factor: [0.5, 0.75]
  speed_cap_to_path: true
randomization:
  gain_scale: 0.15
  motor_tau: [0.015, 0.025]
  mass: [1.0, 1.2]
  inertia_scale: 0.1
sensor: {width: 640, height: 480, hfov_deg: 72.0, baseline: 0.075, min_range: 0.3, max_range: 10.0, rate_hz: 20.0,
  output_size: 64, depth_mode: sgm, num_disparities: 64, sigma0: 0.02, k_d: 0.001, sigma0_low_light: 0.05, low_light_lux: 100.0,
  dropout: 0.05, specular_dropout: 0.3, specular_metallic: 0.7, textureless_dropout: 0.1, textureless_gradient: 5.0,
  ir_projector_lux_m2: 30.0, sgm_cost: census, sgm_dropouts: specular,
  edge_jump_m: 2.0, frame_delay_s: 0.05, motion_blur_px_per_mps: 0.3, rolling_shutter_s: 0.03, shading: pbr,
  rgb: true, rain: true, rain_drops: 1500, rain_alpha: 0.35, rain_exposure_s: 0.008, imu_rate_hz: 200.0,
  sigma_acc: 0.01, sigma_gyro: 0.001, bias_acc_rw: 0.001, bias_gyro_rw: 0.0001}
sim:
  thrust_range: [5.0, 35.0]
  rate_limit: 4.0
  rate_loop_gain: 40.0
  torque_limit: [1.0, 1.0, 0.3]
  inertia: [0.00971, 0.00971, 0.01922]
  motor_tau: 0.02
  kp: [5.0, 5.0, 8.0]
  kv: [3.0, 3.0, 4.0]
  kr: [2.5, 2.5, 1.5]
  attitude_gain_scale: 0.1
  wind_light_share: 0.3
  wind_strong_share: 0.1
  wind_light: [1.0, 3.0]
  wind_strong: [3.0, 5.0]
  turbulence: true
  air_density: 1.225
  drag_cd: 0.5
  drag_area: 0.04
  vio_drift_rate: 0.08
  vio_sigma_pos: 0.01
  vio_sigma_vel: 0.02
  vio_sigma_att: 0.005
  vio_drift_walk: 0.0001
  collision_distance: 0.3
  controller_feedback: truth
generate:
  out: rapid_v2_dataset
  compression: lz4
  episodes_per_shard: 150
  max_shard_gb: 2.0
  families: []
  max_episodes: 0
  depth_history_k: 4
  motion_history_l: 8
  log_bev: true
  log_rgb: false
  min_episode_s: 5.0
  min_valid_ratio: 0.95
  cycle_families: false
  drones: 64
  plan_workers: -1
  spill_gb: -1.0
  part_index: 0
  part_count: 1
  expert_map_depth: analytic
