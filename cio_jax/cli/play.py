"""`cio-play checkpoint=<path>`: steer a trained policy toward a goal that moves.

Live (no `goals`): MuJoCo's viewer, in real time; drag the green goal with Ctrl + right
mouse button or move it with the arrow keys (Page Up / Down: height, swimmers), Backspace
restarts. Needs a display; on a headless machine use the scripted mode (or Xvfb).

Scripted (`goals=<file.yaml>`, see `cio_jax/interactive/goals.py`): no display; the goal
follows the file's waypoints or random walk for its `duration`, and the run dir gets
    play.json       dt, step_ms (median), fell, final_distance_to_goal, mode, and `steps`:
                    one object per control step with t, goal, distance_to_goal,
                    root_force_ratio, root_height, step_ms
    play.<format>   the video (render.format=mp4 or gif), with the viewer's overlay

`execution.mode=mujoco` runs MuJoCo's hard physics instead of the T = 1 execution,
`execution.mode=mjx` the same control law in MJX (`execution/mjx_physics.py`).
"""

from __future__ import annotations

import pathlib

import numpy as np
from omegaconf import DictConfig

from cio_jax.checks import at_least, in_choices, positive
from cio_jax.cli.common import hydra_entry, require, write_json
from cio_jax.config.build import load_run
from cio_jax.config.runtime import configure_jax


def run(cfg: DictConfig, out_dir: pathlib.Path) -> dict | None:
    configure_jax(cfg.x64, cfg.get("compilation_cache"))
    from cio_jax.interactive import goals as goals_lib
    from cio_jax.interactive import scripted, viewer
    from cio_jax.interactive.player import Player

    require(cfg.checkpoint is not None, "checkpoint=<run dir>/checkpoint.msgpack is required")
    ckpt = pathlib.Path(str(cfg.checkpoint)).expanduser()
    require(ckpt.is_file(), f"checkpoint: no file {str(ckpt)!r}")
    in_choices("render.format", cfg.render.format, ("gif", "mp4"))
    at_least("render.width", cfg.render.width, 16)
    at_least("render.height", cfg.render.height, 16)
    positive("fall_ratio", cfg.fall_ratio)
    if cfg.duration is not None:
        positive("duration", cfg.duration)
    if cfg.goals is None and not viewer.has_display():
        raise SystemExit("config error: no display for the viewer (DISPLAY is unset). On a headless machine "
                         "give a scripted goal path, goals=<file.yaml> (writes play.json and a video), or run "
                         "under Xvfb: xvfb-run -s '-screen 0 1280x720x24' cio-play ...")

    _, setup, ecfg, state, _ = load_run(ckpt, cfg.execution)
    player = Player.from_run(setup, ecfg, state)
    ch = player.ch
    horizontal = player.horizontal
    print(f"[cio-play] {ch.name}, execution {ecfg.mode}, Δt {ch.dt * 1e3:.0f} ms; checkpoint {ckpt} "
          f"(outer iteration {int(state.iteration)})", flush=True)

    if cfg.goals is None:
        start = player.root()
        heading = np.array([1.0, 0.0, 0.0])
        goal0 = start + heading if not horizontal else np.array([start[0] + 1.0, start[1], 0.05])
        records = viewer.run_viewer(player, goal0, cfg.duration, cfg.realtime, cfg.screenshot,
                                    on_step=_progress(ch.dt))
        if records:
            print(f"[cio-play] {len(records)} steps, median control step "
                  f"{np.median([r.step_ms for r in records[1:] or records]):.2f} ms", flush=True)
        return None

    script = goals_lib.load_goal_script(cfg.goals, player.root(), horizontal)
    if cfg.duration is not None:
        script = goals_lib.GoalScript(float(cfg.duration), script.times, script.goals)
    steps = int(round(script.duration / ch.dt))
    print(f"[cio-play] scripted: {steps} steps ({script.duration:.2f} s), {len(script.times)} goal(s) "
          f"from {cfg.goals}", flush=True)
    recorder = scripted.Recorder(player, cfg.render.width, cfg.render.height)
    try:
        records, frames = scripted.play_script(player, script, recorder)
    except FloatingPointError as e:
        raise SystemExit(str(e)) from None
    finally:
        recorder.close()
    result = scripted.summary(player, records, cfg.fall_ratio)
    result["checkpoint"] = str(ckpt)
    from cio_jax.model import render

    video = render.save_video(frames, str(out_dir / f"play.{cfg.render.format}"), fps=1.0 / ch.dt)
    result["video"] = video
    write_json(out_dir / "play.json", result)
    print(f"[cio-play] final distance to goal {result['final_distance_to_goal']:.2f} m, fell {result['fell']}, "
          f"median control step {result['step_ms']:.2f} ms; {out_dir / 'play.json'}, video {video}", flush=True)
    return result


def _progress(dt: float):
    every = max(1, int(round(2.0 / dt)))  # a line every 2 s of simulated time

    def show(rec) -> None:
        if int(round(rec.t / dt)) % every == 0:
            print(f"[cio-play] t {rec.t:6.1f} s, distance to goal {rec.distance_to_goal:.2f} m, "
                  f"root force ratio {rec.root_force_ratio:.3f}, step {rec.step_ms:.1f} ms", flush=True)

    return show


main = hydra_entry("play", run)


if __name__ == "__main__":
    main()
