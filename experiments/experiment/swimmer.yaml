# @package _global_
character: swimmer
weights:
  height: 0.0           # no ground: posture terms off
  upright: 0.0
criteria:
  goal_distance: ["<=", 0.10]
  root_force_ratio: ["<=", 0.05]
