"""Branched segments that start where the *policy* goes (ours; DAgger-style).

`segments.initial_states` starts a child segment at step b of its parent's optimised
trajectory X̄_parent. The network, run alone, leaves that trajectory within a few steps
(cio-eval's training-task drift), and then meets states no trajectory ever visited. With
`outer.policy_branch_steps` = k > 0, once the coupling is on, a child starts instead at
the state the policy reaches (execute.py, noiseless, T = 1 execution, toward the parent's
goal) after k' = min(k, b) control steps from the parent's trajectory at step b − k' —
pose, incoming velocity, previous forces and memory — and its goal keeps its offset from
that start. The trajectory optimiser then supplies the optimal way on from states the
policy actually reaches, as DAgger queries an expert on the learner's own states.

k bounds how far off the trajectories the starts may be: rolling the policy from the
parent's very start (k ≥ T) made the swimmer's costs explode as soon as the coupling
began (CIO cost 1.3 → 22000 within 4 outer steps: the young network sends the children
where no 2 s trajectory reaches the goal; README).

Depth by depth (a child's start at b − k' = 0 is its parent's start, which may itself
have moved): per depth one vmapped `lax.scan` of k + 1 steps over that depth's children (the last one
gives the child's initial velocity). Cost per outer step: (N − n_trials) × (k + 1) control steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import costs, execute
from cio_jax.character import Character
from cio_jax.coupling import PolicyTask
from cio_jax.segments import Segments, goals_from, trajectory_state, where_rows
from cio_jax.trajectory import Trajectory


def depths(segments: Segments) -> np.ndarray:
    """Depth [N] of every segment in its chain (0 for trial roots)."""
    parent = np.asarray(segments.parent)
    depth = np.zeros(parent.shape[0], np.int64)
    for i in range(parent.shape[0]):
        j = i
        while parent[j] >= 0:
            depth[i] += 1
            j = parent[j]
    return depth


def policy_starts(ch: Character, pconfig, econfig, weights, pol, segments: Segments, x: Trajectory,
                  task: costs.TaskData, ptask: PolicyTask, steps: int) -> tuple[costs.TaskData, PolicyTask]:
    """`initial_states`' (task, ptask) [N] with every child's start moved to the state the
    policy reaches after k' = min(steps, b) control steps from its parent's trajectory x
    [N] at step b − k' (b its branch step)."""
    depth = depths(segments)
    parent = np.asarray(segments.parent)

    def roll(q, v_prev, f_prev, r, goal, heading):
        start = execute.ExecState(q=q, v_prev=v_prev, f_prev=f_prev, r=r)
        return execute.visited_states(ch, pconfig, econfig, weights, pol, start,
                                      jnp.broadcast_to(goal, (steps + 1, 3)), jnp.broadcast_to(heading, (steps + 1,)))

    for d in range(1, int(depth.max(initial=0)) + 1):
        kids = np.flatnonzero(depth == d)
        par = parent[kids]
        b = segments.branch_step[kids]
        k = jnp.minimum(b, steps)
        j = b - k  # the rollout starts on the parent's trajectory at step j (j = 0: the parent's start)
        on_x = trajectory_state(ch, x, par, j)
        on_start = (task.q_init[par], ptask.v_prev[par], ptask.f_prev[par], ptask.r_init[par])
        begin = [where_rows(j == 0, a, c) for a, c in zip(on_start, on_x)]
        states = jax.vmap(roll)(*begin, task.goal[par], task.heading[par])  # [K, steps + 2, ...]
        rows = jnp.arange(kids.size)
        q_b = states.q[rows, k]
        v_init = states.v_prev[rows, k + 1]  # the policy's next velocity, as a parent's next step
        task = task._replace(q_init=task.q_init.at[kids].set(q_b), v_init=task.v_init.at[kids].set(v_init),
                             goal=task.goal.at[kids].set(goals_from(ch, segments.offset[kids], q_b)))
        ptask = PolicyTask(v_prev=ptask.v_prev.at[kids].set(states.v_prev[rows, k]),
                           f_prev=ptask.f_prev.at[kids].set(states.f_prev[rows, k]),
                           r_init=ptask.r_init.at[kids].set(states.r[rows, k]))
    return task, ptask
