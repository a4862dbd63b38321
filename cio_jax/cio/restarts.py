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

    restart_stuck(...)    one round: the given stuck tasks from their donors
    restart_rounds(...)   up to `rounds` rounds on the tasks that fail `criteria`, as
                          cio-optimize runs them after its main solve (`restarts=<k>`)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import solver
from cio_jax.checks import at_least
from cio_jax.cio import metrics as metrics_lib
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
                  iterations: int, mu0: float = 1e-2, callback=None,
                  export_key: str | None = None) -> tuple[solver.SolverState, dict]:
    """Restart the `stuck` tasks ([N] bool) from their nearest passing neighbour's
    trajectory (`nearest_donors`) for `iterations` LM iterations at full physics; keep a
    restarted trajectory where its cost is lower. Returns the new state and a report
    {"restarted": [task], "donors": [task], "improved": [task]}. `export_key`: as for
    `problem.compiled_steps`."""
    stuck = np.asarray(stuck, bool)
    donors = nearest_donors(ch, tasks, ~stuck)
    report = {"restarted": [], "donors": [], "improved": []}
    if not stuck.any() or donors[0] < 0:
        return state, report
    x0 = jax.tree.map(lambda a: a[jnp.asarray(donors)], state.x)
    new = problem_lib.optimize_tasks(problem, ch, tasks, weights, iterations, 1.0, 0, mu0, x0=x0,
                                     callback=callback, export_key=export_key)
    better = stuck & (np.asarray(new.cost) < np.asarray(state.cost))
    keep = jnp.asarray(better)

    def pick(a, b):
        return jnp.where(keep.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)

    merged = jax.tree.map(pick, new, state)
    report = {"restarted": np.flatnonzero(stuck).tolist(), "donors": donors[stuck].tolist(),
              "improved": np.flatnonzero(better).tolist()}
    return merged, report


def restart_rounds(problem: solver.BandedLeastSquares, ch: Character, tasks: TaskData, weights: CostWeights,
                   state: solver.SolverState, criteria: dict, rounds: int = 1, iterations: int = 150,
                   mu0: float = 1e-2, callback=None, on_round=None,
                   per_task: list[dict] | None = None,
                   export_key: str | None = None) -> tuple[solver.SolverState, list[dict], list[dict]]:
    """Up to `rounds` rounds of `restart_stuck` on the tasks that fail `criteria`
    (`metrics.passes`), each of `iterations` LM iterations; after `optimize_tasks`.

    A round runs while some tasks fail and some pass (the donors); the rounds stop after
    one that lowered no task's cost. No criteria (empty), no rounds. `callback(k, state,
    physics_scale)` runs after each restart iteration (as in `optimize_tasks`);
    `on_round(round, stuck, report)` before each round (`report` None) and after it (its
    report), round counting from 1. `per_task`: the metrics of `state` if already
    computed (`metrics.batch_metrics`). A non-finite cost raises FloatingPointError
    naming the round. Returns (state, the tasks' metrics of that state, the rounds'
    reports {"restarted", "donors", "improved"}). `export_key`: as for `problem.compiled_steps`."""
    rounds = at_least("rounds", rounds, 0)
    per_task = metrics_lib.batch_metrics(ch, state.x, tasks) if per_task is None else per_task
    reports: list[dict] = []
    for round_ in range(1, (rounds if criteria else 0) + 1):
        stuck = ~np.array([metrics_lib.passes(m, criteria) for m in per_task])
        if not stuck.any() or stuck.all():
            break
        if on_round is not None:
            on_round(round_, stuck, None)
        try:
            state, report = restart_stuck(problem, ch, tasks, weights, state, stuck, iterations, mu0,
                                          callback=callback, export_key=export_key)
        except FloatingPointError as e:
            raise FloatingPointError(f"in restart {round_}: {e}") from None
        reports.append(report)
        if report["improved"]:
            per_task = metrics_lib.batch_metrics(ch, state.x, tasks)
        if on_round is not None:
            on_round(round_, stuck, report)
        if not report["improved"]:
            break
    return state, per_task, reports
