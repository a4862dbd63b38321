# @package _global_
# Sized for the 30-minute budget on 2 CPU cores: N = 16 segments, 250 outer steps of
# 2 LM iterations (125 of plain CIO = 250 LM iterations, as cio-optimize, then 125 joint).
# Measured alone: 21 min 53 s in all (compile 323 s).
n_trials: 4
n_branches: 3
outer_iterations: 250
outer:
  warmup: 125
  order: simultaneous   # measured (runs/train_biped_v3): 3.9 s a step instead of 7.6-8.4 s
  gains_every: 5
imitation:              # the last phase: the policy fitted to re-planning's executions (execution/imitation.py)
  epochs: 1000          # experiments §29, at these defaults: the clone falls in 5-6 of 16 training segments;
  iterations: 10        # rounds of α = 1000-coupled labels at the policy's own states: 2-3, 1, 2 of 16 falls,
  rounds: 3             # 3-5, 7, 9 of 16 within 0.2 m of the goal (each round ~6 min; the phase ~25 min)
