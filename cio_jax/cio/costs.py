"""Cost terms of contact-invariant trajectory optimisation, as least-squares residuals.

Every term is `√w · φ(X)` with φ a feature of a few neighbouring steps, so the cost
C = ½ Σ ‖√w φ‖² has the Gauss–Newton Hessian Σ φ_Xᵀ w φ_X. Forces are measured in units
of body weight m g, torques in m g h (h = standing root height, or half the model's extent for floating characters), lengths in m,
velocities in m/s: weights are then comparable across characters.

Physics (soft, scaled by the continuation factor `physics_scale` ∈ (0, 1]):
    root      τ on root and passive dofs (must be 0: no "hand of god")
    penetration  min(d_c, 0)                      d_c: contact point height
    complementarity  max(d_c, 0) · f_c / m g      force only where there is contact
    friction  max(‖f_t‖ − μ f_n, 0), max(−f_n, 0)  friction cone, unilateral
    slip      max(f_n, 0)/m g · v_c,xy           no sliding under load
    scuff     max(1 − d_c/4 cm, 0) · v_c,xy      (ours) no gliding along the ground
                                                 unloaded either: a foot moves by lifting
    flight    max(min_c d_c, 0)                  (ours, unscaled) walking, not hopping: at every
                                                 physics step some contact point is on the
                                                 ground (the optimiser otherwise ends the
                                                 horizon with a hop onto the goal)
    clearance max(1 − d_c/8 cm, 0) · v_c,xy      (ours, unscaled) a moving point clears 8 cm: short,
                                                 low shuffles cost more than lifted swings
Effort and regularisation: torque τ_act, force f_c, joint limits, acceleration,
root height and uprightness (posture), memory r; progress (ours): the root stays near
start + (t/T)(goal − start), which spreads the motion over the horizon instead of a lunge
at the end.
Task: root position at the goal (horizontal or 3D) and heading at the final step, the
final velocity small; soft initial conditions (pose and velocity) at the first step.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.model import configuration, physics
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory

SCUFF_HEIGHT = 0.04  # m: below this a contact point should not glide horizontally
CLEARANCE_HEIGHT = 0.08  # m: (ours) a moving contact point should clear this height


# The kind of term each weight scales, said once, on its field (`_weight`), for the stages
# that use only some terms:
#   physics  the dynamics residual's laws (root force, contact): the execution's T = 1 step keeps them
#   effort   in the dynamics residual too, but costs of a whole trajectory (torque, acceleration,
#            and ours: scuff, flight, clearance): the execution drops them (`execute.physics_weights`)
#   step     per-step regularisers (`step_residual`)
#   task     initial conditions and the goal (`initial_residual`, `final_residual`)
TERM_KINDS = ("physics", "effort", "step", "task")


def _weight(default: float, kind: str):
    return dataclasses.field(default=default, metadata={"kind": kind})


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CostWeights:
    """Weights w of the residual terms (all ≥ 0). Leaves of a pytree: changing them does
    not recompile. Every field says the kind of its term (`TERM_KINDS`, `terms_of`)."""

    root: float = _weight(1e3, "physics")
    torque: float = _weight(1e-1, "effort")
    penetration: float = _weight(1e4, "physics")
    complementarity: float = _weight(3e4, "physics")
    friction: float = _weight(1e3, "physics")
    slip: float = _weight(1e3, "physics")
    scuff: float = _weight(30.0, "effort")
    flight: float = _weight(0.0, "effort")  # biped: experiments/experiment/biped.yaml sets it
    clearance: float = _weight(0.0, "effort")  # biped: experiments/experiment/biped.yaml sets it
    force: float = _weight(1e-3, "step")
    limits: float = _weight(1e3, "step")
    acceleration: float = _weight(1e-1, "effort")
    height: float = _weight(10.0, "step")
    upright: float = _weight(30.0, "step")
    progress: float = _weight(10.0, "step")
    goal: float = _weight(1e3, "task")
    heading: float = _weight(1e2, "task")
    final_velocity: float = _weight(10.0, "task")
    final_stance: float = _weight(1e2, "task")
    initial: float = _weight(1e4, "task")
    memory: float = _weight(1e-2, "step")

    def validate(self) -> CostWeights:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and 0 <= v < float("inf")):
                raise ValueError(f"weights.{f.name}: must be a finite number >= 0, got {v!r}")
        return self


def terms_of(kind: str) -> tuple[str, ...]:
    """The `CostWeights` fields of one kind of term (`TERM_KINDS`), in field order."""
    if kind not in TERM_KINDS:
        raise ValueError(f"kind: must be one of {TERM_KINDS}, got {kind!r}")
    return tuple(f.name for f in dataclasses.fields(CostWeights) if f.metadata["kind"] == kind)


_unclassified = [f.name for f in dataclasses.fields(CostWeights) if f.metadata.get("kind") not in TERM_KINDS]
if _unclassified:  # a new weight must say what it is before any stage uses it
    raise TypeError(f"CostWeights: {_unclassified} say no kind of term; declare them with _weight(default, kind), "
                    f"kind one of {TERM_KINDS}")
PHYSICS_TERMS = terms_of("physics")  # kept by the execution
EFFORT_TERMS = terms_of("effort")  # dropped by the execution


class TaskData(NamedTuple):
    """One task (all arrays; batch with a leading axis)."""

    q_init: jax.Array  # [nq] initial pose
    v_init: jax.Array  # [nv] initial velocity
    goal: jax.Array  # [3] goal position (z ignored for horizontal goals)
    heading: jax.Array  # [] goal heading (rad, about z; ignored for 3D goals)


class CostParams(NamedTuple):
    task: TaskData
    weights: CostWeights
    physics_scale: jax.Array  # [] continuation factor on the physics terms


def _scales(ch: Character):
    mg = ch.total_mass * 9.81
    return mg, mg * ch.length_scale


def rotational_dofs(ch: Character) -> np.ndarray:
    """[nv] bool: the dof is a rotation (hinge, ball, angular part of a free joint)."""
    m = ch.mj_model
    jtype = m.jnt_type[m.dof_jntid]
    first = m.jnt_dofadr[m.dof_jntid]
    return (jtype == 3) | (jtype == 1) | ((jtype == 0) & (np.arange(m.nv) >= first + 3))


def root_pose(ch: Character, d) -> tuple[jax.Array, jax.Array]:
    """Root body position [3] and rotation matrix [3, 3] from kinematics `d`."""
    return d.xpos[ch.root_body], d.xmat[ch.root_body]


def heading_of(rot) -> jax.Array:
    """Heading (rad) of the body's x axis projected on the ground plane."""
    return jnp.arctan2(rot[1, 0], rot[0, 0])


def dynamics_residual(ch: Character, window: Trajectory, t, p: CostParams) -> jax.Array:
    """Physics, contact and effort residuals at the middle step t of (t−1, t, t+1)."""
    w, s = p.weights, p.physics_scale
    mg, mgh = _scales(ch)
    q0, q1, q2 = window.q[0], window.q[1], window.q[2]
    v_prev = configuration.difference(ch, q0, q1) / ch.dt
    v_next = configuration.difference(ch, q1, q2) / ch.dt
    acc = (v_next - v_prev) / ch.dt
    f = window.f[1]
    tau, contact_pos, point_vel = physics.step_features(ch, q1, v_prev, acc, f, v_next)
    root = tau[ch.root_dofs]
    root_scale = np.where(rotational_dofs(ch)[ch.root_dofs], mgh, mg)
    parts = [
        jnp.sqrt(w.root * s) * root / root_scale,
        jnp.sqrt(w.root * s) * tau[ch.passive_dofs] / mgh,
        jnp.sqrt(w.torque) * tau[ch.actuated_dofs] / mgh,
        jnp.sqrt(w.acceleration) * acc * ch.dt,
    ]
    if ch.n_contacts:
        height = contact_pos[:, 2]
        fn = f[:, 2] / mg
        ft = jnp.sqrt(jnp.sum(f[:, :2] ** 2, axis=1) + 1e-12) / mg
        mu = ch.spec.friction
        parts += [
            jnp.sqrt(w.penetration * s) * jnp.minimum(height, 0.0),
            jnp.sqrt(w.complementarity * s) * (jnp.maximum(height, 0.0)[:, None] * f / mg).reshape(-1),
            jnp.sqrt(w.friction * s) * jnp.maximum(ft - mu * fn, 0.0),
            jnp.sqrt(w.friction * s) * jnp.maximum(-fn, 0.0),
            jnp.sqrt(w.slip * s) * (jnp.maximum(fn, 0.0)[:, None] * point_vel[:, :2]).reshape(-1),
            jnp.sqrt(w.scuff * s) * (jnp.maximum(1.0 - height / SCUFF_HEIGHT, 0.0)[:, None]
                                     * point_vel[:, :2]).reshape(-1),
            jnp.sqrt(w.flight) * jnp.maximum(jnp.min(height), 0.0)[None],
            jnp.sqrt(w.clearance) * (jnp.maximum(1.0 - height / CLEARANCE_HEIGHT, 0.0)[:, None]
                                     * point_vel[:, :2]).reshape(-1),
        ]
    return jnp.concatenate(parts)


def step_residual(ch: Character, horizon: int, window: Trajectory, t, p: CostParams) -> jax.Array:
    """Per-step regularisers of step t: forces, joint limits, posture, memory, and
    (ours) progress: the root near the straight line from start to goal at t/T."""
    w = p.weights
    mg, _ = _scales(ch)
    q = window.q[0]
    pos, rot = physics.root_pose(ch, q)
    lim = ch.limited_range
    ql = q[ch.limited_qpos]
    start, _ = physics.root_pose(ch, p.task.q_init)
    frac = t / horizon
    axes = 2 if ch.spec.goal_space == "horizontal" else 3
    along = start + frac * (p.task.goal - start)
    parts = [
        jnp.sqrt(w.force) * window.f[0].reshape(-1) / mg,
        jnp.sqrt(w.progress) * (pos[:axes] - along[:axes]),
        jnp.sqrt(w.limits) * (jnp.maximum(ql - lim[:, 1], 0.0) + jnp.maximum(lim[:, 0] - ql, 0.0)),
        jnp.sqrt(w.height) * (pos[2:3] - ch.standing_height) / ch.length_scale,
        jnp.sqrt(w.upright) * rot[:2, 2],
        jnp.sqrt(w.memory) * window.r[0],
    ]
    return jnp.concatenate(parts)


def initial_residual(ch: Character, window: Trajectory, t, p: CostParams) -> jax.Array:
    """Soft initial conditions on steps (0, 1): pose q^0 and velocity v^0."""
    w, task = p.weights, p.task
    v0 = configuration.difference(ch, window.q[0], window.q[1]) / ch.dt
    return jnp.sqrt(w.initial) * jnp.concatenate([
        configuration.difference(ch, task.q_init, window.q[0]),
        (v0 - task.v_init) * ch.dt,
    ])


def final_residual(ch: Character, window: Trajectory, t, p: CostParams) -> jax.Array:
    """Task at the last step T (window T−1, T): goal position, heading, at rest, and
    (ours) standing on its contact points (no physics acts on step T itself, so without
    this a foot may float there)."""
    w, task = p.weights, p.task
    d = physics.forward_kinematics(ch, window.q[1])
    pos, rot = root_pose(ch, d)
    v = configuration.difference(ch, window.q[0], window.q[1]) / ch.dt
    stance = jnp.sqrt(w.final_stance) * physics.contact_points(ch, d)[:, 2] if ch.n_contacts else jnp.zeros(0, pos.dtype)
    if ch.spec.goal_space == "horizontal":
        goal_err = pos[:2] - task.goal[:2]
        head = rot[:2, 0]
        head_err = jnp.sqrt(w.heading) * (head - jnp.stack([jnp.cos(task.heading), jnp.sin(task.heading)]))
    else:
        goal_err = pos - task.goal
        head_err = jnp.zeros(0, pos.dtype)
    return jnp.concatenate([
        jnp.sqrt(w.goal) * goal_err,
        head_err,
        jnp.sqrt(w.final_velocity) * v,
        stance,
    ])
