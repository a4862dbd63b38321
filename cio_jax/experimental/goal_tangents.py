"""Goal tangents: first-order trajectories to nearby goals (ours, beyond the paper).

A task's trajectory X sits near a minimiser of its problem C(X; g) for its goal g (plain
CIO or the joint method's augmented problem). Implicit differentiation of ∇_X C = 0
moves the minimiser with the goal:

    X_g δ = −H⁻¹ ∂_g(∇_X C) δ,        X(g + δ) ≈ X ⊕ X_g δ                       [S, n]

with H the solver's Gauss–Newton Hessian JᵀJ (the factor the feedback gains reuse) and
∂_g ∇C exact (`solver.gradient_derivative`, forward over reverse mode along δ:
`goal_step`). `GoalTangents(sigma)` is a sample source of the outer step: every step it
draws one δ ~ N(0, σ_g² I) per task (horizontal for walkers), and the regression also
learns (s, a) of every X ⊕ X_g δ seen from its goal g + δ: a cloud of goals around every
task's own. The feedback gains cannot teach this: they answer a perturbation of one
step's state, which the optimal trajectory absorbs locally, while a moved goal changes
the whole trajectory. Measured: a small gain toward random goals, far from the bar
(docs/experiments.md).

Shapes: S = T + 1 steps, n tangent size; δ [3] per task (vmap for a batch).
"""

from __future__ import annotations

import dataclasses

import jax

from cio_jax import solver
from cio_jax.linalg import banded
from cio_jax.model.character import Character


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
    """X_g δ [S, n] at x for the goal offset δ [3] with the exact ∂_g∇C; `factor` =
    Cholesky of JᵀJ (+ μI) at x."""
    rhs = solver.gradient_derivative(problem, x, lambda g: with_goal(params, g), goal_of(params), delta)
    return -banded.solve(factor, rhs)


def moved(problem: solver.BandedLeastSquares, x, params, step, delta):
    """(X ⊕ step, params with the goal at g + δ), step = X_g δ [S, n]."""
    return solver.retract_all(problem, x, step), with_goal(params, goal_of(params) + delta)


def moved_task(problem: solver.BandedLeastSquares, x, params, factor: banded.BandedCholesky, delta):
    """(X ⊕ X_g δ, params with the goal at g + δ): the first-order trajectory of the moved
    task."""
    return moved(problem, x, params, goal_step(problem, x, params, factor, delta), delta)


@dataclasses.dataclass(frozen=True)
class GoalTangents:
    """The outer step's sample source (`joint.outer.SampleSource`): every task moved to
    one random goal g + δ, δ ~ N(0, σ_g²), to first order. `sigma` in m."""

    sigma: float

    def __post_init__(self):
        if not self.sigma > 0:
            raise ValueError(f"experimental.goal_tangents: must be > 0 (m), got {self.sigma}")

    def __call__(self, setup, x, params, factors, key):
        """Clean samples [N·T] of the moved tasks (same task order as the core's samples).
        x [N]: trajectories, params: per-task `CouplingParams`, factors [N]: of JᵀJ at x."""
        from cio_jax.joint import outer  # the core's vmap axes and sample extraction

        prob = setup.problem
        delta = goal_offsets(setup.ch, key, x.q.shape[0], self.sigma, x.q.dtype)
        moved_all = jax.vmap(lambda xi, p, f, d: moved_task(prob, xi, p, f, d),
                             in_axes=(0, outer.PARAM_AXES, 0, 0), out_axes=(0, outer.PARAM_AXES))
        return outer.samples(setup, *moved_all(x, params, factors, delta))
