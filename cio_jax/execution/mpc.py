"""Re-planning at every control step: model-predictive control with the trajectory
optimiser (`joint/replanning.py`) as the planner and the T = 1 step (`execute.track_step`)
as the plant — the upper bound of what feedback can do for a segment, and the expert that
labels the states a policy reaches (DAgger: `benchmarks/dagger.py`).

At control step t the executed history (q^{t−1}, f^{t−1}, q^t, r^t) is pinned, the rest of
the segment re-optimised by a few LM iterations warm-started from the previous plan, and
the plan's first action a*^t either executed (MPC) or recorded as the label of the
policy's action. Shapes: S = T + 1 steps; one segment, vmap for a batch.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cio_jax import solver
from cio_jax.execution import execute
from cio_jax.joint import coupling, observation, replanning
from cio_jax.joint import policy as policy_lib
from cio_jax.model import configuration
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory


class MPCRollout(NamedTuple):
    q: jax.Array  # [S, nq] executed poses
    states: jax.Array  # [T, ds] the sensed state s^t at each executed state
    labels: jax.Array  # [T, da] the re-planned first action a*^t there (what re-planning would do)
    cost: jax.Array  # [T] the re-plan's cost, coupling left out (a label from a re-plan that blew up is not data)


def segment_start(params: coupling.CouplingParams) -> execute.ExecState:
    """Where a segment's executions start: the task's own start (pose q_init, incoming
    velocity and forces, memory), the state a test or a user hands the policy. X̄'s first
    pose is not it: the soft initial condition lets the optimiser move it (the biped's by up
    to 7 mm, enough to change a narrow policy's outcome: docs/experiments.md §45)."""
    task, ptask = params.cost.task, params.ptask
    return execute.ExecState(q=task.q_init, v_prev=ptask.v_prev, f_prev=ptask.f_prev, r=ptask.r_init)


def mpc_rollout(pinned: solver.BandedLeastSquares, ch: Character, econfig: execute.ExecConfig, weights,
                x: Trajectory, params: coupling.CouplingParams, iterations: int, kick=None,
                policy=None, alpha=None) -> MPCRollout:
    """Re-planning at every control step (an MPC upper bound of feedback): from the
    executed state of step t (from the task's own start, `segment_start`), the rest of the segment is re-optimised (`iterations` LM
    iterations, warm-started from the previous plan) and its first action executed by the
    T = 1 step. `kick = (step k ≥ 1, Δv [nv])` adds Δv to the incoming velocity at step k.

    `policy = (PolicyConfig, Policy)`: the policy acts instead and the re-plans only label
    the states it reaches (DAgger's data collection: re-planning as the expert on the
    learner's own states). With `alpha` (may be traced) those re-plans carry the coupling
    √α (a − π(s)) to the acting policy at every step (`replanning.coupled_problem`), so a
    label is the best correction near the policy's own actions. One segment; vmap for a batch."""
    S = x.q.shape[0]
    T = S - 1
    goal, heading = params.cost.task.goal, params.cost.task.heading
    start = segment_start(params)
    coupled = policy is not None and alpha is not None
    problem = replanning.coupled_problem(pinned, ch, policy[0]) if coupled else pinned
    kick_step, kick_v = (jnp.asarray(-1), jnp.zeros(ch.nv, x.q.dtype)) if kick is None else kick

    def body(carry, t):
        state, plan, executed = carry
        state = state._replace(v_prev=state.v_prev + jnp.where(t == kick_step, 1.0, 0.0) * kick_v)
        q_prev = configuration.integrate(ch, state.q, -state.v_prev * ch.dt)
        executed = Trajectory(q=executed.q.at[t].set(state.q).at[jnp.maximum(t - 1, 0)].set(
                                  jnp.where(t > 0, q_prev, executed.q[0])),
                              f=executed.f.at[jnp.maximum(t - 1, 0)].set(
                                  jnp.where(t > 0, state.f_prev, executed.f[0])),
                              r=executed.r.at[t].set(state.r))
        pin = replanning.pin_params(params, executed, t)
        if coupled:
            pin = replanning.coupled_params(ch, pin, policy[1], alpha)
        st = replanning.replan(problem, plan, pin, t, iterations)
        label = replanning.action_at(ch, st.x, t, heading)
        s = observation.observe(ch, state.q, state.r, state.v_prev, state.f_prev, goal, heading)
        a_des = label if policy is None else policy_lib.apply(policy[0], policy[1], s)
        nxt, _ = execute.track_step(ch, econfig, weights, state, a_des, goal, heading)
        cost = solver.cost(pinned, st.x, pin.pin) if coupled else st.cost  # the re-plan's own cost
        return (nxt, st.x, executed), (nxt.q, s, label, cost)

    _, (qs, states, labels, cost) = jax.lax.scan(body, (start, x, x), jnp.arange(T))
    return MPCRollout(q=jnp.concatenate([start.q[None], qs]), states=states, labels=labels, cost=cost)
