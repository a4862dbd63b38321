# cio-play checkpoint=<run dir>/checkpoint.msgpack: steer a trained policy.
#   live:     opens MuJoCo's viewer (needs a display); drag the green goal with Ctrl + right mouse
#   scripted: goals=<file.yaml> render.format=mp4 hydra.run.dir=<dir>  (headless: play.json + video)
# Every setting and its default: cio_jax/config/schema.py (PlaySettings).
defaults:
  - play_schema
  - _self_

hydra:
  run:
    dir: runs/play/${now:%Y-%m-%d_%H-%M-%S}
  job:
    name: play
    chdir: false
