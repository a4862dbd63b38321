"""Batched Levenberg–Marquardt (damped Gauss–Newton) on residuals that are local in time.

The problem knows no physics. Its variables are S steps, each a pytree `step` with a
tangent of size n and a retraction `step ⊕ δ`. Its residual is a sum of `WindowTerm`s:
a term of width w is evaluated at a fixed list of start steps s, on the window
X[s : s + w], and returns a vector r_s. The cost is

    C(X) = ½ Σ_terms Σ_s ‖r_s(X[s : s+w])‖²

Each r_s depends on w consecutive steps only, so the Gauss–Newton Hessian JᵀJ is
block-banded with bandwidth b = max(w) − 1, and one iteration costs O(S) through the
block-banded Cholesky in `banded.py`:

    (JᵀJ + μ D) δ = −Jᵀ r,    X ← X ⊕ δ   if the cost decreases (μ ← μ/3), else μ ← 4μ,

with D = diag(JᵀJ) (Marquardt scaling).

Jacobians are exact (forward-mode autodiff w.r.t. the tangent at δ = 0). `params` is any
pytree the terms read (task data, weights, a policy); the solver passes it through, so
extra terms (policy coupling, proximal) plug in without changing the solver. Batch over
tasks with `jax.vmap` of `solve` (or of `iterate`).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import banded

Params = Any
Step = Any


@dataclasses.dataclass(frozen=True, eq=False)
class WindowTerm:
    """r(window, s, params) [m] on windows X[s : s + width] for s in `starts` (s is passed
    as an integer array, so terms may depend on time).

    `tangent_mask` [width, n] (bool, optional) marks the tangent entries the residual can
    depend on; the Jacobian is only propagated along those (a static sparsity pattern).
    """

    name: str
    width: int
    starts: tuple[int, ...]
    fn: Callable[[Step, jax.Array, Params], jax.Array]
    tangent_mask: np.ndarray | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class BandedLeastSquares:
    n_steps: int
    tangent_size: int
    retract: Callable[[Step, jax.Array], Step]
    terms: tuple[WindowTerm, ...]

    @property
    def bandwidth(self) -> int:
        return max(t.width for t in self.terms) - 1

    def with_terms(self, *extra: WindowTerm) -> "BandedLeastSquares":
        """The same problem with extra residual terms (e.g. policy coupling, proximal)."""
        return dataclasses.replace(self, terms=self.terms + tuple(extra))

    def __post_init__(self):
        for t in self.terms:
            if not 1 <= t.width <= self.n_steps:
                raise ValueError(f"term {t.name!r}: width must be in 1..{self.n_steps}, got {t.width}")
            if any(s < 0 or s + t.width > self.n_steps for s in t.starts):
                raise ValueError(f"term {t.name!r}: windows must lie in steps 0..{self.n_steps - 1}")


class Linearization(NamedTuple):
    cost: jax.Array  # scalar
    gradient: jax.Array  # [S, n]  Jᵀ r
    hessian: banded.BandedMatrix  # JᵀJ, blocks [S, b+1, n, n]
    parameter_jacobian: jax.Array | None = None  # [S, n, p]  Jᵀ ∂r/∂θ (with a `Parameter`)


class Parameter(NamedTuple):
    """A parameter θ [p] the residuals depend on through `params_of(θ)` (e.g. a task's
    goal): `linearize` then also returns Jᵀ ∂r/∂θ, the Gauss–Newton part of ∂_θ(Jᵀr)."""

    params_of: Callable[[jax.Array], Params]
    theta: jax.Array  # [p]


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


def _windows(x, starts: np.ndarray, width: int):
    idx = starts[:, None] + np.arange(width)[None, :]
    return jax.tree.map(lambda a: a[idx], x)


def _term_residuals(problem, term, x, params):
    starts = np.asarray(term.starts, np.int32)
    windows = _windows(x, starts, term.width)
    return jax.vmap(lambda w, s: term.fn(w, s, params))(windows, jnp.asarray(starts))


def cost(problem: BandedLeastSquares, x, params) -> jax.Array:
    total = 0.0
    for term in problem.terms:
        total = total + 0.5 * jnp.sum(_term_residuals(problem, term, x, params) ** 2)
    return total


def term_costs(problem: BandedLeastSquares, x, params) -> dict[str, jax.Array]:
    """½‖r‖² of each term, by name (for diagnostics and metrics)."""
    return {t.name: 0.5 * jnp.sum(_term_residuals(problem, t, x, params) ** 2) for t in problem.terms}


def window_jacobian(problem, term, window, start, params, parameter: Parameter | None = None):
    """Residual [m] and its Jacobian [m, width, n] w.r.t. the window's tangent at 0; with
    a `parameter` also ∂r/∂θ [m, p] (its p directions ride in the same forward pass)."""
    n, w = problem.tangent_size, term.width
    mask = np.ones((w, n), bool) if term.tangent_mask is None else np.asarray(term.tangent_mask, bool)
    active = np.flatnonzero(mask.reshape(-1))
    dtype = jax.tree.leaves(window)[0].dtype

    def residual(reduced, theta=None):
        delta = jnp.zeros(w * n, dtype).at[active].set(reduced).reshape(w, n)
        moved = jax.vmap(problem.retract)(window, delta)
        return term.fn(moved, start, params if theta is None else parameter.params_of(theta))

    zero = jnp.zeros(active.size, dtype)
    r = residual(zero)
    if parameter is None:
        jac_reduced, jac_theta = jax.jacfwd(residual)(zero), None
    else:
        jac_reduced, jac_theta = jax.jacfwd(residual, argnums=(0, 1))(zero, parameter.theta)
    jac = jnp.zeros((r.shape[0], w * n), dtype).at[:, active].set(jac_reduced)
    return r, jac.reshape(r.shape[0], w, n), jac_theta


def linearize(problem: BandedLeastSquares, x, params, parameter: Parameter | None = None) -> Linearization:
    """Cost, gradient Jᵀr and Gauss–Newton Hessian JᵀJ (block-banded) at x; with a
    `parameter` (whose `params_of(theta)` must equal `params`) also Jᵀ ∂r/∂θ [S, n, p]."""
    S, n, b = problem.n_steps, problem.tangent_size, problem.bandwidth
    dtype = jax.tree.leaves(x)[0].dtype
    grad = jnp.zeros((S, n), dtype)
    hess = jnp.zeros((S, b + 1, n, n), dtype)
    mixed = None if parameter is None else jnp.zeros((S, n, parameter.theta.shape[0]), dtype)
    total = jnp.zeros((), dtype)
    for term in problem.terms:
        starts = np.asarray(term.starts, np.int32)
        windows = _windows(x, starts, term.width)
        r, jac, jac_theta = jax.vmap(lambda w, s: window_jacobian(problem, term, w, s, params, parameter))(
            windows, jnp.asarray(starts))
        total = total + 0.5 * jnp.sum(r**2)
        g = jnp.einsum("kmin,km->kin", jac, r)  # [K, w, n]
        m = None if parameter is None else jnp.einsum("kmin,kmp->kinp", jac, jac_theta)  # [K, w, n, p]
        for i in range(term.width):
            grad = grad.at[starts + i].add(g[:, i])
            if m is not None:
                mixed = mixed.at[starts + i].add(m[:, i])
            for j in range(i + 1):
                block = jnp.einsum("kmp,kmq->kpq", jac[:, :, i], jac[:, :, j])
                hess = hess.at[starts + i, i - j].add(block)
    return Linearization(cost=total, gradient=grad, hessian=banded.BandedMatrix(hess), parameter_jacobian=mixed)


def retract_all(problem: BandedLeastSquares, x, delta):
    return jax.vmap(problem.retract)(x, delta)


def gradient_derivative(problem: BandedLeastSquares, x, params_of: Callable[[Any], Params], theta,
                        theta_dot) -> jax.Array:
    """∂_θ(Jᵀr) θ̇ [S, n]: how the gradient at x moves when the parameters `params_of(θ)`
    move along θ̇ — exact (forward mode over the reverse-mode gradient), the J̇ᵀr part
    included. At a minimiser x*(θ), implicit differentiation of Jᵀr = 0 gives
    dx*/dθ · θ̇ = −H⁻¹ of it (H the Hessian; `goal_tangents.py` uses JᵀJ). Its
    Gauss–Newton part Jᵀ ∂r/∂θ comes almost free with `linearize(..., parameter)`."""
    dtype = jax.tree.leaves(x)[0].dtype
    zero = jnp.zeros((problem.n_steps, problem.tangent_size), dtype)

    def gradient(th):
        return jax.grad(lambda d: cost(problem, retract_all(problem, x, d), params_of(th)))(zero)

    return jax.jvp(gradient, (theta,), (theta_dot,))[1]


def init(problem: BandedLeastSquares, x, params, mu: float = 1e-2) -> SolverState:
    c = cost(problem, x, params)
    return SolverState(x=x, cost=c, mu=jnp.asarray(mu, c.dtype), gradient_norm=jnp.inf * c,
                       accepted=jnp.asarray(True))


def _damped(hessian: banded.BandedMatrix, mu) -> banded.BandedMatrix:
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
    `trials` damped solves with μ, 4μ, 16μ, …: the first that lowers the cost is taken
    (solves and cost evaluations are cheap next to the Jacobian), μ ← μ/3 after it; if
    none does, x stays and μ ← 4^trials μ."""
    if lin is None:
        lin = linearize(problem, state.x, params)

    def trial(carry, k):
        x, c, mu_next, done = carry
        mu_k = state.mu * 4.0**k
        factor = banded.cholesky(_damped(lin.hessian, mu_k))
        delta = -banded.solve(factor, lin.gradient)
        x_new = retract_all(problem, state.x, delta)
        c_new = cost(problem, x_new, params)
        take = (~done) & jnp.isfinite(c_new) & (c_new < lin.cost)
        x = jax.tree.map(lambda a, b: jnp.where(take, a, b), x_new, x)
        return (x, jnp.where(take, c_new, c), jnp.where(take, mu_k / 3.0, mu_next), done | take), None

    # a scan, not a Python loop: one copy of the cost graph to compile
    # on rejection x stays: report its cost (the smaller of two summation orders, so the
    # history never rises by a rounding unit; `state.cost` may be unset, i.e. inf)
    carry = (state.x, jnp.minimum(state.cost, lin.cost), state.mu * 4.0**trials, jnp.asarray(False))
    (x, c, mu_next, done), _ = jax.lax.scan(trial, carry, jnp.arange(trials, dtype=lin.cost.dtype))
    return SolverState(x=x, cost=c, mu=jnp.clip(mu_next, mu_min, mu_max),
                       gradient_norm=jnp.sqrt(jnp.sum(lin.gradient**2)), accepted=done)


def hessian_factor(problem: BandedLeastSquares, x, params, mu: float = 1e-8,
                   lin: Linearization | None = None, reverse: bool = False) -> banded.BandedCholesky:
    """Cholesky factor of JᵀJ + μ I at x (reused by the feedback gains); `lin`: the
    linearisation at x if already computed; `reverse`: of the matrix with its steps in
    reverse order (`banded.reverse`: factors every trailing submatrix, for causal gains)."""
    if lin is None:
        lin = linearize(problem, x, params)
    hessian = banded.add_diagonal(lin.hessian, mu)
    return banded.cholesky(banded.reverse(hessian) if reverse else hessian)


def solve(problem: BandedLeastSquares, x0, params, iterations: int, mu0: float = 1e-2) -> Solution:
    """`iterations` LM iterations from x0 (one task; vmap for a batch)."""
    def body(state, _):
        state = iterate(problem, state, params)
        return state, state.cost

    state, history = jax.lax.scan(body, init(problem, x0, params, mu0), None, length=iterations)
    return Solution(x=state.x, cost=state.cost, gradient_norm=state.gradient_norm,
                    hessian_factor=hessian_factor(problem, state.x, params), cost_history=history)
