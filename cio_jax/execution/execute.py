"""Policy execution: the paper's T = 1 optimisation, one jitted control step.

State of the character at step t: pose q^t, the velocity v^{t−1} and forces f^{t−1} that
led there, memory r^t (`ExecState`). One control step queries the noiseless policy at
s^t for a_des = [v_des, ṙ_des, f_des] and solves for z = (v^t, f^t, r^{t+1}):

    min_z  w ‖a(z) − a_des‖²  +  ‖physics residual of step t‖²  +  w_pen ‖min(d(q^{t+1}), 0)‖²

where the physics residual is the trajectory optimiser's (`costs.dynamics_residual` on the
window (q^{t−1}, q^t, q^{t+1} = q^t ⊕ v^t Δt)) with its effort and gait terms off
(`physics_weights`): root force, passive dofs, friction cone, complementarity, no slip.
A few damped Gauss–Newton iterations on the dense
[n × n] system (n = nv + 3C + nr), starting from z = a_des. Like an implicit integrator,
the step is stable at Δt = 50 ms; the root force left is reported.

`rollout` is a `lax.scan` of control steps; the goal may change at any step.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from cio_jax.checks import at_least, in_choices, non_negative, positive
from cio_jax.cio import costs
from cio_jax.cio.costs import CostParams, CostWeights, TaskData
from cio_jax.joint import observation
from cio_jax.joint import policy as policy_lib
from cio_jax.linalg import banded
from cio_jax.model import configuration, physics
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory

MODES = ("soft", "mujoco", "mjx")


@dataclasses.dataclass(frozen=True)
class ExecConfig:
    iterations: int = 4  # Gauss–Newton iterations per control step
    track_weight: float = 10.0  # w: weight of following the policy (action units)
    damping: float = 1e-6  # Levenberg damping (relative to diag(JᵀJ))
    mode: str = "soft"  # "soft": this T = 1 solve; "mujoco": torques through mj_step (`hard_physics.py`);
    # "mjx": the same through MJX's step, all rollouts in one jitted call (`mjx_physics.py`)
    substeps: int = 40  # modes "mujoco", "mjx": MuJoCo steps per control step (1.25 ms: stable for a falling biped)

    def validate(self) -> ExecConfig:
        in_choices("execution.mode", self.mode, MODES)
        at_least("execution.substeps", self.substeps, 1)
        at_least("execution.iterations", self.iterations, 1)
        positive("execution.track_weight", self.track_weight)
        non_negative("execution.damping", self.damping)
        return self


class ExecState(NamedTuple):
    q: jax.Array  # [nq]
    v_prev: jax.Array  # [nv]
    f_prev: jax.Array  # [C, 3]
    r: jax.Array  # [nr]


class StepInfo(NamedTuple):
    root_force_ratio: jax.Array  # [] ‖root force‖ / m g of the executed step
    root_height: jax.Array  # [] root height after the step
    residual: jax.Array  # [] final ½‖residual‖²
    tracking: jax.Array  # [] ‖a − a_des‖


def start_state(ch: Character, q, n_memory: int) -> ExecState:
    """At rest at pose q, no forces, zero memory."""
    q = jnp.asarray(q)
    return ExecState(q=q, v_prev=jnp.zeros(ch.nv, q.dtype), f_prev=jnp.zeros((ch.n_contacts, 3), q.dtype),
                     r=jnp.zeros(n_memory, q.dtype))


def _split(ch: Character, z, n_memory):
    nv, nf = ch.nv, 3 * ch.n_contacts
    return z[:nv], z[nv:nv + nf].reshape(ch.n_contacts, 3), z[nv + nf:nv + nf + n_memory]


def _window(ch: Character, state: ExecState, v, f, r_next) -> Trajectory:
    q_prev = configuration.integrate(ch, state.q, -state.v_prev * ch.dt)
    q_next = configuration.integrate(ch, state.q, v * ch.dt)
    return Trajectory(q=jnp.stack([q_prev, state.q, q_next]), f=jnp.stack([state.f_prev, f, f]),
                      r=jnp.stack([state.r, state.r, r_next]))


EFFORT_TERMS = costs.EFFORT_TERMS  # the kinds of the terms are said on CostWeights' fields


def physics_weights(weights: CostWeights) -> CostWeights:
    """The weights of the execution's "soft physics": the physics terms of the optimiser's
    dynamics residual (`costs.PHYSICS_TERMS`), every other weight 0. That drops its effort
    and gait-shaping terms (`costs.EFFORT_TERMS`: torque, acceleration, and ours: scuff,
    flight, clearance): costs of a whole trajectory, which left in a T = 1 step pull every
    step away from the policy's action (less torque, less acceleration), so that the
    character lags its own optimised trajectories. A new weight is kept only if its field
    says it is a physics term."""
    return dataclasses.replace(weights, **{f.name: 0.0 for f in dataclasses.fields(weights)
                                           if f.name not in costs.PHYSICS_TERMS})


def control_step(ch: Character, pconfig: policy_lib.PolicyConfig, econfig: ExecConfig,
                 weights: CostWeights, pol: policy_lib.Policy, state: ExecState, goal, heading):
    """(next ExecState, StepInfo) — one step of the policy in closed loop."""
    s = observation.observe(ch, state.q, state.r, state.v_prev, state.f_prev, goal, heading)
    a_des = policy_lib.apply(pconfig, pol, s)
    return track_step(ch, econfig, weights, state, a_des, goal, heading)


def track_step(ch: Character, econfig: ExecConfig, weights: CostWeights, state: ExecState, a_des, goal,
               heading):
    """(next ExecState, StepInfo): the T = 1 solve for a desired action a_des [da] (goal
    frame), whoever proposes it: the policy (`control_step`), or an optimised trajectory's
    own actions (`replay`, the execution's fidelity check)."""
    n_memory = state.r.shape[0]
    des = observation.decode_action(ch, a_des, heading, n_memory)
    dummy = TaskData(q_init=state.q, v_init=state.v_prev, goal=goal, heading=heading)
    params = CostParams(dummy, physics_weights(weights), jnp.ones((), state.q.dtype))
    sqrt_w = jnp.sqrt(econfig.track_weight)

    def residual(z):
        v, f, r_next = _split(ch, z, n_memory)
        window = _window(ch, state, v, f, r_next)
        a = observation.act(ch, v, state.r, r_next, f, heading)
        dyn = costs.dynamics_residual(ch, window, jnp.asarray(1), params)
        parts = [sqrt_w * (a - a_des), dyn]
        if ch.n_contacts:
            height = physics.contact_points(ch, physics.forward_kinematics(ch, window.q[2]))[:, 2]
            parts.append(jnp.sqrt(weights.penetration) * jnp.minimum(height, 0.0))
        return jnp.concatenate(parts)

    z0 = jnp.concatenate([des.v, des.f.reshape(-1), state.r + des.r_rate * ch.dt])

    def gn(z, _):
        jac, r = jax.jacfwd(lambda y: (residual(y),) * 2, has_aux=True)(z)  # r from the primal pass
        h = jac.T @ jac
        h = h + econfig.damping * jnp.diag(jnp.diag(h) + 1e-9)
        z_new = z - banded.spd_solve(h, (jac.T @ r)[:, None])[:, 0]
        better = jnp.sum(residual(z_new) ** 2) < jnp.sum(r**2)
        return jnp.where(better, z_new, z), None

    z, _ = jax.lax.scan(gn, z0, None, length=econfig.iterations)
    v, f, r_next = _split(ch, z, n_memory)
    window = _window(ch, state, v, f, r_next)
    q_next = window.q[2]
    acc = (v - state.v_prev) / ch.dt
    tau, _, _ = physics.step_features(ch, state.q, state.v_prev, acc, f, v)
    root_force = tau[ch.root_dofs[:3]] if ch.root_dofs.size >= 3 else tau[ch.root_dofs]
    info = StepInfo(
        root_force_ratio=jnp.linalg.norm(root_force) / (ch.total_mass * 9.81),
        root_height=physics.forward_kinematics(ch, q_next).xpos[ch.root_body, 2],
        residual=0.5 * jnp.sum(residual(z) ** 2),
        tracking=jnp.linalg.norm(observation.act(ch, v, state.r, r_next, f, heading) - a_des))
    return ExecState(q=q_next, v_prev=v, f_prev=f, r=r_next), info


def visited_states(ch: Character, pconfig, econfig, weights, pol, start: ExecState, goals, headings) -> ExecState:
    """The states [steps + 1] the policy visits from `start` (as `rollout`, whole states)."""
    def body(state, g):
        nxt, _ = control_step(ch, pconfig, econfig, weights, pol, state, g[0], g[1])
        return nxt, nxt

    _, states = jax.lax.scan(body, start, (goals, headings))
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), start, states)


def replay(ch: Character, econfig: ExecConfig, weights: CostWeights, start: ExecState, actions, goal,
           heading, feedback=None, kick=None) -> Rollout:
    """Execute a fixed sequence of desired actions [K, da] from `start` (no policy): with
    the actions of an optimised trajectory this measures how faithfully the T = 1
    execution reproduces it (soft physics in the optimiser vs. physics-first execution).

    `feedback = (states [K, ds], gains [K, da, ds])`: closed loop about the trajectory,
    a_des = ā^k + a_s^k (s^k − s̄^k) with the sensed s^k — what the optimal feedback gains
    alone make of an unstable open-loop replay (a walker's balance).

    `kick = (step k, Δv [nv])`: a disturbance, Δv added to the incoming velocity at step k."""
    def body(state, step):
        k, a_des = step[0], step[1]
        if kick is not None:
            state = state._replace(v_prev=state.v_prev + jnp.where(k == kick[0], 1.0, 0.0) * kick[1])
        if feedback is not None:
            s = observation.observe(ch, state.q, state.r, state.v_prev, state.f_prev, goal, heading)
            a_des = a_des + step[3] @ (s - step[2])
        nxt, info = track_step(ch, econfig, weights, state, a_des, goal, heading)
        return nxt, (nxt.q, info)

    index = jnp.arange(actions.shape[0])
    steps = (index, actions) if feedback is None else (index, actions, *feedback)
    _, (qs, info) = jax.lax.scan(body, start, steps)
    return Rollout(q=jnp.concatenate([start.q[None], qs]), info=info)


class Rollout(NamedTuple):
    q: jax.Array  # [steps + 1, nq]
    info: StepInfo  # fields [steps]


def rollout(ch: Character, pconfig, econfig, weights, pol, start: ExecState, goals, headings) -> Rollout:
    """`steps` control steps with goal goals[k] [3] and heading headings[k] at step k."""
    def body(state, g):
        nxt, info = control_step(ch, pconfig, econfig, weights, pol, state, g[0], g[1])
        return nxt, (nxt.q, info)

    _, (qs, info) = jax.lax.scan(body, start, (goals, headings))
    return Rollout(q=jnp.concatenate([start.q[None], qs]), info=info)
