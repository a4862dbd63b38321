# @package _global_
# The biped's training sizes (training/biped.yaml).
defaults:
  - biped
  - _self_
