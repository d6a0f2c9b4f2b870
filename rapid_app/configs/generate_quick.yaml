# The embedded default of `rapid-app generate` (no --config, --preset quick): a small
# dataset with every family represented that finishes on a 2-core CPU in minutes. It is
# laid over the spec's defaults (configs/default.yaml): one map per family, one start-goal
# pair and one homotopy class per map, and a cheaper camera (analytic depth at 160x120,
# the same 64x64 output). `--preset full` runs the spec's scale instead (2,000 maps,
# 5-10 pairs x 3-5 classes, 640x480 stereo SGM): a job for a GPU node.
scenes:
  num_maps: 10
  start_goal_distance: [40.0, 55.0]
planner:
  global_trajectories_per_map: [1, 1]
  topo_paths: [1, 1]
sensor:
  depth_mode: analytic
  width: 160
  height: 120
generate:
  cycle_families: true
