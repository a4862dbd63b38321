"""Branched segments that start where the *policy* goes (ours; DAgger-style).

`segments.initial_states` starts a child segment at step b of its parent's optimised
trajectory X̄_parent. The network, run alone, leaves that trajectory within a few steps
(cio-eval's training-task drift), and then meets states no trajectory ever visited. With
`outer.policy_branches`, once the coupling is on, a child starts instead at the state the
policy reaches after b control steps (execute.py, noiseless, T = 1 execution) from its
parent's start toward its parent's goal — pose, incoming velocity, previous forces and
memory — and its goal keeps its offset from that start. The trajectory optimiser then
supplies the optimal way on from the states the policy actually reaches, as DAgger
queries an expert on the learner's own states.

Depth by depth (a child's start needs its parent's): for depth d = 1 … B, every segment
at depth d − 1 is rolled out for T steps (one vmapped `lax.scan`), and each child takes the
state at its branch step. Cost per outer step: n_trials × B × T control steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import configuration, costs, execute, physics
from cio_jax.character import Character
from cio_jax.coupling import PolicyTask
from cio_jax.segments import Segments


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


def policy_starts(ch: Character, pconfig, econfig, weights, pol, segments: Segments, task: costs.TaskData,
                  ptask: PolicyTask, horizon: int) -> tuple[costs.TaskData, PolicyTask]:
    """`initial_states`' (task, ptask) [N] with every child's start moved to the state the
    policy reaches from its parent's start after the child's branch step."""
    depth = depths(segments)
    parent = np.asarray(segments.parent)
    steps = jnp.broadcast_to  # goals and headings are constant over a rollout

    def roll(q, v_prev, f_prev, r, goal, heading):
        start = execute.ExecState(q=q, v_prev=v_prev, f_prev=f_prev, r=r)
        return execute.visited_states(ch, pconfig, econfig, weights, pol, start,
                                      steps(goal, (horizon, 3)), steps(heading, (horizon,)))

    for d in range(1, int(depth.max(initial=0)) + 1):
        kids = np.flatnonzero(depth == d)
        if kids.size == 0:
            continue
        par = parent[kids]
        states = jax.vmap(roll)(task.q_init[par], ptask.v_prev[par], ptask.f_prev[par], ptask.r_init[par],
                                task.goal[par], task.heading[par])  # [K, T + 1, ...]
        b = segments.branch_step[kids]
        at = lambda a, k=0: a[jnp.arange(kids.size), b + k]
        q_b = at(states.q)
        v_init = jax.vmap(lambda a, c: configuration.difference(ch, a, c))(q_b, at(states.q, 1)) / ch.dt
        start = jax.vmap(lambda q: physics.forward_kinematics(ch, q).xpos[ch.root_body])(q_b)
        goal = start + segments.offset[kids].astype(start.dtype)
        if ch.spec.goal_space == "horizontal":
            goal = goal.at[:, 2].set(start[:, 2])
        task = task._replace(q_init=task.q_init.at[kids].set(q_b), v_init=task.v_init.at[kids].set(v_init),
                             goal=task.goal.at[kids].set(goal))
        ptask = PolicyTask(v_prev=ptask.v_prev.at[kids].set(at(states.v_prev)),
                           f_prev=ptask.f_prev.at[kids].set(at(states.f_prev)),
                           r_init=ptask.r_init.at[kids].set(at(states.r)))
    return task, ptask
