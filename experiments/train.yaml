# cio-train: learn a policy with the joint method (trajectory optimisation + regression).
# `experiment=<name>` picks the character (its CIO weights come from experiment/<name>.yaml,
# its training sizes from training/<name>.yaml); `ablation=no_joint|no_noise|no_gains`.
defaults:
  - _self_
  - weights: default    # every CostWeights field (so weights.<name>=<value> overrides any)
  - experiment: biped
  - training: ${experiment}
  - ablation: none

seed: 0
policy_frame: null        # axes of the policy's s and a: null = the character's own (biped: goal, swimmer: body)
horizon: 40               # T steps of 50 ms per segment
distance: 1.0             # m from a segment's start to its goal
max_heading_offset_deg: 45.0
n_trials: 8               # trials from the reference pose ...
n_branches: 3             # ... each with this many branched segments: N = n_trials (1 + n_branches)
outer_iterations: 300     # outer steps (TO iterations + gains + one regression pass each)
continuation:             # physics scale ramp of the warm-up CIO, in LM iterations (as cio-optimize;
  start: 1.0              #   experiment/<name>.yaml may set it)
  ramp_iterations: 0
outer:
  to_iterations: 2        # LM iterations per outer step (METHOD: 1-10)
  warmup: 150             # outer steps of plain CIO before the policy coupling starts
  alpha: 10.0             # α (paper)
  alpha_ramp: 0           # k > 0: α ramps geometrically from alpha_ramp_start·α to α over the first k coupled steps
  alpha_ramp_start: 0.01
  eta: 0.01               # η (paper)
  sensor_noise: 0.01      # σ_ε (paper)
  lam: 100.0              # λ (paper)
  joint: true
  use_gains: true
  gains_every: 1          # recompute the feedback gains every this many outer steps (between: reused)
  causal_gains: false     # true: feedback gains with the past fixed (the LQR feedback of the linearised
                          #   problem; ours, README); false: the paper's (the whole trajectory may move)
  order: sequential       # sequential (TO, then gains + regression at the new X) | simultaneous (README)
  policy_branch_steps: 0  # k > 0: once coupled, a branch starts where the policy gets in k steps from
                          #   its parent's trajectory (DAgger-style, README); 0 = on the trajectory
  fit_warmup: null        # k: gains + regression only in the last k warm-up steps (earlier: CIO alone,
                          #   about half the step time); null = in every step
  goal_tangents: 0.0      # σ_g > 0 (m): the regression also learns every task moved to a random goal
                          #   offset δ ~ N(0, σ_g²), to first order by implicit differentiation (ours, README)
  goal_tangent_draws: 1   # δ per task and outer step
  goal_tangent_derivative: exact   # ∂_g∇C exact (forward over reverse, per δ) | gauss_newton (Jᵀ∂r/∂g, cheap)
  goal_sweep: 0.0         # ω > 0 (degrees per outer step): every goal turns slowly about its own axis and the
                          #   trajectories follow it, so the regression sees a continuum of goals (ours, README)
  goal_sweep_start: null  # the outer step the sweep starts at (null: the first fitted step)
  replay: 0               # R > 0: every minibatch also replays as many noisy samples of the last R fitted steps
                          #   (what the network learned of goals the sweep has left behind; ours, README)
  mirror: []              # mirror planes of the character ([y] biped, [y, z] swimmer): the regression
                          #   also learns every sample's mirrored copies (symmetry.py)
  n_memory: 4             # recurrent memory units r
  mu0: 0.01
policy:
  hidden: 250             # the paper's network: 3 × 250 tanh
  layers: 3
  hidden_noise: 0.01      # σ_γ (paper)
  spectral_radius: 1.05
regression:
  learning_rate: 1.0e-4   # 1e-3 made the fit worse pass after pass (Adam jitter)
  batch_size: 64
  epochs: 20              # sweeps over all samples per outer step (paper's totals: ~50)
execution:                # the policy's T = 1 execution (policy_branches; cio-eval starts from these)
  iterations: 4
  track_weight: 10.0
checkpoint_every: 25      # also keeps checkpoints/iter_XXXXXX.pkl for the test-error curve
log_every: 1              # one progress line every this many outer steps
resume: false             # true: continue <run dir>/checkpoint.pkl (same seed → same result)
x64: true
compilation_cache: ~/.cache/cio_jax/jit

hydra:
  run:
    dir: runs/train/${character}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/train-sweep/${character}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_h${policy.hidden}_l${policy.layers}
  job:
    name: train
    chdir: false
