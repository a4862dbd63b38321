# @package _global_
character: swimmer
weights:
  height: 0.0           # no ground: posture terms off
  upright: 0.0
  acceleration: 1.0e-3  # fins flap fast: a light smoothness term
criteria:
  goal_distance: ["<=", 0.10]
  root_force_ratio: ["<=", 0.05]
iterations: 500         # cheap iterations (no contacts), slower convergence through the fluid
