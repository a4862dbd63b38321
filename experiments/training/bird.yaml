# @package _global_
# The swimmer's training sizes (training/swimmer.yaml).
defaults:
  - swimmer
  - _self_
