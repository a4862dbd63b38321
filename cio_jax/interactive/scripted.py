"""cio-play without a display: the goal follows a `GoalScript`, the player steps at every
Δt of simulated time (as fast as it can, not paced), and each step's record is kept; with a
`Recorder` the frames of a video are drawn from the same state the viewer would show.

    records, frames = play_script(player, script, recorder)      # [K] PlayStep, [K, H, W, 3]
    summary(player, records)                                     # play.json's dict
"""

from __future__ import annotations

import mujoco
import numpy as np

from cio_jax.execution import hard_physics
from cio_jax.interactive.goals import GoalScript
from cio_jax.interactive.player import Player, PlayStep
from cio_jax.model import render


class Recorder:
    """Offscreen frames of the player's state: a camera following root and goal, the goal
    marker, the contact forces and the overlay of the viewer."""

    def __init__(self, player: Player, width: int, height: int):
        self.player = player
        self.renderer = mujoco.Renderer(player.model, height=height, width=width)
        self.camera = render.follow_camera(player.ch)
        self.option = player.scene_option()

    def frame(self, rec: PlayStep) -> np.ndarray:
        p = self.player
        render.aim(self.camera, p.ch, p.root(), rec.goal)
        self.renderer.update_scene(p.data, camera=self.camera, scene_option=self.option)
        p.decorate(self.renderer.scene, rec.forces)
        return render.overlay_text(self.renderer.render().copy(), p.overlay(rec))

    def close(self) -> None:
        self.renderer.close()


def play_script(player: Player, script: GoalScript, recorder: Recorder | None = None):
    """Run `script.duration` s of simulated time (round(duration / Δt) steps) from the
    player's current state. Returns (records [K], frames [K, H, W, 3] or None)."""
    steps = int(round(script.duration / player.ch.dt))
    records, frames = [], []
    for k in range(steps):
        try:
            rec = player.step(script.goal_at(k * player.ch.dt))
        except hard_physics.SimulationDiverged as e:
            raise FloatingPointError(f"cio-play: step {k} (t = {k * player.ch.dt:.2f} s): {e}") from None
        records.append(rec)
        if not np.all(np.isfinite(player.data.qpos)):
            raise FloatingPointError(f"cio-play: the state became non-finite at step {k} (t = {rec.t:.2f} s)")
        if recorder is not None:
            frames.append(recorder.frame(rec))
    return records, (np.stack(frames) if frames else None)


def summary(player: Player, records: list[PlayStep], fall_ratio: float = 0.7) -> dict:
    """play.json: dt, step_ms (median, the first step's compile excluded), fell, and one
    object per control step."""
    ms = [r.step_ms for r in records[1:]] or [r.step_ms for r in records]
    return {
        "character": player.ch.name, "mode": player.econfig.mode, "dt": player.ch.dt, "n_steps": len(records),
        "step_ms": float(np.median(ms)),
        "fell": bool(any(player.fell(r.root_height, fall_ratio) for r in records)),
        "final_distance_to_goal": float(records[-1].distance_to_goal) if records else None,
        "steps": [{"t": round(r.t, 9), "goal": [float(x) for x in r.goal],
                   "distance_to_goal": r.distance_to_goal, "root_force_ratio": r.root_force_ratio,
                   "root_height": r.root_height, "step_ms": r.step_ms} for r in records],
    }
