# cio-train: learn a policy with the joint method (trajectory optimisation + regression).
# Every setting and its default: cio_jax/config/schema.py (TrainSettings).
# `experiment=<name>` picks the character (its CIO weights from experiment/<name>.yaml,
# its training sizes from training/<name>.yaml); `ablation=no_joint|no_noise|no_gains`.
defaults:
  - train_schema
  - _self_
  - experiment: biped
  - training: ${experiment}
  - ablation: none

hydra:
  run:
    dir: runs/train/${character_name:${character}}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/train-sweep/${character_name:${character}}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_h${policy.hidden}_l${policy.layers}
  job:
    name: train
    chdir: false
