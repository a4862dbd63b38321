# @package _global_
# The walkers' weights and criteria (biped.yaml), on the spider (cio_jax/model/characters/spider.xml),
# except that diagonal feet may swing together; never all four at once.
defaults:
  - biped
  - _self_
character: spider
criteria:
  swings_disjoint: false
  flight_steps: ["<=", 0]
