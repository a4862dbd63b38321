"""Least squares on residuals that are local in time: the problem, its Jacobians, its Hessian.

The problem knows no physics. Its variables are S steps, each a pytree `step` with a
tangent of size n and a retraction `step ⊕ δ`. Its residual is a sum of `WindowTerm`s:
a term of width w is evaluated at a fixed list of start steps s, on the window
X[s : s + w], and returns a vector r_s. The cost is

    C(X) = ½ Σ_terms Σ_s ‖r_s(X[s : s+w])‖²

Each r_s depends on w consecutive steps only, so the Gauss–Newton Hessian JᵀJ is
block-banded with bandwidth b = max(w) − 1 (`linalg/banded.py` factors it in O(S)).

Jacobians are exact (forward-mode autodiff w.r.t. the tangent at δ = 0). `params` is any
pytree the terms read (task data, weights, a policy); the solver passes it through, so
extra terms (policy coupling, proximal) plug in with `with_terms` without changing it.

Shapes: S steps, n tangent size, b bandwidth; Hessian blocks [S, b + 1, n, n].
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.linalg import banded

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

    def with_terms(self, *extra: WindowTerm) -> BandedLeastSquares:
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


def _live_lengths(term: WindowTerm, n: int) -> list[int]:
    """Per window step, the length of the tangent prefix the term's Jacobian can be nonzero
    on (up to the last entry of `tangent_mask`; n without a mask)."""
    if term.tangent_mask is None:
        return [n] * term.width
    mask = np.asarray(term.tangent_mask, bool)
    return [int(np.flatnonzero(row)[-1]) + 1 if row.any() else 0 for row in mask]


def task_working_set(problem: BandedLeastSquares, itemsize: int = 8) -> int:
    """Bytes of one task's window products JᵀJ in `assemble` (Σ over terms of K × a²,
    float64), the largest temporaries of its linearisation: `devices.task_chunk` sizes the
    batch's chunks by it (biped 2.5 MB at T = 40, 9.4 MB with cio-train's policy terms;
    swimmer 0.6 and 1.7 MB)."""
    return sum(len(t.starts) * sum(_live_lengths(t, problem.tangent_size)) ** 2 * itemsize for t in problem.terms)


def window_live_jacobian(problem, term, window, start, params):
    """Residual [m] and its Jacobian [m, a] on the window's live columns: for each window
    step i the first `_live_lengths[i]` tangent entries, concatenated (a = their sum; the
    other columns are zero by the term's `tangent_mask`). Forward mode pushes only the
    mask's active entries."""
    n, w = problem.tangent_size, term.width
    mask = np.ones((w, n), bool) if term.tangent_mask is None else np.asarray(term.tangent_mask, bool)
    active = np.flatnonzero(mask.reshape(-1))
    dtype = jax.tree.leaves(window)[0].dtype
    # Reduced → full tangent and reduced → live columns by static gathers from
    # [reduced, 0] (a scatter costs one scatter per tangent direction under jacfwd).
    spread = np.full(w * n, active.size)
    spread[active] = np.arange(active.size)
    live = np.concatenate([spread[i * n:i * n + k] for i, k in enumerate(_live_lengths(term, n))])

    def residual(reduced):
        delta = jnp.concatenate([reduced, jnp.zeros(1, dtype)])[spread].reshape(w, n)
        moved = jax.vmap(problem.retract)(window, delta)
        return term.fn(moved, start, params)

    def with_value(reduced):  # the residual as jacfwd's aux: its primal pass, not a second one
        r = residual(reduced)
        return r, r

    reduced_jac, r = jax.jacfwd(with_value, has_aux=True)(jnp.zeros(active.size, dtype))
    if np.array_equal(live, np.arange(active.size)):  # prefix masks: already in live order
        return r, reduced_jac
    return r, jnp.concatenate([reduced_jac, jnp.zeros((r.shape[0], 1), dtype)], axis=1)[:, live]


def window_jacobian(problem, term, window, start, params):
    """Residual [m] and its Jacobian [m, width, n] w.r.t. the window's tangent at 0."""
    n = problem.tangent_size
    r, live = window_live_jacobian(problem, term, window, start, params)
    offsets = np.concatenate([[0], np.cumsum(_live_lengths(term, n))])
    blocks = [jnp.pad(live[:, offsets[i]:offsets[i + 1]], ((0, 0), (0, n - offsets[i + 1] + offsets[i])))
              for i in range(term.width)]
    return r, jnp.stack(blocks, axis=1)


def term_jacobian(problem: BandedLeastSquares, term: WindowTerm, x, params):
    """One term's residuals [K, m] and live-column Jacobians [K, m, a]
    (`window_live_jacobian`) on its K windows of x."""
    starts = np.asarray(term.starts, np.int32)
    windows = _windows(x, starts, term.width)
    return jax.vmap(lambda w, s: window_live_jacobian(problem, term, w, s, params))(windows, jnp.asarray(starts))


def _add_rows(target, starts: np.ndarray, offset, update):
    """target[starts + offset] += update: a static slice when the starts are consecutive
    (every term of a trajectory problem), else a scatter."""
    first = int(starts[0])
    if np.array_equal(starts, np.arange(first, first + starts.size)):
        index = (slice(first + offset[0], first + offset[0] + starts.size),) + tuple(offset[1:])
        return target.at[index].add(update)
    return target.at[(starts + offset[0],) + tuple(offset[1:])].add(update)


def assemble(problem: BandedLeastSquares, jacobians) -> Linearization:
    """Cost, gradient Jᵀr and block-banded JᵀJ from every term's (r, J on its live columns)
    (`term_jacobian`).

    A term's window products JᵀJ [K, a, a] come from one batched matrix product over its
    live columns (a = Σ of `_live_lengths`; the rest of J is zero by the mask); its
    blocks (i, j), i ≥ j, are added to the band at rows starts + i, offset i − j."""
    S, n, b = problem.n_steps, problem.tangent_size, problem.bandwidth
    dtype = jacobians[0][1].dtype
    grad = jnp.zeros((S, n), dtype)
    hess = jnp.zeros((S, b + 1, n, n), dtype)
    total = jnp.zeros((), dtype)
    for term, (r, jac) in zip(problem.terms, jacobians):
        starts = np.asarray(term.starts, np.int32)
        total = total + 0.5 * jnp.sum(r**2)
        g = jnp.einsum("kma,km->ka", jac, r)  # [K, a]: Jᵀr on the live columns
        lengths = _live_lengths(term, n)
        offsets = np.concatenate([[0], np.cumsum(lengths)])
        products = jnp.einsum("kma,kmc->kac", jac, jac)  # [K, a, a]
        for i in range(term.width):
            if lengths[i]:
                grad = _add_rows(grad, starts, (i, slice(0, lengths[i])), g[:, offsets[i]:offsets[i] + lengths[i]])
            for j in range(i + 1):
                li, lj = lengths[i], lengths[j]
                if li == 0 or lj == 0:
                    continue
                block = products[:, offsets[i]:offsets[i] + li, offsets[j]:offsets[j] + lj]
                hess = _add_rows(hess, starts, (i, i - j, slice(0, li), slice(0, lj)), block)
    return Linearization(cost=total, gradient=grad, hessian=banded.BandedMatrix(hess))


def linearize(problem: BandedLeastSquares, x, params) -> Linearization:
    """Cost, gradient Jᵀr and Gauss–Newton Hessian JᵀJ (block-banded) at x."""
    return assemble(problem, [term_jacobian(problem, term, x, params) for term in problem.terms])


def retract_all(problem: BandedLeastSquares, x, delta):
    return jax.vmap(problem.retract)(x, delta)


def gradient_derivative(problem: BandedLeastSquares, x, params_of: Callable[[Any], Params], theta,
                        theta_dot) -> jax.Array:
    """∂_θ(Jᵀr) θ̇ [S, n]: how the gradient at x moves when the parameters `params_of(θ)`
    move along θ̇ — exact (forward mode over the reverse-mode gradient), the J̇ᵀr part
    included. At a minimiser x*(θ), implicit differentiation of Jᵀr = 0 gives
    dx*/dθ · θ̇ = −H⁻¹ of it (H the Hessian; `experimental/goal_tangents.py` uses JᵀJ)."""
    dtype = jax.tree.leaves(x)[0].dtype
    zero = jnp.zeros((problem.n_steps, problem.tangent_size), dtype)

    def gradient(th):
        return jax.grad(lambda d: cost(problem, retract_all(problem, x, d), params_of(th)))(zero)

    return jax.jvp(gradient, (theta,), (theta_dot,))[1]


def hessian_factor(problem: BandedLeastSquares, x, params, mu: float = 1e-8,
                   lin: Linearization | None = None) -> banded.BandedCholesky:
    """Cholesky factor of JᵀJ + μ I at x (reused by the feedback gains); `lin`: the
    linearisation at x if already computed."""
    if lin is None:
        lin = linearize(problem, x, params)
    return banded.cholesky(banded.add_diagonal(lin.hessian, mu))
