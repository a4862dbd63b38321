# @package _global_
# Sized for the 30-minute budget on 2 CPU cores: N = 32 segments (8 trials from rest, each
# with 3 branches), 300 outer steps of 2 LM iterations (150 of plain CIO = 300 LM
# iterations, then 150 joint). Measured alone: 18 min (README, run C).
n_trials: 8
n_branches: 3
outer_iterations: 300
outer:
  warmup: 150
imitation:              # the last phase: the policy fitted to re-planning's executions (execution/imitation.py)
  epochs: 3000          # 16 segments, benchmarks/dagger.py: 300 → 1200 → 3000 epochs = 8 → 12 → 15 of 16 goals
  iterations: 20        # LM iterations of each control step's re-plan
