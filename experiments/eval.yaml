# cio-eval checkpoint=<run dir>/checkpoint.pkl: held-out test rollouts of a trained policy.
checkpoint: null
seed: 1                 # test cases are drawn from this seed (never the training draws)
n_rollouts: 50
steps: null             # control steps per rollout (null: 2.5 × horizon)
switch_step: null       # the goal jumps here (null: at the horizon, 2 s)
success_radius: 0.2     # m from the final goal at the end
fall_ratio: 0.7         # walkers: root below this × standing height = a fall
joint_noise: 0.02       # rad: start poses are the reference perturbed by this
n_reference: 16         # rollouts compared with CIO from the same start (joint position error)
reference_iterations: null   # null: the experiment's CIO `iterations`
reference_cache: ~/.cache/cio_jax/references   # CIO references solved once per set of test cases
                        #   (keyed by the model, cases, weights, sizes and the CIO source); null: off
training_tasks: true    # also execute the training segments (policy vs replayed actions; one more compile)
curve_checkpoints: 6    # training checkpoints evaluated for the test-error curve (0: none)
execution: null         # overrides of the training run's execution settings
render:
  n_rollouts: 4
  format: gif
  width: 320
  height: 240
x64: true
compilation_cache: ~/.cache/cio_jax/jit

hydra:
  run:
    dir: runs/eval/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: eval
    chdir: false
