# @package _global_
# Sized for the 30-minute budget on 2 CPU cores: N = 16 segments, 250 outer steps of
# 2 LM iterations (125 of plain CIO = 250 LM iterations, as cio-optimize, then 125 joint).
n_trials: 4
n_branches: 3
outer_iterations: 250
outer:
  warmup: 125
