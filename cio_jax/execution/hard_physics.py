"""Hard-physics execution: the policy's action as joint torques, MuJoCo's own `mj_step`.

The T = 1 execution (`execute.py`) keeps the trajectory optimiser's soft physics: contact
forces are unknowns and a small root force is only penalised. Here nothing helps the
character. One control step of Δt from the state (q^t, v^{t−1}, f^{t−1}, r^t):

    a_des = π(s^t) = [v_des, ṙ_des, f_des]                       (the policy, noiseless)
    q̈_des = (v_des − v^{t−1}) / Δt
    τ = M(q) q̈_des + c(q, v) − Σ_c J_cᵀ f_des,c − F_fluid(q, v)    [nv]  (`physics.step_features`)
    u = clip(τ_a / gear, ctrlrange)                                 (actuated dofs only)

then MuJoCo advances `substeps` steps of Δt / substeps with u held: its own contacts (every
body geom of the character collides with the ground, with the spec's friction), its joint
limits, and our flat-plate fluid forces (`fluid.py`, computed here in NumPy from MuJoCo's
geom velocities at every substep and applied as `qfrc_applied`; MuJoCo's own fluid model
is not the one the policy learnt in). The root part τ_root is dropped: its size / m g is the
step's `root_force_ratio`, the help the desired motion would have needed. The memory
advances as r^{t+1} = r^t + ṙ_des Δt, and the next observation's forces are f_des (what the
controller commanded; MuJoCo's contact forces do not sit at the contact points).

    model = simulation_model(ch, substeps)          MjModel: collisions on, step Δt / substeps
    sim = Simulator(ch, substeps)                   reset(q, v); advance(τ) → (q, v, clipped share)
    desired(ch, pconfig, pol, state, goal, heading) the policy's action and its τ (`Desired`)
    torque_fn(ch, pconfig, n_memory)                jit: (policy, state, goal, heading) → Desired
    rollouts(ch, pconfig, pol, q0 [R, nq], goals [R, K, 3], headings [R, K], substeps, n_memory)
                                                    → execute.Rollout with HardStepInfo [R, K]
    timed_rollouts(...)                             the same, → (Rollout, compile_s, run_s)

`execution.mode=mjx` (`mjx_physics.py`) runs this control law in MJX, every rollout in one
jitted call.
"""

from __future__ import annotations

import functools
import logging
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from cio_jax.execution import execute
from cio_jax.joint import observation
from cio_jax.joint import policy as policy_lib
from cio_jax.model import fluid, physics
from cio_jax.model.character import Character

GOAL_BODY = "goal"  # the mocap body `simulation_model(goal_marker=True)` adds

# MuJoCo's warnings (e.g. "Nan, Inf or huge value in QACC") go to the log, not the terminal
# nor a MUJOCO_LOG.TXT in the working directory; `Simulator.advance` reports instabilities itself.
mujoco.set_mju_user_warning(lambda message: logging.getLogger("mujoco").warning(message))


MAX_SPEED = 1e3  # m/s or rad/s: no character of ours moves a dof this fast; a state that does has blown up


class SimulationDiverged(FloatingPointError):
    """MuJoCo's integration became unstable (it would reset the state and go on)."""


class Desired(NamedTuple):
    tau: jax.Array  # [nv] inverse dynamics of the desired motion (root part: what is missing)
    f: jax.Array  # [C, 3] the policy's contact forces (N, world)
    r_next: jax.Array  # [nr]
    v: jax.Array  # [nv] the policy's desired velocity


class HardStepInfo(NamedTuple):
    root_force_ratio: jax.Array  # ‖τ_root,lin‖ / m g: the force the motion needed and did not get
    root_height: jax.Array  # root height after the step
    velocity_error: jax.Array  # ‖v^t − v_des‖ (rad/s and m/s mixed, as the action)
    clipped: jax.Array  # share of actuators at their control limit
    diverged: jax.Array  # bool: MuJoCo's integration became unstable at or before this step


def simulation_model(ch: Character, substeps: int, goal_marker: bool = False) -> mujoco.MjModel:
    """The character's MJCF compiled for MuJoCo's forward simulation: time step Δt / substeps,
    semi-implicit Euler (the optimiser's own discretisation at substeps = 1), every geom of
    the character colliding with the world's geoms (not with each other) with the spec's
    friction, MuJoCo's fluid off. `goal_marker`: a green mocap sphere named "goal" (no
    collisions, no dofs: qpos is unchanged)."""
    if substeps < 1:
        raise ValueError(f"execution.substeps: must be >= 1, got {substeps}")
    spec = mujoco.MjSpec.from_file(str(ch.spec.xml))
    spec.option.timestep = ch.dt / substeps
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.density = 0.0
    spec.option.viscosity = 0.0
    if goal_marker:
        body = spec.worldbody.add_body(name=GOAL_BODY, mocap=True)
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.06, 0, 0], rgba=[0.1, 0.9, 0.2, 0.8],
                      contype=0, conaffinity=0)
    model = spec.compile()
    if model.nq != ch.nq or model.nv != ch.nv:  # the marker must not add dofs
        raise AssertionError("simulation model changed the character's coordinates")
    world = model.geom_bodyid == 0
    marker = np.zeros(model.ngeom, bool)
    if goal_marker:
        marker[model.body_geomadr[model.body(GOAL_BODY).id]] = True
    character = ~world & ~marker
    if ch.n_contacts:  # a ground to stand on: the character's geoms touch it, not each other
        model.geom_contype[character] = 1
        model.geom_conaffinity[character] = 0
        model.geom_contype[world] = 1
        model.geom_conaffinity[world] = 1
        model.geom_friction[:, 0] = ch.spec.friction
    else:
        model.geom_contype[:] = 0
        model.geom_conaffinity[:] = 0
    for b in range(model.nbody):  # the broad phase filters bodies by the union of their geoms' bits
        mine = model.geom_bodyid == b
        model.body_contype[b] = np.bitwise_or.reduce(model.geom_contype[mine]) if mine.any() else 0
        model.body_conaffinity[b] = np.bitwise_or.reduce(model.geom_conaffinity[mine]) if mine.any() else 0
    return model


class Actuation(NamedTuple):
    dof: np.ndarray  # [nu] the dof each actuator drives
    gear: np.ndarray  # [nu]
    low: np.ndarray  # [nu] control range (±inf when unlimited)
    high: np.ndarray  # [nu]


def actuation(model: mujoco.MjModel) -> Actuation:
    """Joint motors only (`trntype` joint): their dof, gear and control range."""
    bad = [i for i in range(model.nu) if model.actuator_trntype[i] != mujoco.mjtTrn.mjTRN_JOINT]
    if bad:
        raise ValueError(f"execution.mode=mujoco/mjx: actuators {bad} do not drive a joint; only joint motors are "
                         "supported")
    dof = model.jnt_dofadr[model.actuator_trnid[:, 0]].astype(int)
    gear = model.actuator_gear[:, 0].copy()
    limited = model.actuator_ctrllimited.astype(bool)
    low = np.where(limited, model.actuator_ctrlrange[:, 0], -np.inf)
    high = np.where(limited, model.actuator_ctrlrange[:, 1], np.inf)
    return Actuation(dof, gear, low, high)


class Simulator:
    """One MuJoCo simulation of the character (its own MjData, kept between steps so the
    constraint solver warm-starts). `advance(τ)` applies the actuated part of τ [nv] for one
    control step Δt and returns (q [nq], v [nv], share of clipped actuators)."""

    def __init__(self, ch: Character, substeps: int, model: mujoco.MjModel | None = None):
        self.ch, self.substeps = ch, substeps
        self.model = model if model is not None else simulation_model(ch, substeps)
        self.data = mujoco.MjData(self.model)
        self.act = actuation(self.model)
        self._bad = 0  # MuJoCo's count of bad-acceleration warnings seen so far
        self._fluid = None
        if ch.fluid_geom.size:
            axis, area = fluid.plate_geometry(ch)
            self._fluid = (np.asarray(ch.fluid_geom), axis, area, self.model.geom_bodyid[ch.fluid_geom])

    def reset(self, q, v) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self._bad = 0
        self.data.qpos[:] = np.asarray(q, np.float64)
        self.data.qvel[:] = np.asarray(v, np.float64)
        mujoco.mj_forward(self.model, self.data)

    def controls(self, tau) -> tuple[np.ndarray, float]:
        """(u [nu] = clip(τ_a / gear), share of actuators at a limit)."""
        raw = np.asarray(tau, np.float64)[self.act.dof] / self.act.gear
        u = np.clip(raw, self.act.low, self.act.high)
        return u, float(np.mean(u != raw)) if u.size else 0.0

    def _apply_fluid(self) -> None:
        """Flat-plate forces (`fluid.plate_force`) at the plates' centres, from MuJoCo's
        kinematics and velocities of this substep (after `mj_step1`)."""
        m, d = self.model, self.data
        d.qfrc_applied[:] = 0.0
        if self._fluid is None:
            return
        vel6 = np.zeros(6)
        for g, axis, area, body in zip(*self._fluid):
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_GEOM, int(g), vel6, 0)  # [ω, v] world axes
            normal = d.geom_xmat[g].reshape(3, 3)[:, axis]
            force = fluid.plate_force(vel6[3:], normal, area, self.ch.spec.medium_density, xp=np)
            mujoco.mj_applyFT(m, d, force, np.zeros(3), d.geom_xpos[g], int(body), d.qfrc_applied)

    def advance(self, tau, push=None) -> tuple[np.ndarray, np.ndarray, float]:
        """One control step with controls from τ [nv]; `push` [nv]: an external generalized
        force held over the step (a user's shove; the tests' oracle adds the dropped root
        force through it). Raises `SimulationDiverged` where MuJoCo would reset the state."""
        m, d = self.model, self.data
        d.ctrl[:], clipped = self.controls(tau)
        for _ in range(self.substeps):
            mujoco.mj_step1(m, d)
            self._apply_fluid()
            if push is not None:
                d.qfrc_applied[:] += np.asarray(push, np.float64)
            mujoco.mj_step2(m, d)
            if d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > self._bad:
                self._bad = d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
                raise SimulationDiverged(f"MuJoCo's simulation became unstable (non-finite or huge "
                                         f"accelerations) at t = {d.time:.3f} s")
            if not np.all(np.abs(d.qvel) < MAX_SPEED):
                raise SimulationDiverged(f"MuJoCo's simulation became unstable (a speed above {MAX_SPEED:g} "
                                         f"m/s or rad/s) at t = {d.time:.3f} s")
        mujoco.mj_kinematics(m, d)  # poses of the new state (for the root height and display)
        return d.qpos.copy(), d.qvel.copy(), clipped


def desired(ch: Character, pconfig: policy_lib.PolicyConfig, pol, state: execute.ExecState, goal,
            heading) -> Desired:
    """The policy's action at `state` and the generalized force that realises it."""
    s = observation.observe(ch, state.q, state.r, state.v_prev, state.f_prev, goal, heading)
    a_des = policy_lib.apply(pconfig, pol, s)
    des = observation.decode_action(ch, a_des, heading, state.r.shape[0])
    acc = (des.v - state.v_prev) / ch.dt
    tau, _, _ = physics.step_features(ch, state.q, state.v_prev, acc, des.f, des.v)
    return Desired(tau=tau, f=des.f, r_next=state.r + des.r_rate * ch.dt, v=des.v)


def root_force_ratio(ch: Character, tau) -> jax.Array:
    """‖linear root part of τ‖ / m g (all root dofs for a planar root of fewer than 3)."""
    lin = tau[..., ch.root_dofs[:3]] if ch.root_dofs.size >= 3 else tau[..., ch.root_dofs]
    return jnp.linalg.norm(lin, axis=-1) / (ch.total_mass * 9.81)


@functools.lru_cache(maxsize=8)
def torque_fn(ch: Character, pconfig: policy_lib.PolicyConfig, batched: bool):
    """jit((policy, ExecState, goal, heading) → Desired), vmapped over the state, goal and
    heading when `batched`. The policy is an argument: one compile per configuration."""
    fn = functools.partial(desired, ch, pconfig)
    if batched:
        fn = jax.vmap(fn, in_axes=(None, 0, 0, 0))
    return jax.jit(fn)


def _start_states(ch: Character, q0, n_memory: int) -> execute.ExecState:
    """At rest at poses q0 [R, nq], no forces, zero memory."""
    q0 = jnp.asarray(q0)
    R, dtype = q0.shape[0], q0.dtype
    return execute.ExecState(q=q0, v_prev=jnp.zeros((R, ch.nv), dtype), f_prev=jnp.zeros((R, ch.n_contacts, 3), dtype),
                             r=jnp.zeros((R, n_memory), dtype))


def timed_rollouts(ch: Character, pconfig, pol, q0, goals, headings, substeps: int, n_memory: int,
                   ) -> tuple[execute.Rollout, float, float]:
    """`rollouts` with its one compile (the batched policy and inverse dynamics,
    `torque_fn`) timed apart: (rollouts, compile_s, run_s)."""
    import time

    t0 = time.perf_counter()
    des = torque_fn(ch, pconfig, True)(pol, _start_states(ch, q0, n_memory), jnp.asarray(goals)[:, 0],
                                       jnp.asarray(headings)[:, 0])
    jax.block_until_ready(des)
    t1 = time.perf_counter()
    ro = rollouts(ch, pconfig, pol, q0, goals, headings, substeps, n_memory)
    return ro, t1 - t0, time.perf_counter() - t1


def rollouts(ch: Character, pconfig, pol, q0, goals, headings, substeps: int, n_memory: int,
             ) -> execute.Rollout:
    """R rollouts of K control steps in hard physics from rest at poses q0 [R, nq], goal
    goals[:, k] [3] and heading headings[:, k] at step k. Returns q [R, K + 1, nq] and
    HardStepInfo fields [R, K] (NumPy)."""
    q0, goals, headings = np.asarray(q0), np.asarray(goals), np.asarray(headings)
    R, K = goals.shape[:2]
    model = simulation_model(ch, substeps)  # one compiled model, a MjData per rollout
    sims = [Simulator(ch, substeps, model) for _ in range(R)]
    dtype = jnp.asarray(q0).dtype
    state = _start_states(ch, q0, n_memory)
    for sim, q in zip(sims, q0):
        sim.reset(q, np.zeros(ch.nv))
    step = torque_fn(ch, pconfig, True)
    qs = np.zeros((R, K + 1, ch.nq))
    qs[:, 0] = q0
    info = {k: np.zeros((R, K)) for k in HardStepInfo._fields}
    info["diverged"] = np.zeros((R, K), bool)
    diverged = np.zeros(R, bool)
    root_z = observation._free_root(ch) + 2  # the policy's characters have a free root: its z in qpos
    q_last, v_last = q0.astype(np.float64).copy(), np.zeros((R, ch.nv))
    for k in range(K):
        des = step(pol, state, jnp.asarray(goals[:, k]), jnp.asarray(headings[:, k]))
        tau, v_des = np.asarray(des.tau), np.asarray(des.v)
        q_next, v_next = np.zeros((R, ch.nq)), np.zeros((R, ch.nv))
        for i, sim in enumerate(sims):
            if not diverged[i]:
                try:
                    q_last[i], v_last[i], info["clipped"][i, k] = sim.advance(tau[i])
                except SimulationDiverged:
                    diverged[i] = True  # held at its last stable state from here on
            q_next[i], v_next[i] = q_last[i], v_last[i]
            info["root_height"][i, k] = q_last[i, root_z]
            info["diverged"][i, k] = diverged[i]
        info["root_force_ratio"][:, k] = np.asarray(root_force_ratio(ch, des.tau))
        info["velocity_error"][:, k] = np.linalg.norm(v_next - v_des, axis=1)
        qs[:, k + 1] = q_next
        state = execute.ExecState(q=jnp.asarray(q_next, dtype), v_prev=jnp.asarray(v_next, dtype), f_prev=des.f,
                                  r=des.r_next)
    return execute.Rollout(q=qs, info=HardStepInfo(**info))


def step_time_ms(ch: Character, pconfig, pol, q0, goal, heading, substeps: int, n_memory: int,
                 repeats: int = 100) -> float:
    """Median wall time of one hard-physics control step (policy, inverse dynamics, the
    MuJoCo substeps), after a warm-up step, in ms."""
    import time

    sim = Simulator(ch, substeps)
    sim.reset(q0, np.zeros(ch.nv))
    fn = torque_fn(ch, pconfig, False)
    state = execute.start_state(ch, jnp.asarray(q0), n_memory)
    goal, heading = jnp.asarray(goal), jnp.asarray(heading)
    times = []
    for k in range(repeats + 1):
        t0 = time.perf_counter()
        des = fn(pol, state, goal, heading)
        q, v, _ = sim.advance(np.asarray(des.tau))
        state = execute.ExecState(q=jnp.asarray(q), v_prev=jnp.asarray(v), f_prev=des.f, r=des.r_next)
        if k:
            times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)
