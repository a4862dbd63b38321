# cio-play goals=<this file>: four goals at the corners of a 1 m square, 3 s each (world m;
# a walker's goal height is ignored: it is put at the standing root height).
duration: 12.0
waypoints:
  - {t: 0.0, goal: [1.0, 0.0, 0.0]}
  - {t: 3.0, goal: [1.0, 1.0, 0.0]}
  - {t: 6.0, goal: [0.0, 1.0, 0.0]}
  - {t: 9.0, goal: [0.0, 0.0, 0.0]}
