# @package _global_
character: biped
weights: {}             # overrides of cio_jax.costs.CostWeights fields
criteria:               # acceptance thresholds counted in metrics.json summary.n_pass
  goal_distance: ["<=", 0.10]
  heading_error_deg: ["<=", 15.0]
  root_force_ratio: ["<=", 0.05]
  root_torque_ratio: ["<=", 0.05]
  max_penetration: ["<=", 0.01]
  distant_force_fraction: ["<=", 0.02]
  friction_violation_fraction: ["<=", 0.02]
  min_height_ratio: [">=", 0.7]
  max_tilt_deg: ["<=", 30.0]
  min_swing_steps: 4
iterations: 250         # measured: 150 → 8/16 tasks pass, 250 → 10/16 (seed 0)
