# @package _global_
# The walkers' weights and criteria (biped.yaml), on the biped_large (cio_jax/model/characters/biped_large.xml).
defaults:
  - biped
  - _self_
character: biped_large
