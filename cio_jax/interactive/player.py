"""A trained policy driving its character one control step at a time toward a goal that may
move between steps: the step function of cio-play's viewer loop and of its scripted mode.

    player = Player.from_run(setup, econfig, state)     # a cio-train checkpoint's objects
    player.reset()                                      # at rest in the reference pose
    rec = player.step(goal)                             # goal [3] world (m) → PlayStep
    player.data                                         # MjData of `player.model` at the new
                                                        # state, the goal marker at the goal

Execution as configured (`execution.mode`): "soft", the paper's T = 1 solve
(`execute.control_step`), "mujoco", torques through MuJoCo's `mj_step`
(`hard_physics.py`), or "mjx", the same control law through MJX's step (`mjx_physics.py`).
The policy sees the goal at the next step. Walkers' goals lie at the standing root height,
as in training (the marker is drawn on the ground); the heading a walker is asked to face
is the direction from its root to the goal when the goal moves.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from cio_jax.execution import execute, hard_physics, mjx_physics
from cio_jax.model import render


class PlayStep(NamedTuple):
    t: float  # s of simulated time after the step
    goal: np.ndarray  # [3] the goal the policy saw
    distance_to_goal: float  # m (horizontal for walkers)
    root_force_ratio: float  # ‖root force‖ / m g: soft: what the step used; mujoco: what it lacked
    root_height: float  # m
    step_ms: float  # wall time of the control step (policy + execution)
    forces: np.ndarray | None  # [C, 3] the step's contact forces (soft mode; None in mujoco and mjx modes)


class Player:
    def __init__(self, ch, pconfig, econfig: execute.ExecConfig, weights, policy, n_memory: int):
        self.ch, self.pconfig, self.econfig, self.policy, self.n_memory = ch, pconfig, econfig, policy, n_memory
        self.horizontal = ch.spec.goal_space == "horizontal"
        self.model = hard_physics.simulation_model(ch, econfig.substeps, goal_marker=True)
        self.goal_mocap = int(self.model.body(hard_physics.GOAL_BODY).mocapid[0])
        self._mjx = None
        if econfig.mode == "mujoco":
            self.sim = hard_physics.Simulator(ch, econfig.substeps, self.model)
            self.data = self.sim.data
            self._desired = hard_physics.torque_fn(ch, pconfig, False)
        elif econfig.mode == "mjx":  # MJX's hard physics; MuJoCo's MjData only shows its state
            self.sim = None
            self.data = mujoco.MjData(self.model)
            self._mjx = mjx_physics.step_fn(ch, pconfig, econfig.substeps)
        else:
            self.sim = None
            self.data = mujoco.MjData(self.model)
            self._control = jax.jit(lambda pol, st, g, h: execute.control_step(ch, pconfig, econfig, weights, pol,
                                                                                st, g, h))
        self.reset()

    @classmethod
    def from_run(cls, setup, econfig, state) -> Player:
        return cls(setup.ch, setup.config.policy, econfig, setup.weights, state.policy, setup.config.n_memory)

    def reset(self, q=None) -> None:
        """At rest in pose q [nq] (default: the reference pose), no forces, zero memory."""
        q = np.asarray(self.ch.reference_qpos if q is None else q, np.float64)
        self.state = execute.start_state(self.ch, jnp.asarray(q), self.n_memory)
        self.t = 0.0
        self._goal = None
        self.heading = 0.0
        self.data.qpos[:] = q
        self.data.qvel[:] = 0.0
        if self.sim is not None:
            self.sim.reset(q, np.zeros(self.ch.nv))
        if self._mjx is not None:
            self._carry = mjx_physics.start(self.ch, mjx_physics.simulation(self.ch, self.econfig.substeps),
                                            jnp.asarray(q), self.n_memory)
        mujoco.mj_kinematics(self.model, self.data)

    def root(self) -> np.ndarray:
        return self.data.xpos[self.ch.root_body].copy()

    def policy_goal(self, goal) -> np.ndarray:
        """The goal as the policy sees it: walkers' at the standing root height."""
        goal = np.asarray(goal, np.float64).copy()
        if self.horizontal:
            goal[2] = self.ch.standing_height
        return goal

    def distance(self, goal) -> float:
        axes = 2 if self.horizontal else 3
        return float(np.linalg.norm(self.root()[:axes] - np.asarray(goal)[:axes]))

    def _update_heading(self, goal) -> None:
        if self._goal is None or np.any(np.abs(goal - self._goal) > 1e-9):
            if self.horizontal:
                d = goal[:2] - self.root()[:2]
                self.heading = float(np.arctan2(d[1], d[0])) if np.linalg.norm(d) > 1e-6 else self.heading
            self._goal = goal

    def step(self, goal) -> PlayStep:
        goal = self.policy_goal(goal)
        self._update_heading(goal)
        g, h = jnp.asarray(goal), jnp.asarray(self.heading)
        t0 = time.perf_counter()
        if self._mjx is not None:
            self._carry, info = self._mjx(self.policy, self._carry, g, h)
            jax.block_until_ready(self._carry)
            if bool(info.diverged):
                raise hard_physics.SimulationDiverged(f"MJX's simulation became unstable (a speed above "
                                                      f"{hard_physics.MAX_SPEED:g} or non-finite) at t = "
                                                      f"{self.t + self.ch.dt:.3f} s")
            self.state = self._carry.state
            rf = float(info.root_force_ratio)
            forces = None
            self.data.qpos[:] = np.asarray(self.state.q)
            self.data.qvel[:] = np.asarray(self.state.v_prev)
            mujoco.mj_kinematics(self.model, self.data)
        elif self.sim is None:
            self.state, info = self._control(self.policy, self.state, g, h)
            jax.block_until_ready(self.state)
            rf = float(info.root_force_ratio)
            forces = np.asarray(self.state.f_prev)
            self.data.qpos[:] = np.asarray(self.state.q)
            self.data.qvel[:] = np.asarray(self.state.v_prev)
            mujoco.mj_kinematics(self.model, self.data)
        else:
            des = self._desired(self.policy, self.state, g, h)
            q, v, _ = self.sim.advance(np.asarray(des.tau))
            self.state = execute.ExecState(q=jnp.asarray(q), v_prev=jnp.asarray(v), f_prev=des.f, r=des.r_next)
            rf = float(hard_physics.root_force_ratio(self.ch, des.tau))
            forces = None
        step_ms = 1e3 * (time.perf_counter() - t0)
        self.t += self.ch.dt
        self.data.mocap_pos[self.goal_mocap] = render.goal_marker_position(self.ch, goal)
        return PlayStep(t=self.t, goal=goal, distance_to_goal=self.distance(goal), root_force_ratio=rf,
                        root_height=float(self.root()[2]), step_ms=step_ms, forces=forces)

    def fell(self, root_height: float, fall_ratio: float = 0.7) -> bool:
        """A walker whose root is below `fall_ratio` × its standing height (never a swimmer)."""
        return self.horizontal and root_height < fall_ratio * self.ch.standing_height

    def decorate(self, scene, forces) -> None:
        """Add the contact forces to a scene: spheres at the contact points in soft mode;
        in mujoco mode the scene option `mjVIS_CONTACTFORCE` shows MuJoCo's own."""
        render.add_force_markers(scene, self.ch, self.data, forces)

    def scene_option(self) -> mujoco.MjvOption:
        opt = mujoco.MjvOption()
        if self.sim is not None:
            opt.flags[mujoco.mjtVisFlag.mjVIS_CONTACTFORCE] = True
        return opt

    def overlay(self, rec: PlayStep) -> list[str]:
        """The overlay's lines: time, control-step ms, distance to the goal, root force ratio."""
        return [f"t {rec.t:6.2f} s   step {rec.step_ms:5.1f} ms   [{self.econfig.mode}]",
                f"distance to goal {rec.distance_to_goal:5.2f} m",
                f"root force ratio {rec.root_force_ratio:6.3f}"]
