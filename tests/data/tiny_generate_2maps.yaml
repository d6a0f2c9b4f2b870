# Two tiny maps (one episode each, pairs 20-22 m: ~7 s flights) for the kill-and-resume
# and full-disk tests of tests/test_generate_faults.py and tests/test_fleet_maps.py.
scenes:
  num_maps: 2
  start_goal_distance: [20.0, 22.0]
planner:
  global_trajectories_per_map: [1, 1]
  topo_paths: [1, 1]
sensor:
  depth_mode: analytic
  width: 160
  height: 120
generate:
  families: [warehouse, office]
  episodes_per_shard: 1
