"""Soft physics of one time step.

With MJX's own contacts disabled, the equations of motion

    M(q) q̈ + c(q, q̇) = τ + J(q)ᵀ f + F_fluid(q, q̇)

give the generalized force the actuators would have to supply:

    τ = mjx.inverse(q, q̇, q̈) − Σ_c J_c(q)ᵀ f_c − F_fluid      [nv]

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
from mujoco import mjx

# MJX's public API has no per-stage entry points: the inverse dynamics here needs the
# kinematics, the mass matrix and the passive forces stage by stage, so it calls the
# stage modules of `mjx._src` directly. Pinned: mujoco-mjx 3.17.0 (pyproject.toml);
# a MuJoCo upgrade re-checks them against `mj_inverse` (tests/test_physics.py).
from mujoco.mjx._src import passive as mjx_passive
from mujoco.mjx._src import smooth as mjx_smooth

from cio_jax.model import configuration, fluid
from cio_jax.model.character import Character


class StepPhysics(NamedTuple):
    tau: jax.Array  # [nv] generalized force left for the actuators (root part = violation)
    contact_pos: jax.Array  # [C, 3] world positions of the contact points
    contact_jac: jax.Array  # [C, nv, 3] their translational Jacobians
    data: mjx.Data  # kinematics of q


def forward_kinematics(ch: Character, q) -> mjx.Data:
    """Body and geom poses, and the com-based frames (`cdof`, `subtree_com`) that
    `mjx.jac` needs."""
    d = mjx.make_data(ch.mjx_model).replace(qpos=q)
    return mjx_smooth.com_pos(ch.mjx_model, mjx_smooth.kinematics(ch.mjx_model, d))


def root_pose(ch: Character, q) -> tuple[jax.Array, jax.Array]:
    """Root body position [3] and rotation matrix [3, 3] at pose q [nq]. A free root joint
    places its body directly (MuJoCo's kinematics: x = q[a : a+3], quaternion q[a+3 : a+7]
    normalised), so no pass over the tree is needed; a planar root takes the forward
    kinematics."""
    m = ch.mj_model
    joint = m.joint(ch.spec.root_joints[0])
    if int(joint.type[0]) == mujoco.mjtJoint.mjJNT_FREE:
        a = int(joint.qposadr[0])
        quat = q[a + 3:a + 7] / jnp.linalg.norm(q[a + 3:a + 7])
        return q[a:a + 3], configuration.quat_to_mat(quat)
    d = forward_kinematics(ch, q)
    return d.xpos[ch.root_body], d.xmat[ch.root_body]


def contact_points(ch: Character, d: mjx.Data) -> jax.Array:
    """World positions [C, 3] of the contact points."""
    body = jnp.asarray(ch.contact_body)
    local = jnp.asarray(ch.contact_local_pos, dtype=d.xpos.dtype)
    return d.xpos[body] + jnp.einsum("cij,cj->ci", d.xmat[body], local)


def inverse_dynamics(ch: Character, q, qvel, qacc) -> mjx.Data:
    """mjx.inverse without contacts, constraints, sensors or the mass-matrix factor:

        qfrc_inverse = RNE(q, q̇, q̈) + armature ⊙ q̈ − qfrc_passive(q, q̇)

    (recursive Newton–Euler with accelerations). Equals `mujoco.mj_inverse` with contacts
    disabled, for models without equality constraints or tendons; about twice as cheap
    to differentiate as `mjx.inverse`, which also builds and factors M."""
    m = ch.mjx_model
    d = mjx.make_data(m).replace(qpos=q, qvel=qvel, qacc=qacc)
    d = mjx_smooth.kinematics(m, d)
    d = mjx_smooth.com_pos(m, d)
    d = mjx_smooth.com_vel(m, d)
    d = mjx_passive.passive(m, d)
    d = mjx_smooth.rne(m, d, flg_acc=True)
    tau = d.qfrc_bias + jnp.asarray(m.dof_armature) * qacc - d.qfrc_passive
    return d.replace(qfrc_inverse=tau)


def step_physics(ch: Character, q, qvel, qacc, f) -> StepPhysics:
    """Inverse dynamics residual at pose q [nq], velocity qvel [nv], acceleration qacc [nv],
    contact forces f [C, 3]."""
    m = ch.mjx_model
    d = inverse_dynamics(ch, q, qvel, qacc)
    tau = d.qfrc_inverse - fluid.generalized_force(ch, d, qvel)
    if ch.n_contacts:
        pos = contact_points(ch, d)
        jac = jax.vmap(lambda p, b: mjx.jac(m, d, p, b)[0])(pos, jnp.asarray(ch.contact_body))
        tau = tau - jnp.einsum("cvk,ck->v", jac, f)
    else:
        pos = jnp.zeros((0, 3), q.dtype)
        jac = jnp.zeros((0, ch.nv, 3), q.dtype)
    return StepPhysics(tau=tau, contact_pos=pos, contact_jac=jac, data=d)


def _features(ch: Character, q, qvel, qacc, f, v_next):
    ph = step_physics(ch, q, qvel, qacc, f)
    point_vel = jnp.einsum("cvk,v->ck", ph.contact_jac, v_next)
    return ph.tau, ph.contact_pos, point_vel


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def step_features(ch: Character, q, qvel, qacc, f, v_next):
    """(τ [nv], contact positions [C, 3], contact point velocities J_cᵀ v_next [C, 3]).

    Same values as `step_physics`, with a custom JVP that exploits the structure: τ is
    linear in q̈ (∂τ/∂q̈ = M(q), from one composite-rigid-body pass) and in f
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
    ph = step_physics(ch, q, qvel, qacc, f)  # primal once: values and J_c
    out = (ph.tau, ph.contact_pos, jnp.einsum("cvk,v->ck", ph.contact_jac, v_next))
    dtau, dpos, dvel = (jnp.zeros_like(o) for o in out)
    if active[0]:
        jac_q = jax.jacfwd(lambda x: _features(ch, x, qvel, qacc, f, v_next))(q)
        dtau, dpos, dvel = dtau + jac_q[0] @ dq, dpos + jac_q[1] @ dq, dvel + jac_q[2] @ dq
    if active[1]:
        dtau = dtau + jax.jacfwd(lambda x: _features(ch, q, x, qacc, f, v_next)[0])(qvel) @ dqvel
    if active[2]:
        m = ch.mjx_model
        d = mjx.make_data(m).replace(qpos=q)
        d = mjx_smooth.com_pos(m, mjx_smooth.kinematics(m, d))
        dtau = dtau + mjx.full_m(m, mjx_smooth.crb(m, d)) @ dqacc
    if ch.n_contacts and active[3]:
        dtau = dtau - jnp.einsum("cvk,ck->v", ph.contact_jac, df)
    if ch.n_contacts and active[4]:
        dvel = dvel + jnp.einsum("cvk,v->ck", ph.contact_jac, dv_next)
    return out, (dtau, dpos, dvel)


step_features.defjvp(_step_features_jvp, symbolic_zeros=True)
