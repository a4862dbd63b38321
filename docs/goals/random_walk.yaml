# cio-play goals=<this file>: the goal jumps 1 m in a new random direction every 2.5 s, for 10 s.
duration: 10.0
random_walk: {seed: 0, every: 2.5, distance: 1.0}
