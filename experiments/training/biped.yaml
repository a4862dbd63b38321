# @package _global_
# Sized for the 30-minute budget on 2 CPU cores: N = 16 segments, 250 outer steps of
# 2 LM iterations (125 of plain CIO = 250 LM iterations, as cio-optimize, then 125 joint).
# Measured alone (experiments §43-44): 250 steps 177 s, the imitation phase 811-856 s; the
# compile from an empty cache 61 s (§39): about 19 min in all (§45's slower machine: 33 min).
# Every segment a trial from rest (§45, seed 0, against 4 x 4 and 8 x 2 at the same N): the policy
# alone 15 / 16 own goals, 0 falls (4 x 4: 12, 2 falls); random goals from rest 22 % (5 %).
n_trials: 16
n_branches: 0
outer_iterations: 250
outer:
  warmup: 125
  order: simultaneous   # measured (runs/train_biped_v3): 3.9 s a step instead of 7.6-8.4 s
  gains_every: 5
policy:
  layers: 6             # experiments §39: with the kicked data below, 1, 2, 2 of 16 falls on seeds 0-2 (3 x 250, seed 0: 3)
imitation:              # the last phase: the policy fitted to re-planning's executions (execution/imitation.py)
  epochs: 1000          # §39, at these defaults: the first fit falls in 4 of 16 training segments; rounds of
  iterations: 10        # α = 1000-coupled labels at the policy's own states take it to 0, 0, then 1 of 16
  rounds: 3             # (2, 4, 8, then 5 of 16 within 0.2 m of the goal; each round ~3 min)
  kicked: 4             # §38-39: re-planning's executions from 4 starts per segment kicked by 0.1 m/s
  final_learning_rate: 1.0e-5   # the fit's step decayed by a cosine (§38: halves the train error on kicked data)
  sensor_noise: 0       # §44: no input noise in the fits: 13 / 16 own goals against 9, the rounds' falls 0, 0, 1 against 3, 3, 2
