# @package _global_
# Sized for the 30-minute budget on 2 CPU cores: N = 48 segments (16 trials from rest, so
# 16 goal directions from the reference pose, each with 2 branches), 300 outer steps of
# 2 LM iterations (150 of plain CIO = 300 LM iterations, then 150 joint).
n_trials: 16
n_branches: 2
outer_iterations: 300
outer:
  warmup: 150
