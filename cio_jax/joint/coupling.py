"""The trajectory problem of the joint method: CIO + policy coupling + proximal term.

For one task with trajectory X (S = T + 1 steps), current policy θ̄, frozen sensor noise
ε^t [ds] and feedback gains a_s^t [da, ds] (t = 0 … T−1), the extra residuals are

    policy    √α ((a^t + a_s^t ε^t) − π_θ̄(s^t + ε^t))     t = 0 … T−1
    proximal  √η (x_k ⊖ x̄_k)                              k = 0 … T
    memory    √w_initial (r^0 − r_init)                   (the segment's initial memory)
    dynamics_start  the dynamics residual of step 0, entering with the segment's incoming
              velocity (ours; plain CIO starts its physics at step 1)

with s^t, a^t from `observation.window_state_action`: s^t reads steps t−1 and t (t = 0
takes the previous velocity and forces from the segment's initial state), a^t steps t and
t + 1, so every term has width ≤ 3 and the Hessian keeps bandwidth 2. They are plugged
into the CIO problem through `BandedLeastSquares.with_terms`: the same solver, the same
banded factorisation. With α = 0 and η = 0 the problem is plain CIO.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import solver
from cio_jax.cio import costs
from cio_jax.cio.costs import CostParams
from cio_jax.joint import observation
from cio_jax.joint import policy as policy_lib
from cio_jax.model import configuration
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory


class PolicyTask(NamedTuple):
    """What the policy needs of a segment's initial state beyond `TaskData`."""

    v_prev: jax.Array  # [nv] velocity into the initial pose (q^0 ⊖ q^{−1}) / Δt
    f_prev: jax.Array  # [C, 3] contact forces of the step before
    r_init: jax.Array  # [nr] initial memory


class CouplingParams(NamedTuple):
    cost: CostParams
    ptask: PolicyTask
    policy: policy_lib.Policy
    noise: jax.Array  # [T, ds] sensor noise ε
    gains: jax.Array  # [T, da, ds] feedback gains a_s
    reference: Trajectory  # X̄ of the proximal term
    alpha: jax.Array  # [] coupling weight α
    eta: jax.Array  # [] proximal weight η


class _Context(NamedTuple):
    goal: jax.Array
    heading: jax.Array
    v_prev: jax.Array
    f_prev: jax.Array


def context(p: CouplingParams) -> _Context:
    return _Context(p.cost.task.goal, p.cost.task.heading, p.ptask.v_prev, p.ptask.f_prev)


def _on_cost(fn, window, s, p: CouplingParams):
    return fn(window, s, p.cost)


def _policy_residual(ch, config, first, window, start, p: CouplingParams):
    t = start if first else start + 1
    s, a = observation.window_state_action(ch, window, context(p), first)
    eps = p.noise[t]
    target = a + p.gains[t] @ eps
    return jnp.sqrt(p.alpha) * (target - policy_lib.apply_in_optimizer(config, p.policy, s + eps))


def _proximal_residual(ch, window, k, p: CouplingParams):
    ref = jax.tree.map(lambda a: a[k], p.reference)
    return jnp.sqrt(p.eta) * jnp.concatenate([
        configuration.difference(ch, ref.q, window.q[0]),
        (window.f[0] - ref.f).reshape(-1),
        window.r[0] - ref.r,
    ])


def _start_dynamics_residual(ch, window, start, p: CouplingParams):
    """Physics of step 0 (ours): window (q^{−1}, q^0, q^1) with q^{−1} = q^0 ⊖ v_prev Δt,
    the segment's incoming velocity. Plain CIO has no dynamics at step 0 (its soft
    initial velocity lets a trajectory start with a jump); the execution has them at every
    step, so without this the policy learns a first step it cannot execute."""
    q_prev = configuration.integrate(ch, window.q[0], -p.ptask.v_prev * ch.dt)
    w3 = Trajectory(q=jnp.stack([q_prev, window.q[0], window.q[1]]),
                    f=jnp.stack([window.f[0], window.f[0], window.f[1]]),
                    r=jnp.stack([window.r[0], window.r[0], window.r[1]]))
    return costs.dynamics_residual(ch, w3, jnp.asarray(0), p.cost)


def _memory_residual(window, start, p: CouplingParams):
    return jnp.sqrt(p.cost.weights.initial) * (window.r[0] - p.ptask.r_init)


def augmented_problem(base: solver.BandedLeastSquares, ch: Character,
                      config: policy_lib.PolicyConfig) -> solver.BandedLeastSquares:
    """`base` (a `problem.make_problem`, terms on `CostParams`) with the joint method's
    terms; the result's terms all take `CouplingParams`."""
    S = base.n_steps
    T = S - 1
    wrapped = tuple(
        solver.WindowTerm(t.name, t.width, t.starts, functools.partial(_on_cost, t.fn), t.tangent_mask)
        for t in base.terms)
    extra = [
        solver.WindowTerm("policy_start", 2, (0,), functools.partial(_policy_residual, ch, config, True)),
        solver.WindowTerm("dynamics_start", 2, (0,), functools.partial(_start_dynamics_residual, ch)),
        solver.WindowTerm("proximal", 1, tuple(range(S)), functools.partial(_proximal_residual, ch)),
    ]
    if T >= 2:
        extra.append(solver.WindowTerm("policy", 3, tuple(range(T - 1)),
                                       functools.partial(_policy_residual, ch, config, False)))
    n_memory = base.tangent_size - (ch.nv + 3 * ch.n_contacts)
    if n_memory:
        mask = np.zeros((1, base.tangent_size), bool)
        mask[0, -n_memory:] = True
        extra.append(solver.WindowTerm("initial_memory", 1, (0,), _memory_residual, mask))
    return dataclasses.replace(base, terms=wrapped + tuple(extra))


def state_action(ch: Character, x: Trajectory, p: CouplingParams):
    """(s [T, ds], a [T, da]) of a whole trajectory (for regression and metrics)."""
    T = x.q.shape[0] - 1
    ctx = context(p)
    first = observation.window_state_action(ch, jax.tree.map(lambda a: a[:2], x), ctx, True)
    if T < 2:
        return first[0][None], first[1][None]
    idx = np.arange(T - 1)[:, None] + np.arange(3)[None, :]
    windows = jax.tree.map(lambda a: a[idx], x)
    rest = jax.vmap(lambda w: observation.window_state_action(ch, w, ctx, False))(windows)
    return (jnp.concatenate([first[0][None], rest[0]]), jnp.concatenate([first[1][None], rest[1]]))
