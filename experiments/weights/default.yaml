# Every field of cio_jax.costs.CostWeights at its default (tests/test_cli_config.py checks they
# agree), so that `weights.<name>=<value>` overrides any of them; experiment/<name>.yaml
# then overrides some per character.
root: 1000.0
torque: 0.1
penetration: 10000.0
complementarity: 30000.0
friction: 1000.0
slip: 1000.0
scuff: 30.0
flight: 0.0
clearance: 0.0
force: 0.001
limits: 1000.0
acceleration: 0.1
height: 10.0
upright: 30.0
progress: 10.0
goal: 1000.0
heading: 100.0
final_velocity: 10.0
final_stance: 100.0
initial: 10000.0
memory: 0.01
