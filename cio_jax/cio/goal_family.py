"""Tasks solved as one family of motions: a continuation in the goal (ours; issue 27).

CIO from the trivial initialisation answers two goals a few degrees apart with unrelated
motions (docs/experiments.md §31: the swimmer's trials 5° apart are solved 0.80 rad apart,
two unrelated directions 1.15 rad), and a network fitted to such isolated optima learns
each by rote and nothing between them. Warm-started from a neighbour's solution and moved
toward its own goal in small turns, a task lands on the neighbour's family instead
(0.26 rad at 5°, at the same cost). Here that is done for a batch:

    solve_toward   every task k from its own start trajectory x0_k, its goal moved in
                   `stages` steps from goal0_k to its goal g_k around its start root p_k:
                   the direction by slerp, the distance linearly (walkers: the heading too),
                   `iterations` LM iterations a stage at full physics, `polish` more at the last
    solve_family   tasks that share one start (the trials from rest): the root direction d₀
                   solved from rest (with the physics continuation), then `solve_toward`
                   from its solution, so trial k is the end of a path of small turns from d₀
                   and neighbouring goals are the ends of neighbouring paths (away from −d₀,
                   where the paths part: a swimmer turning around picks a side)

Shapes: N tasks, S = T + 1 steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import solver
from cio_jax.checks import at_least
from cio_jax.cio import problem as problem_lib
from cio_jax.cio.costs import CostWeights, TaskData
from cio_jax.cio.tasks import root_positions
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory

FORWARD = (1.0, 0.0, 0.0)  # the characters' forward axis in their reference pose (+x)


def turned(tasks: TaskData, start: np.ndarray, goal0: np.ndarray, heading0: np.ndarray, s: float) -> TaskData:
    """`tasks` with their goals the fraction s of the way from goal0 [N, 3] to their own,
    around their start roots `start` [N, 3]: direction by slerp, distance and heading linearly."""
    u0, u1 = goal0 - start, np.asarray(tasks.goal) - start
    r0, r1 = np.linalg.norm(u0, axis=1), np.linalg.norm(u1, axis=1)
    e0, e1 = u0 / np.maximum(r0, 1e-12)[:, None], u1 / np.maximum(r1, 1e-12)[:, None]
    omega = np.arccos(np.clip(np.sum(e0 * e1, axis=1), -1.0, 1.0))
    sin = np.maximum(np.sin(omega), 1e-9)
    w0 = np.where(omega > 1e-6, np.sin((1 - s) * omega) / sin, 1 - s)
    w1 = np.where(omega > 1e-6, np.sin(s * omega) / sin, s)
    e = w0[:, None] * e0 + w1[:, None] * e1
    e /= np.maximum(np.linalg.norm(e, axis=1), 1e-12)[:, None]
    h1 = np.asarray(tasks.heading)
    turn = np.angle(np.exp(1j * (h1 - heading0)))  # the shorter way round
    dtype = tasks.goal.dtype
    return tasks._replace(goal=jnp.asarray(start + ((1 - s) * r0 + s * r1)[:, None] * e, dtype),
                          heading=jnp.asarray(heading0 + s * turn, dtype))


def solve_toward(problem: solver.BandedLeastSquares, ch: Character, tasks: TaskData, weights: CostWeights,
                 x0: Trajectory, goal0, heading0, stages: int, iterations: int, polish: int = 0,
                 on_stage=None) -> solver.SolverState:
    """Every task from x0 [N] with its goal moved from goal0 [N, 3] (heading from heading0
    [N]) to its own in `stages` steps; `on_stage(s, state)` after each (progress)."""
    at_least("stages", stages, 1)
    at_least("iterations", iterations, 1)
    start = np.asarray(root_positions(ch, tasks.q_init))
    goal0, heading0 = np.asarray(goal0, float), np.asarray(heading0, float)
    x = x0
    for s in range(1, stages + 1):
        st = problem_lib.optimize_tasks(problem, ch, turned(tasks, start, goal0, heading0, s / stages), weights,
                                        iterations + (polish if s == stages else 0), x0=x)
        x = st.x
        if on_stage is not None:
            on_stage(s, st)
    return st


def solve_family(problem: solver.BandedLeastSquares, ch: Character, tasks: TaskData, weights: CostWeights,
                 stages: int, iterations: int, root_iterations: int, continuation_start: float = 1.0,
                 continuation_ramp: int = 0, polish: int | None = None, root_direction=FORWARD,
                 on_stage=None) -> solver.SolverState:
    """Tasks [N] that share one start, solved as one family from the direction `root_direction`
    (its goal at the tasks' median distance; walkers: heading along it): that task from rest
    with `root_iterations` LM iterations and the physics continuation, then `solve_toward`
    every task from its solution (`polish` default: 2 × `iterations`)."""
    q0, v0 = np.asarray(tasks.q_init), np.asarray(tasks.v_init)
    if not (np.allclose(q0, q0[:1]) and np.allclose(v0, v0[:1])):
        raise ValueError("tasks: solve_family needs tasks that share one start (q_init, v_init); "
                         "use solve_toward for tasks with their own start trajectories")
    start = np.asarray(root_positions(ch, q0[:1]))[0]
    d0 = np.asarray(root_direction, float)
    d0 = d0 / np.linalg.norm(d0)
    radius = float(np.median(np.linalg.norm(np.asarray(tasks.goal) - start, axis=1)))
    n = q0.shape[0]
    goal0 = np.tile(start + radius * d0, (n, 1))
    walker = ch.spec.goal_space == "horizontal"
    heading0 = np.full(n, np.arctan2(d0[1], d0[0]) if walker else 0.0)
    root = turned(jax.tree.map(lambda a: a[:1], tasks), start[None], goal0[:1], heading0[:1], 0.0)
    root = problem_lib.optimize_tasks(problem, ch, root, weights, root_iterations, continuation_start,
                                      continuation_ramp)
    x0 = jax.tree.map(lambda a: jnp.repeat(a, n, 0), root.x)
    return solve_toward(problem, ch, tasks, weights, x0, goal0, heading0, stages, iterations,
                        2 * iterations if polish is None else polish, on_stage)
