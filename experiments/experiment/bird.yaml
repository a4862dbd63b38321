# @package _global_
# Flyers: the swimmers' weights (swimmer.yaml) under gravity, in air; criteria of their own.
defaults:
  - swimmer
  - _self_
character: bird
criteria:
  root_torque_ratio: ["<=", 0.05]
  max_height_loss: ["<=", 0.5]   # never 0.5 m below the start (goals lie within 30° of level)
  lift_ratio: [">=", 0.9]        # the wings' lift carries (nearly) all of the weight
continuation:           # task first, physics stronger (as the walkers): seed 0, 500 iterations,
  start: 0.01           # 15/16 pass; without it 8/16, the other tasks stuck hovering in place
  ramp_iterations: 250
iterations: 800         # seed 0: 500 → 15/16 (the last task's cost still falling), 800 → 16/16
