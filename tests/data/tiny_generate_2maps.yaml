# Two tiny maps (one episode each) for the kill-and-resume test of tests/test_generate.py.
scenes:
  num_maps: 2
  start_goal_distance: [30.0, 34.0]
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
