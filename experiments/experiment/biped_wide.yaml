# @package _global_
# The walkers' weights and criteria (biped.yaml), on the biped_wide (cio_jax/model/characters/biped_wide.xml).
defaults:
  - biped
  - _self_
character: biped_wide
