# @package _global_
# The walkers' weights and criteria (biped.yaml), on the biped_small (cio_jax/model/characters/biped_small.xml).
defaults:
  - biped
  - _self_
character: biped_small
