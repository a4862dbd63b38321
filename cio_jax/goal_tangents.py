"""Goal tangents: first-order trajectories to nearby goals (ours, beyond the paper).

A task's trajectory X sits near a minimiser of its problem C(X; g) for its goal g (plain
CIO or the joint method's augmented problem). Implicit differentiation of ∇_X C = 0
moves the minimiser with the goal:

    X_g δ = −H⁻¹ ∂_g(∇_X C) δ,        X(g + δ) ≈ X ⊕ X_g δ                       [S, n]

with H the solver's Gauss–Newton Hessian JᵀJ (the factor the feedback gains reuse) and
∂_g ∇C exact (`solver.gradient_derivative`). `outer.goal_tangents = σ_g` draws one δ ~
N(0, σ_g² I) per task and outer step (horizontal for walkers) and the regression also
learns (s, a) of X ⊕ X_g δ seen from the goal g + δ: a cloud of goals around every
task's own for one gradient derivative and one banded solve per task. The feedback gains
cannot teach this: they answer a perturbation of one step's state, which the optimal
trajectory absorbs locally (README: a 0.1 m offset of the goal moves the gains' actions by
about 0.1 %), while a moved goal changes the whole trajectory.

Shapes: S = T + 1 steps, n tangent size; δ [3] per task (vmap for a batch).
"""

from __future__ import annotations

import jax

from cio_jax import banded, solver
from cio_jax.character import Character


def with_goal(params, goal):
    """`params` (`CostParams`, or anything with a `.cost` that is one, such as
    `coupling.CouplingParams`) with the task's goal replaced."""
    if hasattr(params, "task"):
        return params._replace(task=params.task._replace(goal=goal))
    return params._replace(cost=with_goal(params.cost, goal))


def goal_of(params) -> jax.Array:
    return params.task.goal if hasattr(params, "task") else goal_of(params.cost)


def goal_offsets(ch: Character, key, n: int, sigma: float, dtype) -> jax.Array:
    """δ [n, 3] ~ N(0, σ² I), with δ_z = 0 for horizontal goals (walkers)."""
    delta = sigma * jax.random.normal(key, (n, 3), dtype)
    if ch.spec.goal_space == "horizontal":
        delta = delta.at[:, 2].set(0.0)
    return delta


def goal_step(problem: solver.BandedLeastSquares, x, params, factor: banded.BandedCholesky,
              delta) -> jax.Array:
    """X_g δ [S, n] at x for the goal offset δ [3]; `factor` = Cholesky of JᵀJ (+ μI) at x."""
    rhs = solver.gradient_derivative(problem, x, lambda g: with_goal(params, g), goal_of(params), delta)
    return -banded.solve(factor, rhs)


def moved_task(problem: solver.BandedLeastSquares, x, params, factor: banded.BandedCholesky, delta):
    """(X ⊕ X_g δ, params with the goal at g + δ): the first-order trajectory of the moved task."""
    step = goal_step(problem, x, params, factor, delta)
    return solver.retract_all(problem, x, step), with_goal(params, goal_of(params) + delta)
