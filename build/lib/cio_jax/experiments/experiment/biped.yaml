# @package _global_
character: biped
weights:                # overrides of cio_jax.costs.CostWeights fields
  flight: 1.0e4         # walk, don't hop: some contact point on the ground at every physics step
  clearance: 30.0       # a moving contact point clears 8 cm (lifted swings, not low shuffles)
  final_stance: 1.0e4   # all contact points on the ground at T (default 1e2 let the run end in a hop)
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
continuation:           # task first, physics stronger: the scale ramps 0.01 → 1 over 150 iterations
  start: 0.01           # seed 0, 250 iterations: 15/16 pass (12/16 without continuation; with
  ramp_iterations: 150  # scuff = clearance = 100 instead, 12/16): stuck tasks shuffled one foot
iterations: 250         # seed 0: 150 → 8/16 pass, 250 → 10/16 with the default weights; with flight/clearance/final_stance above: 200 → 11/16, 250 → 12/16 (in-process sweep, same metrics code)
