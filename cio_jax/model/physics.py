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

from cio_jax.model import fluid, quaternion, rigid_body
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
    jac = jax.vmap(lambda p, b: rigid_body.point_jacobian(ch, kin, p, b))(pos, jnp.asarray(ch.contact_body))
    return jac.reshape(-1, ch.nv, 3)


def step_physics(ch: Character, q, qvel, qacc, f) -> StepPhysics:
    """Inverse dynamics residual at pose q [nq], velocity qvel [nv], acceleration qacc [nv],
    contact forces f [C, 3], with the contact points' Jacobians."""
    tau, pos, kin = _tau(ch, q, qvel, qacc, f)
    return StepPhysics(tau=tau, contact_pos=pos, contact_jac=contact_jacobians(ch, kin, pos), kinematics=kin)


def _features(ch: Character, q, qvel, qacc, f, v_next):
    tau, pos, kin = _tau(ch, q, qvel, qacc, f)
    return tau, pos, _contact_velocities(ch, kin, pos, v_next)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def step_features(ch: Character, q, qvel, qacc, f, v_next):
    """(τ [nv], contact positions [C, 3], contact point velocities J_cᵀ v_next [C, 3]).

    Same values as `step_physics`, with a custom JVP that exploits the structure: τ is
    linear in q̈ (∂τ/∂q̈ = M(q), applied by one RNE pass at rest) and in f
    (∂τ/∂f = −J_cᵀ), the point velocities are linear in v_next. Only q (nq directions)
    and q̇ (nv directions) are pushed through the recursive Newton–Euler pass, whatever
    the number of tangents the caller asks for: a window Jacobian of 3 poses + forces
    costs 2 nv + 1 directions instead of 3 nv + 3 C."""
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
    if active[0]:
        jac_q = jax.jacfwd(lambda x: _features(ch, x, qvel, qacc, f, v_next))(q)
        dtau, dpos, dvel = dtau + jac_q[0] @ dq, dpos + jac_q[1] @ dq, dvel + jac_q[2] @ dq
    if active[1]:
        dtau = dtau + jax.jacfwd(lambda x: _features(ch, q, x, qacc, f, v_next)[0])(qvel) @ dqvel
    if active[2]:
        dtau = dtau + rigid_body.mass_matrix(ch, kin) @ dqacc
    if ch.n_contacts and (active[3] or active[4]):
        jac = contact_jacobians(ch, kin, pos)
        if active[3]:
            dtau = dtau - jnp.einsum("cvk,ck->v", jac, df)
        if active[4]:
            dvel = dvel + jnp.einsum("cvk,v->ck", jac, dv_next)
    return out, (dtau, dpos, dvel)


step_features.defjvp(_step_features_jvp, symbolic_zeros=True)
