# @package _global_
n_trials: 8
n_branches: 3
outer_iterations: 400
outer:
  warmup: 200
