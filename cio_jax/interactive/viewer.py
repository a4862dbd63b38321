"""cio-play in MuJoCo's viewer: the policy in real time, the goal where the user puts it.

The goal is the green mocap sphere: drag it with Ctrl + right mouse button (MuJoCo's mocap
perturbation), or move it with the keyboard — arrow keys 0.25 m along x / y, Page Up /
Page Down along z (swimmers), Backspace puts the character back at the start. One
control step per Δt of simulated time, paced to the wall clock (a step slower than Δt
runs late rather than skipping). The overlay shows time, the control step's milliseconds,
the distance to the goal and the execution's root force ratio; the contact forces are drawn
(soft mode: spheres at the contact points; mujoco mode: MuJoCo's contact-force arrows).
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np

from cio_jax.execution.hard_physics import SimulationDiverged
from cio_jax.interactive.player import Player

STEP = 0.25  # m a key press moves the goal
KEYS = {262: (0, +1), 263: (0, -1), 265: (1, +1), 264: (1, -1), 266: (2, +1), 267: (2, -1)}  # GLFW codes
BACKSPACE = 259


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def run_viewer(player: Player, goal0, duration: float | None = None, realtime: bool = True,
               screenshot: str | None = None, on_step=None) -> list:
    """Open the viewer and run until it closes (or `duration` s of simulated time). Returns
    the PlayStep records. `screenshot`: a PNG of the screen (the X display) at the end;
    `on_step(rec)` is called after every step (progress printing)."""
    import mujoco
    import mujoco.viewer

    pending = {"reset": False}
    lock = threading.Lock()
    mocap = player.goal_mocap
    player.data.mocap_pos[mocap] = np.asarray(goal0, np.float64)

    def on_key(key: int) -> None:
        with lock:
            if key in KEYS:
                axis, sign = KEYS[key]
                if axis < 2 or not player.horizontal:
                    player.data.mocap_pos[mocap, axis] += sign * STEP
            elif key == BACKSPACE:
                pending["reset"] = True

    records = []
    with mujoco.viewer.launch_passive(player.model, player.data, key_callback=on_key) as handle:
        if player.sim is not None:
            handle.opt.flags[mujoco.mjtVisFlag.mjVIS_CONTACTFORCE] = True
        handle.cam.distance = 3.5 if player.horizontal else 2.5
        start = time.perf_counter()
        while handle.is_running() and (duration is None or player.t < duration - 1e-9):
            with lock, handle.lock():
                if pending["reset"]:
                    goal = player.data.mocap_pos[mocap].copy()
                    player.reset()
                    player.data.mocap_pos[mocap] = goal
                    start, pending["reset"] = time.perf_counter() - player.t, False
                goal = player.data.mocap_pos[mocap].copy()
                try:
                    rec = player.step(goal)
                except SimulationDiverged as e:  # MuJoCo would reset; say so and start again
                    print(f"[cio-play] {e}; back to the start", flush=True)
                    player.reset()
                    player.data.mocap_pos[mocap] = goal
                    start = time.perf_counter()
                    continue
                handle.user_scn.ngeom = 0
                player.decorate(handle.user_scn, rec.forces)
                if player.horizontal:  # the viewer drags the marker in 3D: keep it on the ground
                    player.data.mocap_pos[mocap, 2] = 0.05
            handle.set_texts((None, None, "\n".join(player.overlay(rec)), None))  # takes the viewer's lock itself
            handle.cam.lookat[:] = player.root() if not player.horizontal else [*player.root()[:2], 0.6]
            handle.sync()
            records.append(rec)
            if on_step is not None:
                on_step(rec)
            if realtime:
                time.sleep(max(0.0, start + player.t - time.perf_counter()))
        if screenshot:
            handle.sync()
            time.sleep(0.5)
            grab_screen(screenshot)
    for thread in threading.enumerate():  # let the viewer's thread close its window before Python exits
        if "_launch_internal" in thread.name:  # (exiting under it segfaults in GLFW)
            thread.join(timeout=5.0)
    return records


def grab_screen(path: str) -> str:
    """Save the X display as a PNG (Pillow's X11 capture), cropped to what is drawn (under
    Xvfb: the viewer's window on a black screen), e.g. for the docs."""
    from PIL import ImageGrab

    image = ImageGrab.grab(xdisplay=os.environ.get("DISPLAY"))
    box = image.getbbox()
    (image.crop(box) if box else image).save(path)
    return path
