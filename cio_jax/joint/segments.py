"""Training data: trials and branched segments (METHOD.md).

N = n_trials × (1 + n_branches) trajectory segments, trial k owning the chain
k·(1+B), …, k·(1+B)+B. Segment 0 of a chain starts at the reference pose at rest with zero
memory; segment j > 0 starts from its parent's (segment j−1) *current* trajectory at a
random step b_j ∈ [1, T−1], with a new random goal. Goals are stored relative to the
segment's start (offset `distance` m in a random direction, heading offset within
±max_heading_offset of the travel direction), so the goal follows the start when the
parent's trajectory changes. `initial_states` re-derives every segment's initial state
and goal from the current trajectories; called at the start of every outer step (a
child sees its parent's trajectory of the previous step).

Shapes: parent [N] (−1 for trial roots), branch_step [N], offset [N, 3], heading_offset [N].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.checks import at_least
from cio_jax.cio import costs, tasks
from cio_jax.joint.coupling import PolicyTask
from cio_jax.model import configuration
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory


class Segments(NamedTuple):
    parent: jax.Array  # [N] int32
    branch_step: jax.Array  # [N] int32
    offset: jax.Array  # [N, 3] goal − start
    heading_offset: jax.Array  # [N] goal heading − travel direction (rad)


def make_segments(ch: Character, key, n_trials: int, n_branches: int, horizon: int,
                  distance: float = 1.0, max_heading_offset_deg: float = 45.0) -> Segments:
    at_least("n_trials", n_trials, 1)
    at_least("n_branches", n_branches, 0)
    if n_branches and horizon < 2:
        raise ValueError(f"horizon: branching needs horizon >= 2, got {horizon}")
    per = 1 + n_branches
    n = n_trials * per
    k_goal, k_step = jax.random.split(key)
    sampled = tasks.sample_tasks(ch, k_goal, n, distance, max_heading_offset_deg)
    start = tasks.root_position(ch, np.asarray(ch.reference_qpos))
    offset = sampled.goal - jnp.asarray(start, sampled.goal.dtype)
    travel = jnp.arctan2(offset[:, 1], offset[:, 0])
    heading_offset = sampled.heading - travel if ch.spec.goal_space == "horizontal" else jnp.zeros(n, offset.dtype)
    depth = np.arange(n) % per
    parent = np.where(depth == 0, -1, np.arange(n) - 1).astype(np.int32)
    step = jax.random.randint(k_step, (n,), 1, max(horizon, 2))
    step = jnp.where(depth == 0, 0, step).astype(jnp.int32)
    return Segments(jnp.asarray(parent), step, offset, heading_offset)


def root_trials(segments: Segments) -> np.ndarray:
    return np.flatnonzero(np.asarray(segments.parent) < 0)


def where_rows(mask, a, b):
    """a where mask [K] else b, row by row (any trailing shape)."""
    return jnp.where(mask.reshape((-1,) + (1,) * (b.ndim - 1)), a, b)


def trajectory_state(ch: Character, x: Trajectory, p, j):
    """The state of trajectories x at steps j [K] of tasks p [K], as a segment starting
    there needs it: (pose, incoming velocity, previous forces, memory); at j = 0 the
    incoming velocity is 0 and the forces those of step 0."""
    q_j = x.q[p, j]
    before = jnp.maximum(j - 1, 0)
    v_prev = jax.vmap(lambda a, c: configuration.difference(ch, a, c))(x.q[p, before], q_j) / ch.dt
    return q_j, v_prev, x.f[p, before], x.r[p, j]


def goals_from(ch: Character, offset, q0):
    """Goals [K, 3] at `offset` [K, 3] from the root of the start poses q0 [K, nq]
    (walkers: at the start's height)."""
    start = tasks.root_positions(ch, q0)
    goal = start + offset.astype(start.dtype)
    return goal.at[:, 2].set(start[:, 2]) if ch.spec.goal_space == "horizontal" else goal


def initial_states(ch: Character, segments: Segments, x: Trajectory | None, n_memory: int,
                   dtype=jnp.float64) -> tuple[costs.TaskData, PolicyTask]:
    """Every segment's initial state and goal; roots from the reference pose at rest, the
    others from their parent's trajectory in `x` [N] (None: all from the reference)."""
    n = segments.parent.shape[0]
    q_ref = jnp.asarray(ch.reference_qpos, dtype)
    zeros_v = jnp.zeros((n, ch.nv), dtype)
    zeros_f = jnp.zeros((n, ch.n_contacts, 3), dtype)
    zeros_r = jnp.zeros((n, n_memory), dtype)
    q0 = jnp.broadcast_to(q_ref, (n, ch.nq))
    v_init, v_prev, f_prev, r_init = zeros_v, zeros_v, zeros_f, zeros_r
    if x is not None:
        is_child = segments.parent >= 0
        p = jnp.maximum(segments.parent, 0)
        b = segments.branch_step
        q_b, child_v_prev, child_f_prev, child_r = trajectory_state(ch, x, p, b)
        child_v_init = jax.vmap(lambda a, c: configuration.difference(ch, a, c))(q_b, x.q[p, b + 1]) / ch.dt
        q0 = where_rows(is_child, q_b, q0)
        v_init = where_rows(is_child, child_v_init, v_init)
        v_prev = where_rows(is_child, child_v_prev, v_prev)
        f_prev = where_rows(is_child, child_f_prev, f_prev)
        r_init = where_rows(is_child, child_r, r_init)
    goal = goals_from(ch, segments.offset, q0)
    if ch.spec.goal_space == "horizontal":
        heading = jnp.arctan2(segments.offset[:, 1], segments.offset[:, 0]) + segments.heading_offset
    else:
        heading = jnp.zeros(n, dtype)
    task = costs.TaskData(q_init=q0, v_init=v_init, goal=goal, heading=heading.astype(dtype))
    return task, PolicyTask(v_prev=v_prev, f_prev=f_prev, r_init=r_init)
