"""Levenberg–Marquardt (damped Gauss–Newton) on a `BandedLeastSquares` problem.

One iteration costs O(S) through the block-banded Cholesky:

    (JᵀJ + μ D) δ = −Jᵀ r,    X ← X ⊕ δ   if the cost decreases (μ ← μ/3), else μ ← 4μ,

with D = diag(JᵀJ) (Marquardt scaling). One task at a time; batch over tasks with
`jax.vmap` of `solve` (or of `iterate`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cio_jax.linalg import banded
from cio_jax.solver.least_squares import (
    BandedLeastSquares,
    Linearization,
    Step,
    cost,
    hessian_factor,
    linearize,
    retract_all,
)


class SolverState(NamedTuple):
    x: Step  # trajectory pytree, leading axis S
    cost: jax.Array
    mu: jax.Array  # Levenberg damping
    gradient_norm: jax.Array
    accepted: jax.Array  # last step accepted?


class Solution(NamedTuple):
    x: Step
    cost: jax.Array
    gradient_norm: jax.Array
    hessian_factor: banded.BandedCholesky  # of JᵀJ + μ_min I at x (for feedback gains)
    cost_history: jax.Array  # [iterations]


def _like(value, ref):
    """`value`, made to depend on `ref`: under vmap it is batched as `ref` is, so a loop
    whose carry holds it is batched in one pass (JAX re-batches a scan's or while's body
    until the carry's batching is a fixpoint: each pass re-traces the whole physics)."""
    return jnp.where(jnp.isnan(ref), value, value)


def init(problem: BandedLeastSquares, x, params, mu: float = 1e-2) -> SolverState:
    c = cost(problem, x, params)
    return SolverState(x=x, cost=c, mu=_like(jnp.asarray(mu, c.dtype), c), gradient_norm=jnp.inf * c,
                       accepted=_like(jnp.asarray(True), c))


def damped(hessian: banded.BandedMatrix, mu) -> banded.BandedMatrix:
    """JᵀJ + μ (diag(JᵀJ) + ε): Marquardt's scale-invariant damping (forces in N and
    angles in rad are damped alike)."""
    blocks = hessian.blocks
    diag = jnp.diagonal(blocks[:, 0], axis1=-2, axis2=-1)  # [S, n]
    scale = diag + 1e-6 * jnp.max(diag) + 1e-12
    eye = jnp.eye(blocks.shape[-1], dtype=blocks.dtype)
    return banded.BandedMatrix(blocks.at[:, 0].add(mu * scale[:, :, None] * eye))


def iterate(problem: BandedLeastSquares, state: SolverState, params, trials: int = 3,
            mu_min: float = 1e-8, mu_max: float = 1e8, lin: Linearization | None = None) -> SolverState:
    """One Levenberg–Marquardt iteration (one task; vmap for a batch).

    One linearisation (or `lin`, already computed at `state.x` with these params), then
    up to `trials` damped solves with μ, 4μ, 16μ, …: the first that lowers the cost is
    taken, μ ← μ/3 after it; if none does, x stays and μ ← 4^trials μ. A trial runs only
    while the previous ones were rejected (a `while_loop`; under vmap, while any task of
    the batch is still rejected)."""
    if lin is None:
        lin = linearize(problem, state.x, params)
    dtype = lin.cost.dtype

    def trial(carry):
        k, x, c, mu_next, done = carry
        mu_k = state.mu * 4.0**k
        factor = banded.cholesky(damped(lin.hessian, mu_k))
        delta = -banded.solve(factor, lin.gradient)
        x_new = retract_all(problem, state.x, delta)
        c_new = cost(problem, x_new, params)
        take = (~done) & jnp.isfinite(c_new) & (c_new < lin.cost)
        x = jax.tree.map(lambda a, b: jnp.where(take, a, b), x_new, x)
        return k + 1, x, jnp.where(take, c_new, c), jnp.where(take, mu_k / 3.0, mu_next), done | take

    # on rejection x stays: report its cost (the smaller of two summation orders, so the
    # history never rises by a rounding unit; `state.cost` may be unset, i.e. inf)
    carry = (_like(jnp.zeros((), dtype), lin.cost), state.x, jnp.minimum(state.cost, lin.cost),
             state.mu * 4.0**trials, _like(jnp.asarray(False), lin.cost))
    _, x, c, mu_next, done = jax.lax.while_loop(lambda cr: (cr[0] < trials) & ~cr[4], trial, carry)
    return SolverState(x=x, cost=c, mu=jnp.clip(mu_next, mu_min, mu_max),
                       gradient_norm=jnp.sqrt(jnp.sum(lin.gradient**2)), accepted=done)


def solve(problem: BandedLeastSquares, x0, params, iterations: int, mu0: float = 1e-2) -> Solution:
    """`iterations` LM iterations from x0 (one task; vmap for a batch)."""
    def body(state, _):
        state = iterate(problem, state, params)
        return state, state.cost

    state, history = jax.lax.scan(body, init(problem, x0, params, mu0), None, length=iterations)
    return Solution(x=state.x, cost=state.cost, gradient_norm=state.gradient_norm,
                    hessian_factor=hessian_factor(problem, state.x, params), cost_history=history)
