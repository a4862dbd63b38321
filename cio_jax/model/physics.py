"""Soft physics of one time step.

Without MuJoCo's own contacts, the equations of motion

    M(q) q̈ + c(q, q̇) = τ + J(q)ᵀ f + F_fluid(q, q̇)

give the generalized force the actuators would have to supply:

    τ = inverse(q, q̇, q̈) − Σ_c J_c(q)ᵀ f_c − F_fluid      [nv]

with the inverse dynamics (`mj_inverse` without constraints) and the Jacobians from
`rigid_body.py`, our own pass over the body tree.

τ on actuated dofs is torque (effort); on root and passive dofs it is a violation (the
"root force"). Contact point c sits at p_c(q) [3]; its height d_c = p_c,z above the
ground plane z = 0 enters the non-penetration, complementarity, friction-cone and
no-slip terms in `costs.py`.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco

from cio_jax.model import configuration, fluid, quaternion, rigid_body, rnea_derivatives
from cio_jax.model.character import Character
from cio_jax.model.rigid_body import Kinematics


class StepPhysics(NamedTuple):
    tau: jax.Array  # [nv] generalized force left for the actuators (root part = violation)
    contact_pos: jax.Array  # [C, 3] world positions of the contact points
    contact_jac: jax.Array  # [C, nv, 3] their translational Jacobians
    kinematics: Kinematics  # poses at q


def forward_kinematics(ch: Character, q) -> Kinematics:
    """Body and geom poses and the dof motions that `rigid_body.point_jacobian` needs."""
    return rigid_body.kinematics(ch, q)


def root_pose(ch: Character, q) -> tuple[jax.Array, jax.Array]:
    """Root body position [3] and rotation matrix [3, 3] at pose q [nq]. A free root joint
    places its body directly (MuJoCo's kinematics: x = q[a : a+3], quaternion q[a+3 : a+7]
    normalised), so no pass over the tree is needed; a planar root takes the forward
    kinematics."""
    m = ch.mj_model
    joint = m.joint(ch.spec.root_joints[0])
    if int(joint.type[0]) == mujoco.mjtJoint.mjJNT_FREE:
        a = int(joint.qposadr[0])
        return q[a:a + 3], quaternion.to_mat(quaternion.normalize(q[a + 3:a + 7]))
    d = forward_kinematics(ch, q)
    return d.xpos[ch.root_body], d.xmat[ch.root_body]


def contact_points(ch: Character, d: Kinematics) -> jax.Array:
    """World positions [C, 3] of the contact points."""
    body = jnp.asarray(ch.contact_body)
    local = jnp.asarray(ch.contact_local_pos, dtype=d.xpos.dtype)
    return d.xpos[body] + jnp.einsum("cij,cj->ci", d.xmat[body], local)


def inverse_dynamics(ch: Character, q, qvel, qacc) -> jax.Array:
    """qfrc_inverse [nv] = RNE(q, q̇, q̈) + armature ⊙ q̈ − qfrc_passive(q, q̇): equals
    `mujoco.mj_inverse` with contacts disabled (`rigid_body.inverse_dynamics`)."""
    return rigid_body.inverse_dynamics(ch, q, qvel, qacc)[0]


def _tau(ch: Character, q, qvel, qacc, f):
    """(τ [nv], contact positions [C, 3], kinematics): inverse dynamics less the fluid and
    contact forces, the latter as spatial forces (no contact Jacobian is formed)."""
    tau, kin = rigid_body.inverse_dynamics(ch, q, qvel, qacc)
    tau = tau - fluid.generalized_force(ch, kin, qvel)
    if not ch.n_contacts:
        return tau, jnp.zeros((0, 3), q.dtype), kin
    pos = contact_points(ch, kin)
    return tau - rigid_body.point_forces(ch, kin, pos, ch.contact_body, f), pos, kin


def _contact_velocities(ch: Character, kin: Kinematics, pos, qvel):
    """Velocities [C, 3] of the contact points at `pos` [C, 3] for the dof velocity qvel."""
    if not ch.n_contacts:
        return jnp.zeros((0, 3), qvel.dtype)
    return rigid_body.point_velocities(kin, rigid_body.body_velocities(ch, kin, qvel), pos, ch.contact_body)


def contact_jacobians(ch: Character, kin: Kinematics, pos) -> jax.Array:
    """Translational Jacobians [C, nv, 3] of the contact points at `pos` [C, 3]."""
    return rnea_derivatives.point_jacobians(ch, kin, pos, ch.contact_body)


def step_physics(ch: Character, q, qvel, qacc, f) -> StepPhysics:
    """Inverse dynamics residual at pose q [nq], velocity qvel [nv], acceleration qacc [nv],
    contact forces f [C, 3], with the contact points' Jacobians."""
    tau, pos, kin = _tau(ch, q, qvel, qacc, f)
    return StepPhysics(tau=tau, contact_pos=pos, contact_jac=contact_jacobians(ch, kin, pos), kinematics=kin)


def _features(ch: Character, q, qvel, qacc, f, v_next):
    tau, pos, kin = _tau(ch, q, qvel, qacc, f)
    return tau, pos, _contact_velocities(ch, kin, pos, v_next)


class FeatureDerivatives(NamedTuple):
    """Derivatives of `_features` in q's coordinates and in q̇ (`feature_derivatives`)."""

    tau_q: jax.Array  # [nv, nq]
    tau_qvel: jax.Array  # [nv, nv]
    mass: jax.Array  # [nv, nv] ∂τ/∂q̈ = M(q)
    pos_q: jax.Array  # [C, 3, nq]
    vel_q: jax.Array  # [C, 3, nq] of the contact point velocities J_c(q) v_next


def feature_derivatives(ch: Character, kin: Kinematics, pos, q, qvel, qacc, f, v_next,
                        jac=None) -> FeatureDerivatives:
    """Analytic derivatives of (τ, contact positions, contact velocities) in q, q̇ and q̈ at
    the pose of `kin` (contact points at `pos`, their Jacobians `jac` [C, nv, 3] when
    given): `rnea_derivatives` for the inverse dynamics and the contact forces' J_c(q)ᵀ f,
    `fluid.generalized_force_derivatives` for the plates, taken in the tangent of q and
    turned into q's coordinates."""
    rnea = rnea_derivatives.inverse_dynamics_derivatives(ch, kin, qvel, qacc)
    fluid_t, fluid_qvel = fluid.generalized_force_derivatives(ch, kin, qvel)
    tau_t, tau_qvel = rnea.tau_q - fluid_t, rnea.tau_qvel - fluid_qvel
    if ch.n_contacts:
        if jac is None:
            jac = contact_jacobians(ch, kin, pos)
        tau_t = tau_t - rnea_derivatives.point_force_derivative(ch, kin, jac, f)
        pos_t = jnp.swapaxes(jac, 1, 2)
        vel_t = rnea_derivatives.point_velocity_derivative(ch, kin, jac, v_next)
    else:
        pos_t = vel_t = jnp.zeros((0, 3, ch.nv), q.dtype)
    coords = functools.partial(configuration.to_coordinates, ch, q)
    return FeatureDerivatives(tau_q=coords(tau_t), tau_qvel=tau_qvel, pos_q=coords(pos_t), vel_q=coords(vel_t),
                              mass=rnea.mass)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def step_features(ch: Character, q, qvel, qacc, f, v_next):
    """(τ [nv], contact positions [C, 3], contact point velocities J_cᵀ v_next [C, 3]).

    Same values as `step_physics`, with a custom JVP that exploits the structure: τ is
    linear in q̈ (∂τ/∂q̈ = M(q), by composite rigid bodies) and in f (∂τ/∂f = −J_cᵀ), the
    point velocities are linear in v_next, and the derivatives in q and q̇ are analytic
    (`feature_derivatives`: Carpentier–Mansard's RNEA derivatives, no direction pushed
    through the pass). All are formed once per call and applied to every tangent by
    products, whatever the number of tangents the caller asks for."""
    return _features(ch, q, qvel, qacc, f, v_next)


def _step_features_jvp(ch, primals, tangents):
    """Tangents of arguments that do not depend on the differentiated input arrive as
    symbolic zeros and cost nothing: the T = 1 control step (q and q̇ fixed) pays for M(q)
    only, the optimiser's windows for everything."""
    from jax.custom_derivatives import SymbolicZero

    q, qvel, qacc, f, v_next = primals
    dq, dqvel, dqacc, df, dv_next = tangents
    active = [not isinstance(t, SymbolicZero) for t in tangents]
    tau, pos, kin = _tau(ch, q, qvel, qacc, f)  # primal once
    out = (tau, pos, _contact_velocities(ch, kin, pos, v_next))
    dtau, dpos, dvel = (jnp.zeros_like(o) for o in out)
    # The Jacobians below are formed once and applied to every tangent by a product.
    jac = contact_jacobians(ch, kin, pos) if ch.n_contacts else None
    mass = None
    if active[0] or active[1]:
        der = feature_derivatives(ch, kin, pos, q, qvel, qacc, f, v_next, jac)
        mass = der.mass
        if active[0]:
            dtau, dpos, dvel = dtau + der.tau_q @ dq, dpos + der.pos_q @ dq, dvel + der.vel_q @ dq
        if active[1]:
            dtau = dtau + der.tau_qvel @ dqvel
    if active[2]:
        mass = rnea_derivatives.mass_matrix(ch, kin) if mass is None else mass
        dtau = dtau + mass @ dqacc
    if ch.n_contacts and (active[3] or active[4]):
        if active[3]:
            dtau = dtau - jnp.einsum("cvk,ck->v", jac, df)
        if active[4]:
            dvel = dvel + jnp.einsum("cvk,v->ck", jac, dv_next)
    return out, (dtau, dpos, dvel)


step_features.defjvp(_step_features_jvp, symbolic_zeros=True)
