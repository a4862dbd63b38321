"""Goal tangents: first-order trajectories to nearby goals (ours, beyond the paper).

A task's trajectory X sits near a minimiser of its problem C(X; g) for its goal g (plain
CIO or the joint method's augmented problem). Implicit differentiation of ∇_X C = 0
moves the minimiser with the goal:

    X_g δ = −H⁻¹ ∂_g(∇_X C) δ,        X(g + δ) ≈ X ⊕ X_g δ                       [S, n]

with H the solver's Gauss–Newton Hessian JᵀJ (the factor the feedback gains reuse) and
∂_g ∇C either exact (`solver.gradient_derivative`, forward over reverse mode along each
δ: `goal_step`) or its Gauss–Newton part Jᵀ ∂r/∂g (`linearize`: the goal's 3 directions
ride in the Jacobian's forward pass, so X_g [S, n, 3] comes for 3 banded solves and any
number of δ cost one matrix product each: `goal_jacobian`). The dropped part is
(∂_g J)ᵀ r: zero for residuals linear in g (the goal and progress terms), not for the
joint method's coupling residual, whose s is seen from the goal. `outer.goal_tangents =
σ_g` draws `goal_tangent_draws` δ ~ N(0, σ_g² I) per task and outer step (horizontal for
walkers) and the regression also learns (s, a) of every X ⊕ X_g δ seen from its goal
g + δ: a cloud of goals around every task's own. The feedback gains
cannot teach this: they answer a perturbation of one step's state, which the optimal
trajectory absorbs locally (README: a 0.1 m offset of the goal moves the gains' actions by
about 0.1 %), while a moved goal changes the whole trajectory.

Shapes: S = T + 1 steps, n tangent size; δ [3] per task (vmap for a batch); X_g [S, n, 3].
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


def goal_parameter(params) -> solver.Parameter:
    """The task's goal as the `solver.Parameter` of `params`."""
    return solver.Parameter(lambda g: with_goal(params, g), goal_of(params))


def linearize(problem: solver.BandedLeastSquares, x, params) -> solver.Linearization:
    """`solver.linearize` at x with `parameter_jacobian` = Jᵀ ∂r/∂g [S, n, 3]."""
    return solver.linearize(problem, x, params, goal_parameter(params))


def goal_jacobian(factor: banded.BandedCholesky, parameter_jacobian) -> jax.Array:
    """Gauss–Newton X_g [S, n, 3] = −(JᵀJ)⁻¹ Jᵀ ∂r/∂g, from `linearize`'s parameter_jacobian
    and the factor of JᵀJ (+ μI) at the same x."""
    return -banded.solve(factor, parameter_jacobian)


def goal_step(problem: solver.BandedLeastSquares, x, params, factor: banded.BandedCholesky,
              delta) -> jax.Array:
    """X_g δ [S, n] at x for the goal offset δ [3] with the exact ∂_g∇C; `factor` =
    Cholesky of JᵀJ (+ μI) at x."""
    rhs = solver.gradient_derivative(problem, x, lambda g: with_goal(params, g), goal_of(params), delta)
    return -banded.solve(factor, rhs)


def moved(problem: solver.BandedLeastSquares, x, params, step, delta):
    """(X ⊕ step, params with the goal at g + δ), step = X_g δ [S, n]."""
    return solver.retract_all(problem, x, step), with_goal(params, goal_of(params) + delta)


def moved_task(problem: solver.BandedLeastSquares, x, params, factor: banded.BandedCholesky, delta):
    """(X ⊕ X_g δ, params with the goal at g + δ): the first-order trajectory of the moved
    task, with the exact ∂_g∇C."""
    return moved(problem, x, params, goal_step(problem, x, params, factor, delta), delta)
