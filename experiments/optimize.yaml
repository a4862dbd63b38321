# cio-optimize: batched contact-invariant trajectory optimisation.
# Pick the character with `experiment=<name>` (files in experiments/experiment/).
defaults:
  - _self_              # base values first: the experiment file overrides them
  - weights: default    # every CostWeights field (so weights.<name>=<value> overrides any)
  - experiment: biped

seed: 0
n_tasks: 16
horizon: 40             # T steps of the model timestep (50 ms): 2 s
distance: 1.0           # m from the start to each goal
max_heading_offset_deg: 45.0
iterations: 150         # Levenberg–Marquardt iterations (all tasks in one vmap)
mu0: 0.01               # initial Levenberg damping
log_every: 10           # one progress line every this many iterations
continuation:           # physics scale ramps geometrically from `start` to 1
  start: 1.0
  ramp_iterations: 0
render:
  n_tasks: 4            # tasks tiled into the video (0: no video)
  format: gif           # gif or mp4
  width: 320
  height: 240
x64: true               # float64 (recommended: the problems are stiff)
compilation_cache: ~/.cache/cio_jax/jit

hydra:
  run:
    dir: runs/optimize/${character}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: optimize
    chdir: false
