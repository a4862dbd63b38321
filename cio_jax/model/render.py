"""Offscreen frames and videos of trajectories (MuJoCo's renderer; EGL on a headless machine).

`render_trajectories(ch, q [N, S, nq], goals [N, 3] or [N, S, 3])` renders each task from a camera that
follows the root, marks its goal with a green sphere, tiles up to `max_tasks` clips into a
grid and returns frames [S, H, W, 3] (uint8); `save_video` writes them as GIF or mp4.
`follow_camera`, `aim`, `add_force_markers` and `overlay_text` are shared with cio-play.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import imageio.v3 as iio  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from cio_jax.model.character import Character  # noqa: E402


def _add_marker(scene, pos, rgba, size=0.05):
    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([size, 0, 0]),
                        np.asarray(pos, np.float64), np.eye(3).ravel(), np.asarray(rgba, np.float32))
    scene.ngeom += 1


def follow_camera(ch: Character) -> mujoco.MjvCamera:
    """A free camera at the distance and angle our clips use; `aim` points it."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance = 3.0 if ch.spec.goal_space == "horizontal" else 2.2
    cam.elevation = -20.0
    cam.azimuth = 120.0
    return cam


def aim(cam: mujoco.MjvCamera, ch: Character, root, goal) -> None:
    """Look at the midpoint of the root [3] and the goal [3] (walkers: at hip height)."""
    root, goal = np.asarray(root), np.asarray(goal)
    cam.lookat[:] = 0.5 * (root + goal) if ch.spec.goal_space == "3d" else [*(0.5 * (root[:2] + goal[:2])), 0.6]


def goal_marker_position(ch: Character, goal) -> np.ndarray:
    """Where a goal [3] is drawn: itself in 3D, on the ground for walkers."""
    goal = np.asarray(goal, np.float64)
    return goal.copy() if ch.spec.goal_space == "3d" else np.array([goal[0], goal[1], 0.05])


def add_force_markers(scene, ch: Character, data: mujoco.MjData, forces) -> None:
    """A red sphere at every contact point whose force [C, 3] exceeds 2 % of m g, its
    radius growing with the force (`data` through mj_kinematics at the pose)."""
    if forces is None or not ch.n_contacts:
        return
    mg = ch.total_mass * 9.81
    for c in range(ch.n_contacts):
        mag = np.linalg.norm(forces[c])
        if mag > 0.02 * mg:
            body = ch.contact_body[c]
            p = data.xpos[body] + data.xmat[body].reshape(3, 3) @ ch.contact_local_pos[c]
            _add_marker(scene, p, [1.0, 0.2, 0.1, 1.0], 0.015 + 0.03 * mag / mg)


def overlay_text(frame: np.ndarray, lines: list[str]) -> np.ndarray:
    """The frame [H, W, 3] with `lines` written in its top-left corner on a dark band."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    height = 12 * len(lines) + 6
    draw.rectangle([0, 0, max(8 + 6 * max(map(len, lines), default=0), 10), height], fill=(20, 20, 20))
    for i, line in enumerate(lines):
        draw.text((4, 3 + 12 * i), line, fill=(240, 240, 240))
    return np.asarray(img)


def render_clip(ch: Character, q: np.ndarray, goal: np.ndarray, width=320, height=240,
                forces: np.ndarray | None = None) -> np.ndarray:
    """Frames [S, H, W, 3] of one trajectory q [S, nq] with its goal [3] (or a moving goal
    [S, 3]) marked."""
    goals = np.broadcast_to(np.asarray(goal, np.float64), (q.shape[0], 3))
    model = ch.mj_model
    data = mujoco.MjData(model)
    cam = follow_camera(ch)
    frames = []
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        for t in range(q.shape[0]):
            data.qpos[:] = q[t]
            mujoco.mj_kinematics(model, data)
            aim(cam, ch, data.xpos[ch.root_body], goals[t])
            renderer.update_scene(data, camera=cam)
            _add_marker(renderer.scene, goal_marker_position(ch, goals[t]), [0.1, 0.9, 0.2, 1.0], 0.06)
            add_force_markers(renderer.scene, ch, data, None if forces is None else forces[t])
            frames.append(renderer.render().copy())
    return np.stack(frames)


def render_trajectories(ch: Character, q, goals, max_tasks: int = 4, width=320, height=240,
                        forces=None) -> np.ndarray:
    """Tile the clips of the first `max_tasks` tasks into a 2-column grid."""
    q, goals = np.asarray(q), np.asarray(goals)
    n = min(max_tasks, q.shape[0])
    clips = [render_clip(ch, q[i], goals[i], width, height,
                         None if forces is None else np.asarray(forces)[i]) for i in range(n)]
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    S = clips[0].shape[0]
    grid = np.zeros((S, rows * height, cols * width, 3), np.uint8)
    for i, clip in enumerate(clips):
        r, c = divmod(i, cols)
        grid[:, r * height:(r + 1) * height, c * width:(c + 1) * width] = clip
    return grid


def save_video(frames: np.ndarray, path: str, fps: float = 20.0) -> str:
    """Write frames [S, H, W, 3] as .gif or .mp4 (by extension)."""
    if path.endswith(".gif"):
        iio.imwrite(path, frames, duration=1000.0 / fps, loop=0)
    else:
        iio.imwrite(path, frames, fps=fps, codec="libx264", macro_block_size=1)
    return path
