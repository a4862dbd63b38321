# @package _global_
# Sized for this 2-core CPU: N = 16 segments, 400 outer steps of 2 LM iterations
# (200 of plain CIO = 400 LM iterations, then 200 joint steps).
n_trials: 4
n_branches: 3
outer_iterations: 400
outer:
  warmup: 200
