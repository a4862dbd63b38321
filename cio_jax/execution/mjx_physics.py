"""Hard-physics execution in MJX: `hard_physics.py`'s control law, every rollout in one call.

The same control step as `execution.mode=mujoco` (see `hard_physics.py`): the policy's
action → τ by our inverse dynamics (`hard_physics.desired`) → u = clip(τ_a / gear,
ctrlrange) held for `substeps` steps of Δt / substeps, MuJoCo's contacts and joint limits
on, our flat-plate fluid forces recomputed at every substep; but MuJoCo's forward step is
MJX's (`mujoco.mjx`), so that a whole rollout is one `lax.scan` of control steps (each a
`lax.scan` of substeps) and the R rollouts are `vmap`ped into one jitted call.

    simulation(ch, substeps)          mjx.Model of `hard_physics.simulation_model` (contact on,
                                      semi-implicit Euler, MuJoCo's fluid off), the actuators
    substep(ch, sim, d)               one MJX step with the fluid plates as xfrc_applied
    control_step(ch, pconfig, sim, pol, carry, goal, heading)  one control step (jittable)
    rollout_fn(ch, pconfig, substeps, n_memory)   jit(vmap): (policy, q0 [R, nq], goals
                                      [R, K, 3], headings [R, K]) → Rollout with HardStepInfo
    rollouts(...)                     as `hard_physics.rollouts` (NumPy out), and `timed_rollouts`
                                      (compile and run timed apart)
    step_fn(ch, pconfig, substeps)    jit of one control step of one rollout (cio-play)

Against MuJoCo C (`tests/test_mjx_execution.py`): the model is the same MjModel
(`mjx.put_model`), Euler integration in both (MJX implements Euler, RK4 and implicitfast;
`simulation_model` sets Euler, the optimiser's own discretisation). What differs: MJX
allocates every possible contact of every colliding geom pair (C only the active ones),
its collision routines are its own (box–plane, capsule–plane), and its constraint solver
stops on its own tolerance test; MuJoCo's BADQACC warning has no MJX counterpart, so a
rollout counts as diverged when a speed passes `hard_physics.MAX_SPEED` or turns
non-finite (held at its last stable state from there on, as in C).

Gradients: `jax.jvp` (forward mode) runs through MJX's constraint solver as it is (its
iterations are a `while_loop`); reverse mode (`jax.grad`) cannot differentiate a
`while_loop`, and MJX skips it only at `opt.iterations == 1` (one Newton step from the warm
start: `simulation(..., solver_iterations=1)`, exact where no constraint is active — a
swimmer away from its joint limits).
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from cio_jax.execution import execute, hard_physics
from cio_jax.joint import observation
from cio_jax.model import fluid
from cio_jax.model.character import Character


class Simulation(NamedTuple):
    model: mjx.Model  # `hard_physics.simulation_model` on the device (its float precision: JAX's)
    substeps: int
    act: hard_physics.Actuation  # NumPy: the actuators' dofs, gears and control ranges
    plates: tuple | None  # (geoms [G], normal axes [G], areas [G], bodies [G]) or None


@functools.lru_cache(maxsize=8)
def simulation(ch: Character, substeps: int, solver_iterations: int | None = None) -> Simulation:
    """The hard-physics MjModel (`hard_physics.simulation_model`: contact and limits on,
    unlike `Character.mjx_model`) put on the device. `solver_iterations`: override MuJoCo's
    constraint-solver iteration cap (1: no `while_loop`, reverse-mode differentiable)."""
    model = hard_physics.simulation_model(ch, substeps)
    if solver_iterations is not None:
        model.opt.iterations = int(solver_iterations)
    act = hard_physics.actuation(model)
    plates = None
    if ch.fluid_geom.size:
        axis, area = fluid.plate_geometry(ch)
        plates = (np.asarray(ch.fluid_geom), np.asarray(axis), np.asarray(area),
                  np.asarray(model.geom_bodyid[ch.fluid_geom]))
    return Simulation(mjx.put_model(model), substeps, act, plates)


def _plate_xfrc(ch: Character, sim: Simulation, d: mjx.Data) -> jax.Array:
    """xfrc_applied [nbody, 6] of the flat plates (`fluid.plate_force`) from this substep's
    kinematics and velocities (after `fwd_position`, `fwd_velocity`): each plate's force at
    its centre, as a force and a torque about its body's centre of mass (MuJoCo's
    convention for xfrc_applied)."""
    m = sim.model
    geoms, axis, area, bodies = sim.plates
    pos = d.geom_xpos[geoms]  # [G, 3]
    normal = d.geom_xmat[geoms, :, axis]  # [G, 3]: column `axis` of each geom's frame
    cvel = d.cvel[bodies]  # [G, 6]: [ω, v] at the subtree centre of mass of the body's tree
    origin = d.subtree_com[np.asarray(m.body_rootid)[bodies]]
    vel = cvel[:, 3:] + jnp.cross(cvel[:, :3], pos - origin)
    force = jax.vmap(fluid.plate_force, in_axes=(0, 0, 0, None))(vel, normal, jnp.asarray(area, pos.dtype),
                                                                 ch.spec.medium_density)
    torque = jnp.cross(pos - d.xipos[bodies], force)
    return jnp.zeros_like(d.xfrc_applied).at[bodies].add(jnp.concatenate([force, torque], axis=1))


def substep(ch: Character, sim: Simulation, d: mjx.Data) -> mjx.Data:
    """One MJX step of Δt / substeps with d.ctrl held. With fluid plates, `mjx.step` split
    as MuJoCo C's mj_step1 / mj_step2 are in `hard_physics.Simulator.advance`: position and
    velocity stages, the plates' forces from them, then actuation, acceleration, the
    constraint solver and Euler (the sensor stages are left out: nothing reads them)."""
    m = sim.model
    if sim.plates is None:
        return mjx.step(m, d)
    d = mjx.fwd_position(m, d)
    d = mjx.fwd_velocity(m, d)
    d = d.replace(xfrc_applied=_plate_xfrc(ch, sim, d))
    d = mjx.fwd_actuation(m, d)
    d = mjx.fwd_acceleration(m, d)
    if d._impl.efc_J.size == 0:  # as mjx.forward: no constraint rows, nothing to solve
        d = d.replace(qacc=d.qacc_smooth)
    else:
        d = mjx.solve(m, d)
    return mjx.euler(m, d)


def _stable(d: mjx.Data) -> jax.Array:
    return jnp.all(jnp.abs(d.qvel) < hard_physics.MAX_SPEED) & jnp.all(jnp.isfinite(d.qpos))


def advance(ch: Character, sim: Simulation, d: mjx.Data, u) -> tuple[mjx.Data, jax.Array]:
    """`sim.substeps` substeps with controls u [nu] held: (data, stable throughout)."""
    def body(c, _):
        d, ok = c
        d = substep(ch, sim, d)
        return (d, ok & _stable(d)), None

    (d, ok), _ = jax.lax.scan(body, (d.replace(ctrl=jnp.asarray(u, d.ctrl.dtype)), jnp.ones((), bool)), None,
                              length=sim.substeps)
    return d, ok


class Carry(NamedTuple):
    state: execute.ExecState
    data: mjx.Data
    diverged: jax.Array  # bool []


def start(ch: Character, sim: Simulation, q0, n_memory: int) -> Carry:
    """At rest at pose q0 [nq] (MuJoCo's reset: zero warm start), no forces, zero memory."""
    q0 = jnp.asarray(q0)
    d = mjx.make_data(sim.model)
    d = d.replace(qpos=q0.astype(d.qpos.dtype), qvel=jnp.zeros_like(d.qvel))
    return Carry(execute.start_state(ch, q0, n_memory), d, jnp.zeros((), bool))


def control_step(ch: Character, pconfig, sim: Simulation, pol, carry: Carry, goal, heading,
                 ) -> tuple[Carry, hard_physics.HardStepInfo]:
    """One control step of the hard-physics control law (`hard_physics.Simulator.advance`
    on the policy's τ) in MJX. A rollout that diverges is held at its last stable state."""
    state, d0, dead = carry
    des = hard_physics.desired(ch, pconfig, pol, state, goal, heading)
    act = sim.act
    raw = des.tau[act.dof] / jnp.asarray(act.gear, des.tau.dtype)
    u = jnp.clip(raw, jnp.asarray(act.low, raw.dtype), jnp.asarray(act.high, raw.dtype))
    clipped = jnp.mean((u != raw).astype(raw.dtype)) if act.dof.size else jnp.zeros((), raw.dtype)

    d1, ok = advance(ch, sim, d0, u)
    dead = dead | ~ok
    d = jax.tree.map(lambda old, new: jnp.where(dead, old, new), d0, d1)
    q, v = d.qpos.astype(state.q.dtype), d.qvel.astype(state.q.dtype)
    root_z = observation._free_root(ch) + 2
    info = hard_physics.HardStepInfo(
        root_force_ratio=hard_physics.root_force_ratio(ch, des.tau), root_height=q[root_z],
        velocity_error=jnp.linalg.norm(v - des.v), clipped=jnp.where(dead, 0.0, clipped), diverged=dead)
    nxt = execute.ExecState(q=q, v_prev=v, f_prev=des.f, r=des.r_next)
    return Carry(nxt, d, dead), info


def rollout(ch: Character, pconfig, sim: Simulation, pol, q0, goals, headings, n_memory: int) -> execute.Rollout:
    """One rollout of K control steps from rest at q0 [nq]: goals [K, 3], headings [K]."""
    def body(carry, g):
        carry, info = control_step(ch, pconfig, sim, pol, carry, g[0], g[1])
        return carry, (carry.state.q, info)

    first = start(ch, sim, q0, n_memory)
    _, (qs, info) = jax.lax.scan(body, first, (goals, headings))
    return execute.Rollout(q=jnp.concatenate([first.state.q[None], qs]), info=info)


@functools.lru_cache(maxsize=8)
def rollout_fn(ch: Character, pconfig, substeps: int, n_memory: int, solver_iterations: int | None = None):
    """jit(vmap(rollout)): (policy, q0 [R, nq], goals [R, K, 3], headings [R, K]) → Rollout
    [R]. The policy is an argument: one compile per configuration and shapes."""
    sim = simulation(ch, substeps, solver_iterations)
    fn = functools.partial(rollout, ch, pconfig, sim)
    return jax.jit(jax.vmap(lambda pol, q0, g, h: fn(pol, q0, g, h, n_memory), in_axes=(None, 0, 0, 0)))


class Timed(NamedTuple):
    rollout: execute.Rollout  # NumPy fields: q [R, K + 1, nq], HardStepInfo [R, K]
    compile_s: float  # tracing and XLA compilation (or the persistent cache's load)
    run_s: float  # the R rollouts, compiled


def timed_rollouts(ch: Character, pconfig, pol, q0, goals, headings, substeps: int, n_memory: int) -> Timed:
    """`rollouts`, its compile (ahead of time, `lower().compile()`) timed apart from the run."""
    fn = rollout_fn(ch, pconfig, substeps, n_memory)
    args = (pol, jnp.asarray(q0), jnp.asarray(goals), jnp.asarray(headings))
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    t1 = time.perf_counter()
    ro = jax.block_until_ready(compiled(*args))
    t2 = time.perf_counter()
    ro = jax.tree.map(np.asarray, ro)
    return Timed(execute.Rollout(q=ro.q, info=ro.info), t1 - t0, t2 - t1)


def rollouts(ch: Character, pconfig, pol, q0, goals, headings, substeps: int, n_memory: int) -> execute.Rollout:
    """R rollouts of K control steps in MJX hard physics from rest at poses q0 [R, nq]
    (as `hard_physics.rollouts`): q [R, K + 1, nq] and HardStepInfo fields [R, K] (NumPy)."""
    fn = rollout_fn(ch, pconfig, substeps, n_memory)
    ro = jax.tree.map(np.asarray, fn(pol, jnp.asarray(q0), jnp.asarray(goals), jnp.asarray(headings)))
    return execute.Rollout(q=ro.q, info=ro.info)


@functools.lru_cache(maxsize=8)
def step_fn(ch: Character, pconfig, substeps: int):
    """jit((policy, Carry, goal, heading) → (Carry, HardStepInfo)): one control step of one
    rollout (cio-play's step in mjx mode); `start(ch, simulation(ch, substeps), q, n_memory)`
    makes the first Carry."""
    sim = simulation(ch, substeps)
    return jax.jit(functools.partial(control_step, ch, pconfig, sim))
