# cio-optimize: batched contact-invariant trajectory optimisation.
# Every setting and its default: cio_jax/config/schema.py (OptimizeSettings).
# Pick the character with `experiment=<name>` (files in experiment/).
defaults:
  - optimize_schema
  - _self_
  - experiment: biped

hydra:
  run:
    dir: runs/optimize/${character_name:${character}}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: optimize
    chdir: false
