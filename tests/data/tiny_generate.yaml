# The smallest real run: one easy map, one start-goal pair, one homotopy class, analytic
# depth at 160x120 (same pipeline, cheaper camera), the RGB stream logged (off by default).
# Used by tests/test_generate.py.
scenes:
  num_maps: 1
  start_goal_distance: [30.0, 34.0]
planner:
  global_trajectories_per_map: [1, 1]
  topo_paths: [1, 1]
sensor:
  depth_mode: analytic
  width: 160
  height: 120
generate:
  families: [warehouse]
  episodes_per_shard: 4
  log_rgb: true
