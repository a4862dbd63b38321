"""Task sampling: N goals around the reference pose.

Horizontal goals (walkers): distance `distance` in a uniformly random direction θ, heading
θ + U(−max_heading_offset, +max_heading_offset). 3D goals (swimmers): distance `distance`
in a uniformly random direction on the sphere; heading unused (0).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.checks import at_least
from cio_jax.cio.costs import TaskData
from cio_jax.model import physics
from cio_jax.model.character import Character


def check_tasks(tasks: TaskData) -> None:
    """Host-side: every goal, heading and start finite (a NaN goal would otherwise surface as
    a NaN cost iterations later). Skipped for traced arrays (inside jit)."""
    for field in ("goal", "heading", "q_init", "v_init"):
        try:
            bad = ~np.isfinite(np.asarray(getattr(tasks, field)))
        except jax.errors.TracerArrayConversionError:
            return
        if bad.any():
            rows = np.flatnonzero(bad.reshape(bad.shape[0], -1).any(axis=1)) if bad.ndim else []
            raise ValueError(f"tasks.{field}: must be finite; tasks {list(map(int, rows))[:8]} hold NaN or inf")


def sample_tasks(ch: Character, key, n_tasks: int, distance: float = 1.0,
                 max_heading_offset_deg: float = 45.0, q_init=None) -> TaskData:
    """`n_tasks` tasks starting at rest from `q_init` (default: the reference pose)."""
    at_least("n_tasks", n_tasks, 1)
    if not (np.isfinite(distance) and distance >= 0):
        raise ValueError(f"distance: must be a finite number >= 0 m, got {distance}")
    if not 0 <= max_heading_offset_deg <= 180:
        raise ValueError(f"max_heading_offset_deg: must be in [0, 180], got {max_heading_offset_deg}")
    q0 = jnp.asarray(ch.reference_qpos if q_init is None else q_init)
    if q0.shape != (ch.nq,):
        raise ValueError(f"q_init: expected shape ({ch.nq},), got {q0.shape}")
    k_dir, k_head = jax.random.split(key)
    # root position from the reference pose (free root: qpos[0:3])
    start = root_position(ch, np.asarray(q0))
    direction, theta = goal_directions(ch, k_dir, n_tasks)
    if ch.spec.goal_space == "horizontal":
        offset = jnp.deg2rad(max_heading_offset_deg) * jax.random.uniform(k_head, (n_tasks,), minval=-1.0, maxval=1.0)
        heading = theta + offset
    else:
        heading = jnp.zeros(n_tasks)
    goal = jnp.asarray(start) + distance * direction
    return TaskData(
        q_init=jnp.broadcast_to(q0, (n_tasks, ch.nq)),
        v_init=jnp.zeros((n_tasks, ch.nv), q0.dtype),
        goal=goal.astype(q0.dtype),
        heading=heading.astype(q0.dtype),
    )


def goal_directions(ch: Character, key, n: int) -> tuple[jax.Array, jax.Array]:
    """Unit directions [n, 3] to the goals and their azimuths θ [n]: horizontal for walkers;
    for 3D goals uniform on the sphere, or on its band within `max_goal_elevation_deg` of
    the horizontal (uniform on the sphere ⇔ z uniform in [−1, 1]; θ is then 0)."""
    if ch.spec.goal_space == "horizontal":
        theta = jax.random.uniform(key, (n,), minval=-jnp.pi, maxval=jnp.pi)
        return jnp.stack([jnp.cos(theta), jnp.sin(theta), jnp.zeros_like(theta)], axis=1), theta
    if ch.spec.max_goal_elevation_deg >= 90.0:
        v = jax.random.normal(key, (n, 3))
        return v / jnp.linalg.norm(v, axis=1, keepdims=True), jnp.zeros(n)
    k_z, k_az = jax.random.split(key)
    top = np.sin(np.deg2rad(ch.spec.max_goal_elevation_deg))
    z = jax.random.uniform(k_z, (n,), minval=-top, maxval=top)
    az = jax.random.uniform(k_az, (n,), minval=-jnp.pi, maxval=jnp.pi)
    r = jnp.sqrt(1.0 - z**2)
    return jnp.stack([r * jnp.cos(az), r * jnp.sin(az), z], axis=1), jnp.zeros(n)


@functools.partial(jax.jit, static_argnums=0)
def root_positions(ch: Character, q) -> jax.Array:
    """Root body positions [..., 3] of poses q [..., nq] (traceable: goals inside jit use it).
    Jitted: run eagerly, the kinematics would dispatch (and compile) op by op, ~7 s."""
    q = jnp.asarray(q)
    flat = jax.vmap(lambda qq: physics.forward_kinematics(ch, qq).xpos[ch.root_body])(q.reshape(-1, q.shape[-1]))
    return flat.reshape(*q.shape[:-1], 3)


def root_position(ch: Character, q) -> np.ndarray:
    import mujoco

    d = mujoco.MjData(ch.mj_model)
    d.qpos[:] = q
    mujoco.mj_kinematics(ch.mj_model, d)
    return np.array(d.xpos[ch.root_body])
