# @package _global_
n_trials: 8
n_branches: 3
outer_iterations: 300
outer:
  warmup: 150
