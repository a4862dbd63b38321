# @package _global_
# The walkers' weights and criteria (biped.yaml), on the dog (cio_jax/model/characters/dog.xml),
# except that diagonal feet may swing together; never all four at once.
defaults:
  - biped
  - _self_
character: dog
criteria:
  swings_disjoint: false
  flight_steps: ["<=", 0]
