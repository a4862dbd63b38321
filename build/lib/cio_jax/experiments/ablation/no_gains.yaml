# @package _global_
# No feedback gains in the regression targets (a_s = 0).
ablation_name: no_gains
outer:
  use_gains: false
