"""Re-planning: the trajectory optimiser started at a state of step t, the rest of the
segment re-optimised — the oracle of the feedback gains, the expert of
`execution/mpc.py`, and the re-planning gains in closed form (METHOD.md, "what the gains are for").

The re-planning problem of a segment is its CIO problem without the soft initial
conditions, with the step-0 physics of the joint method (`coupling.dynamics_start`) and
a pin on the steps before t:

    pin   √W (q^k ⊖ q̂^k, f^k / m g − f̂^k / m g, r^k − r̂^k)   k ≤ t (forces: k < t)

q^{t−1}, f^{t−1}, q^t, r^t are exactly what the sensory state s^t reads, so pinning them
fixes s^t, and everything the segment can still choose (f^t, steps t+1 … T) is free. W is
large (`PIN_WEIGHT`): the hard constraint, up to O(1/W).

Re-planning gains. Linearised about x (Gauss–Newton Hessian H of the re-planning
problem without the pin), hard pinning of the set P (steps ≤ t as above) gives the free
set F = {f^t, steps > t} the response δX_F = −H_FF⁻¹ H_FP δX_P. With H factored in
*reverse* step order, H' = L' L'ᵀ, and f first within each step, H_FF is a leading block
of H', so L'_FF is the leading block of L' and H_FP = L'_FF L'_PFᵀ:

    δX_F = −L'_FF⁻ᵀ L'_PFᵀ δX_P,

whose last rows (step t+1 and f^t: all that a^t reads) need only the trailing diagonal
window of L'_FF (one small triangular solve) and the band of L' at steps t−1, t: O(T) for
all t from one factorisation. A sensed perturbation δs maps to δX_P by the least-squares
inverse of s's Jacobian on the pinned steps (s has 6 rotation entries for 3 dofs), so

    a_s^t = a_X^t [Π_P + Π_F K_t] (s_P^t)⁺        [da, ds]

t = 0: s⁰ reads the incoming velocity and forces of the segment (parameters, not
variables); their columns of a_s⁰ are 0.

Shapes: S = T + 1 steps, n tangent [dq (nv), df (nf = 3C), dr (nr)], ds / da.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import solver
from cio_jax.cio import problem as problem_lib
from cio_jax.cio.costs import CostParams
from cio_jax.joint import coupling, observation
from cio_jax.joint import gains as gains_lib
from cio_jax.linalg import banded
from cio_jax.model import configuration
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory

PIN_WEIGHT = 1e8  # W: the pin's weight (dimensionless units: rad, m, body weights)


class PinParams(NamedTuple):
    cost: CostParams
    ptask: coupling.PolicyTask
    target: Trajectory  # [S] the pinned values (steps before t; the rest unread)
    pin_q: jax.Array  # [S] weight of the pose and memory pins (W at k ≤ t, else 0)
    pin_f: jax.Array  # [S] weight of the force pins (W at k < t, else 0)


def pin_weights(n_steps: int, t, weight: float = PIN_WEIGHT, dtype=jnp.float64):
    """(pin_q, pin_f) [S] for re-planning from step t."""
    k = jnp.arange(n_steps)
    return (jnp.where(k <= t, weight, 0.0).astype(dtype), jnp.where(k < t, weight, 0.0).astype(dtype))


def _on_cost(fn, window, s, p):
    return fn(window, s, p.cost)


def _pin_residual(ch: Character, window, k, p: PinParams):
    ref = jax.tree.map(lambda a: a[k], p.target)
    mg = ch.total_mass * 9.81
    wq, wf = jnp.sqrt(p.pin_q[k]), jnp.sqrt(p.pin_f[k])
    return jnp.concatenate([wq * configuration.difference(ch, ref.q, window.q[0]),
                            wf * (window.f[0] - ref.f).reshape(-1) / mg,
                            wq * (window.r[0] - ref.r)])


def _free_problem(ch: Character, horizon: int, n_memory: int) -> solver.BandedLeastSquares:
    """CIO without its initial conditions, with the step-0 physics: what can be re-planned."""
    base = problem_lib.make_problem(ch, horizon, n_memory)
    terms = tuple(solver.WindowTerm(t.name, t.width, t.starts, functools.partial(_on_cost, t.fn), t.tangent_mask)
                  for t in base.terms if t.name != "initial")
    start = solver.WindowTerm("dynamics_start", 2, (0,), functools.partial(coupling._start_dynamics_residual, ch))
    return dataclasses.replace(base, terms=terms + (start,))


@functools.lru_cache(maxsize=8)
def make_problem(ch: Character, horizon: int, n_memory: int) -> tuple[solver.BandedLeastSquares,
                                                                      solver.BandedLeastSquares]:
    """(re-planning problem with the pin, the same without it) of segments of `horizon` steps;
    both take `PinParams`."""
    free = _free_problem(ch, horizon, n_memory)
    pin = solver.WindowTerm("pin", 1, tuple(range(horizon + 1)), functools.partial(_pin_residual, ch))
    return free.with_terms(pin), free


class CoupledPinParams(NamedTuple):
    """The re-planning parameters with the coupling to a policy (`coupled_problem`)."""

    pin: PinParams
    coupling: coupling.CouplingParams  # the policy and α; no noise, no gains, no proximal term

    @property
    def target(self) -> Trajectory:  # what `replan` pins to, as for PinParams
        return self.pin.target


def _on_pin(fn, window, s, p: CoupledPinParams):
    return fn(window, s, p.pin)


def _on_coupling(fn, window, s, p: CoupledPinParams):
    return fn(window, s, p.coupling)


def coupled_problem(pinned: solver.BandedLeastSquares, ch: Character,
                    config) -> solver.BandedLeastSquares:
    """`pinned` with the joint method's policy term √α (a^τ − π(s^τ)) at every step, on
    `CoupledPinParams`: a re-plan that stays near what the policy would do, as the paper's
    trajectories do (guided policy search's trust region), so its first action is a
    correction the network can reach. On the pinned steps the term is a constant."""
    T = pinned.n_steps - 1
    wrapped = tuple(solver.WindowTerm(t.name, t.width, t.starts, functools.partial(_on_pin, t.fn), t.tangent_mask)
                    for t in pinned.terms)
    policy_term = lambda first: functools.partial(  # noqa: E731
        _on_coupling, functools.partial(coupling._policy_residual, ch, config, first))
    extra = [solver.WindowTerm("policy_start", 2, (0,), policy_term(True))]
    if T >= 2:
        extra.append(solver.WindowTerm("policy", 3, tuple(range(T - 1)), policy_term(False)))
    return dataclasses.replace(pinned, terms=wrapped + tuple(extra))


def coupled_params(ch: Character, pin: PinParams, policy, alpha) -> CoupledPinParams:
    """`pin` coupled to `policy` with weight α (no sensor noise, no gains, no proximal term)."""
    S, n_memory = pin.target.r.shape
    ds, da = observation.sizes(ch, n_memory)
    dtype = pin.target.q.dtype
    return CoupledPinParams(pin=pin, coupling=coupling.CouplingParams(
        cost=pin.cost, ptask=pin.ptask, policy=policy, noise=jnp.zeros((S - 1, ds), dtype),
        gains=jnp.zeros((S - 1, da, ds), dtype), reference=pin.target, alpha=jnp.asarray(alpha, dtype),
        eta=jnp.zeros((), dtype)))


def pin_params(p: coupling.CouplingParams, target: Trajectory, t, weight: float = PIN_WEIGHT) -> PinParams:
    """The re-planning parameters of a segment (its task and incoming state from `p`)
    pinned to `target` up to step t."""
    S = target.q.shape[0]
    wq, wf = pin_weights(S, t, weight, target.q.dtype)
    return PinParams(cost=p.cost, ptask=p.ptask, target=target, pin_q=wq, pin_f=wf)


def pinned_start(x: Trajectory, target: Trajectory, t) -> Trajectory:
    """x with its pinned entries (steps ≤ t; forces < t) set to the target's."""
    k = jnp.arange(x.q.shape[0])
    before = lambda a, b, m: jnp.where(m.reshape((-1,) + (1,) * (a.ndim - 1)), b, a)  # noqa: E731
    return Trajectory(q=before(x.q, target.q, k <= t), f=before(x.f, target.f, k < t), r=before(x.r, target.r, k <= t))


def replan(pinned: solver.BandedLeastSquares, x, params: PinParams, t, iterations, mu0: float = 1e-2):
    """`iterations` LM iterations of one segment's re-planning problem from x (its pinned
    entries first set to the target). Returns the SolverState. `t` and `iterations` may be
    traced: one compiled re-plan serves every step and every iteration count. `params` may
    be `CoupledPinParams` (with `coupled_problem`)."""
    x = pinned_start(x, params.target, t)
    st = solver.init(pinned, x, params, mu0)
    return jax.lax.fori_loop(0, iterations, lambda _, s: solver.iterate(pinned, s, params), st)


def action_at(ch: Character, x: Trajectory, t, heading) -> jax.Array:
    """a^t [da] of trajectory x (the policy's action at step t, in the goal frame)."""
    q_t, q_n = x.q[t], x.q[t + 1]
    v = configuration.difference(ch, q_t, q_n) / ch.dt
    return observation.act(ch, v, x.r[t], x.r[t + 1], x.f[t], heading)


# --------------------------------------------------------------------------- gains


def _reverse(blocks: jax.Array, perm: np.ndarray) -> banded.BandedMatrix:
    """The band of H' = P_rev H P_revᵀ (steps in reverse order, `perm` within each step)."""
    S, bp1 = blocks.shape[:2]
    out = []
    for d in range(bp1):
        # H'[k, k−d] = H[S−1−k, S−1−k+d] = H[S−1−k+d, S−1−k]ᵀ = blocks[S−1−k+d, d]ᵀ
        src = np.clip(S - 1 - np.arange(S) + d, 0, S - 1)
        b = jnp.swapaxes(blocks[src, d], -1, -2)[:, perm][:, :, perm]
        out.append(jnp.where((np.arange(S) >= d)[:, None, None], b, 0.0))
    return banded.BandedMatrix(jnp.stack(out, axis=1))


def replanning_gains(free: solver.BandedLeastSquares, ch: Character, x: Trajectory, params: PinParams,
                     hessian: banded.BandedMatrix | None = None, mu: float = 1e-8) -> jax.Array:
    """a_s [T, da, ds]: the first-order response of re-planning's first action to the
    sensed state, at every step (one task; module docstring). `hessian`: JᵀJ of `free` at
    x (linearised here when None)."""
    S, n = free.n_steps, free.tangent_size
    T = S - 1
    nv, nf = ch.nv, 3 * ch.n_contacts
    if hessian is None:
        hessian = solver.linearize(free, x, params).hessian
    ds, da = observation.sizes(ch, n - nv - nf)
    perm = np.concatenate([np.arange(nv, nv + nf), np.arange(nv), np.arange(nv + nf, n)])  # [f, q, r]
    inv_perm = np.argsort(perm)
    lr = banded.cholesky(banded.add_diagonal(_reverse(hessian.blocks, perm), mu)).blocks  # L'[k, k−d]
    zero = jnp.zeros((n, n), lr.dtype)

    def block(k, d):  # L'[k, k − d], zero outside the matrix
        ok = (k >= 0) & (k < S) & (k - d >= 0)
        return jnp.where(ok, lr[jnp.clip(k, 0, S - 1), d], zero)

    # Jacobians of (s^t, a^t) on the window (t−1, t, t+1); t = 0 shifted to (·, 0, 1)
    jac0 = _window_jacobian(free, ch, jax.tree.map(lambda a: a[:2], x), 0, params, True)
    jac0 = jnp.concatenate([jnp.zeros_like(jac0[:, :1]), jac0], axis=1)
    rest = np.arange(T - 1)
    windows = jax.tree.map(lambda a: a[rest[:, None] + np.arange(3)[None, :]], x)
    jac_rest = jax.vmap(lambda w, st: _window_jacobian(free, ch, w, st, params, False))(windows, jnp.asarray(rest))
    jacs = jnp.concatenate([jac0[None], jac_rest])  # [T, ds + da, 3, n]

    def one(t, jac):
        k = S - 1 - t  # step t's reversed index; t + 1 is k − 1, t − 1 is k + 1
        # trailing window of L'_FF over [step t+1 (perm order), f^t]
        l11, l21, l22 = block(k - 1, 0), block(k, 1)[:nf], block(k, 0)[:nf, :nf]
        w_tail = jnp.block([[l11, jnp.zeros((n, nf), lr.dtype)], [l21, l22]])
        # L'_PF restricted to those columns: rows step t (q, r part) and step t − 1
        c_t = jnp.concatenate([block(k, 1)[nf:], block(k, 0)[nf:, :nf]], axis=1)  # [n − nf, n + nf]
        c_prev = jnp.concatenate([block(k + 1, 2), block(k + 1, 1)[:, :nf]], axis=1)  # [n, n + nf]
        s_p = jac[:ds, :2].reshape(ds, 2 * n)  # s^t on (x^{t−1}, x^t), unpermuted
        m = jnp.linalg.pinv(s_p)  # [2n, ds]: δs → (δx^{t−1}, δx^t)
        d_prev, d_t = m[:n][perm], m[n:][perm]  # permuted [f, q, r]
        rhs = c_t.T @ d_t[nf:] + c_prev.T @ d_prev  # [n + nf, ds]
        d_free = -banded.triangular_solve(w_tail, rhs, transpose=True)  # [step t+1 (perm), f^t]
        dx_next = d_free[:n][inv_perm]
        dx_t = jnp.concatenate([d_t[nf:][:nv], d_free[n:], d_t[nf:][nv:]])  # [q, f, r] of step t
        a_x = jac[ds:, 1:]  # a^t on (x^t, x^{t+1})
        return a_x[:, 0] @ dx_t + a_x[:, 1] @ dx_next

    return jax.vmap(one)(jnp.arange(T), jacs)


_window_jacobian = gains_lib._state_action_jacobians  # (s, a) Jacobians on a window [ds + da, w, n]
