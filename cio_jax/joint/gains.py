"""Optimal feedback gains a_s = da/ds by implicit differentiation (METHOD.md).

Soft-constraining the sensory state of step t to s̄ with weight λ and taking one Newton
step from the optimum X gives X̃(s̄) = X − (C_XX + λ s_Xᵀ s_X)⁻¹ (C_X + λ s_Xᵀ (s − s̄)), so

    X̃_s̄ = λ (C_XX + λ s_Xᵀ s_X)⁻¹ s_Xᵀ = Z s_Xᵀ (s_X Z s_Xᵀ + I/λ)⁻¹     (Woodbury, Z = C_XX⁻¹)
    a_s  = a_X X̃_s̄                                                      [da, ds]

for each task and time step. s^t and a^t read only the steps (t−1, t, t+1), so only the
3 × 3 block window of Z around t is needed: the band of Z = C_XX⁻¹ from the optimizer's
banded Cholesky factor (`banded.inverse_band`, O(T)), not a dense inverse. C_XX is the
Gauss–Newton Hessian of everything the optimizer minimises (CIO, coupling, proximal).

Shapes: n tangent size, S = T + 1 steps; gains [T, da, ds].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import solver
from cio_jax.joint import coupling, observation
from cio_jax.linalg import banded
from cio_jax.model.character import Character


def local_inverse(z_band: banded.BandedMatrix, steps) -> jax.Array:
    """Z restricted to `steps` [w] (consecutive indices, w ≤ b + 1): [w n, w n]."""
    blocks = z_band.blocks
    w = steps.shape[0]
    rows = []
    for i in range(w):
        row = []
        for j in range(w):
            if i >= j:
                row.append(blocks[steps[i], i - j])
            else:
                row.append(blocks[steps[j], j - i].T)
        rows.append(jnp.concatenate(row, axis=1))
    return jnp.concatenate(rows, axis=0)


def woodbury_gain(z_local, s_x, a_x, lam) -> jax.Array:
    """a_X Z s_Xᵀ (s_X Z s_Xᵀ + I/λ)⁻¹ with Z [m, m], s_X [ds, m], a_X [da, m]."""
    b = z_local @ s_x.T
    p = s_x @ b + jnp.eye(s_x.shape[0], dtype=b.dtype) / lam
    p = 0.5 * (p + p.T)
    return banded.spd_solve(p, (a_x @ b).T).T


def direct_gain(hessian_dense, s_x_full, a_x_full, lam) -> jax.Array:
    """λ a_X (C_XX + λ s_Xᵀ s_X)⁻¹ s_Xᵀ with dense matrices (the test oracle)."""
    h = hessian_dense + lam * s_x_full.T @ s_x_full
    return lam * a_x_full @ jnp.linalg.solve(h, s_x_full.T)


def _state_action_jacobians(problem, ch, window, start, params, first):
    """s, a and their Jacobians [ds | da, w, n] w.r.t. the window's tangent."""
    def fn(w, _s, p):
        s, a = observation.window_state_action(ch, w, coupling.context(p), first)
        return jnp.concatenate([s, a])

    width = 2 if first else 3
    term = solver.WindowTerm("state_action", width, (0,), fn)
    _, jac = solver.window_jacobian(problem, term, window, start, params)
    return jac


def feedback_gains(problem: solver.BandedLeastSquares, ch: Character, x, params,
                   factor: banded.BandedCholesky, lam) -> jax.Array:
    """a_s [T, da, ds] for one task at trajectory x; `factor` is the Cholesky factor of
    the optimizer's Hessian at x (`solver.hessian_factor`).

    All T time steps in one batch: step t uses the window of steps (t−1, t, t+1), and
    t = 0 the window (0, 1, 2), whose third step s⁰ and a⁰ do not read."""
    S, n = problem.n_steps, problem.tangent_size
    T = S - 1
    if T < 2:
        raise ValueError(f"feedback gains need a horizon >= 2, got {T}")
    ds, da = observation.sizes(ch, n - ch.nv - 3 * ch.n_contacts)
    z_band = banded.inverse_band(factor)
    # Jacobians of (s^t, a^t) w.r.t. the window's steps: t = 0 on (0, 1), padded to 3 steps
    w0 = jax.tree.map(lambda a: a[:2], x)
    jac0 = _state_action_jacobians(problem, ch, w0, jnp.asarray(0), params, True)
    jac0 = jnp.concatenate([jac0, jnp.zeros_like(jac0[:, :1])], axis=1)
    rest = np.arange(T - 1)
    idx = rest[:, None] + np.arange(3)[None, :]
    windows = jax.tree.map(lambda a: a[idx], x)
    jac_rest = jax.vmap(lambda w, st: _state_action_jacobians(problem, ch, w, st, params, False))(
        windows, jnp.asarray(rest))
    jacs = jnp.concatenate([jac0[None], jac_rest]).reshape(T, ds + da, 3 * n)
    starts = jnp.asarray(np.concatenate([[0], rest]))

    # one batched solve for all t (see `spd_solve`)
    def one(jac, start):
        return woodbury_gain(local_inverse(z_band, start + jnp.arange(3)), jac[:ds], jac[ds:], lam)

    return jax.vmap(one)(jacs, starts)
