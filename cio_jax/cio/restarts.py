"""Restarts of stuck tasks from the solution of the nearest passing task (ours).

CIO from the trivial initialisation settles some tasks in a poor local minimum: a walker
that pivots on one foot's corner and never swings the other, a flyer hovering in place.
Their final cost stands out (seed 1 of the biped: 17–87 against 4–13 for the tasks that
pass). Every task starts from the same pose, so a task that passed is a feasible
trajectory from the stuck task's start; only its goal differs. A restart hands each
stuck task the trajectory of the passing task whose goal is nearest,

    d(i, j) = ‖g_i − g_j‖ + ℓ |heading_i − heading_j|   (ℓ = 0.5 m per radian, walkers),

and optimises all tasks again from there at full physics (one compiled batch: the N
tasks keep their shapes; passing tasks restart from their own solution). A task keeps
the restarted trajectory only if its cost is lower than before, so a restart never makes
a task worse.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import solver
from cio_jax.cio import problem as problem_lib
from cio_jax.cio.costs import CostWeights, TaskData
from cio_jax.model.character import Character

HEADING_LENGTH = 0.5  # m per radian of heading difference in the donor distance


def nearest_donors(ch: Character, tasks: TaskData, passing: np.ndarray) -> np.ndarray:
    """[N] for each task, the passing task with the nearest goal (itself if it passes);
    −1 where no task passes."""
    passing = np.asarray(passing, bool)
    if not passing.any():
        return np.full(passing.shape, -1)
    goal = np.asarray(tasks.goal)
    dist = np.linalg.norm(goal[:, None] - goal[None], axis=-1)
    if ch.spec.goal_space == "horizontal":
        heading = np.asarray(tasks.heading)
        turn = np.abs((heading[:, None] - heading[None] + np.pi) % (2 * np.pi) - np.pi)
        dist = dist + HEADING_LENGTH * turn
    dist = np.where(passing[None], dist, np.inf)
    return np.where(passing, np.arange(passing.size), np.argmin(dist, axis=1))


def restart_stuck(problem: solver.BandedLeastSquares, ch: Character, tasks: TaskData,
                  weights: CostWeights, state: solver.SolverState, stuck: np.ndarray,
                  iterations: int, mu0: float = 1e-2, callback=None) -> tuple[solver.SolverState, dict]:
    """Restart the `stuck` tasks ([N] bool) from their nearest passing neighbour's
    trajectory (`nearest_donors`) for `iterations` LM iterations at full physics; keep a
    restarted trajectory where its cost is lower. Returns the new state and a report
    {"restarted": [task], "donors": [task], "improved": [task]}."""
    stuck = np.asarray(stuck, bool)
    donors = nearest_donors(ch, tasks, ~stuck)
    report = {"restarted": [], "donors": [], "improved": []}
    if not stuck.any() or donors[0] < 0:
        return state, report
    x0 = jax.tree.map(lambda a: a[jnp.asarray(donors)], state.x)
    new = problem_lib.optimize_tasks(problem, ch, tasks, weights, iterations, 1.0, 0, mu0, x0=x0,
                                     callback=callback)
    better = stuck & (np.asarray(new.cost) < np.asarray(state.cost))
    keep = jnp.asarray(better)

    def pick(a, b):
        return jnp.where(keep.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)

    merged = jax.tree.map(pick, new, state)
    report = {"restarted": np.flatnonzero(stuck).tolist(), "donors": donors[stuck].tolist(),
              "improved": np.flatnonzero(better).tolist()}
    return merged, report
