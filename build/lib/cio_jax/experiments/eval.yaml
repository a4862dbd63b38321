# cio-eval checkpoint=<run dir>/checkpoint.msgpack: held-out test rollouts of a trained policy.
# Every setting and its default: cio_jax/config/schema.py (EvalSettings).
defaults:
  - eval_schema
  - _self_

hydra:
  run:
    dir: runs/eval/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: eval
    chdir: false
