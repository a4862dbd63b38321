"""Analytic first derivatives of the inverse dynamics of `rigid_body.py` in q and q̇.

The recursive derivatives of Carpentier & Mansard ("Analytical derivatives of rigid body
dynamics algorithms", RSS 2018; Pinocchio's `computeRNEADerivatives`) in the world-frame
form of `rigid_body.py`: spatial vectors at the reference point o, the recursions over
the tree as products with the static tables of `rigid_body.Tree`, every body and dof at
once. Derivatives in q are with respect to the tangent of `configuration.integrate`
(δ: world translation of a free joint, rotation vector in the body frame for free and
ball joints, the coordinate itself for hinges and slides); `configuration.to_coordinates`
turns them into derivatives in q's coordinates.

Why it is exact (o is held fixed: τ does not depend on the reference point, so neither do
its derivatives). A tangent direction k moves everything it carries rigidly: the motion
S_j of every dof j it moves (`moves[j, k]`: k is on an ancestor body, an earlier joint
slot of j's body, or in the same ball or free-rotation group) changes by S_k ×ₘ S_j, and
so do the body velocities and inertias downstream. With V⁻_k, A⁻_k the velocity and
acceleration before dof k's joint (`Tree.before`) and u_k = S_k ×ₘ V⁻_k, the Jacobi
identity of ×ₘ gives, for every body c that k moves,

    ∂_k V_c = S_k ×ₘ V_c − u_k,
    ∂_k A_c = S_k ×ₘ A_c − S_k ×ₘ A⁻_k − u_k ×ₘ (V_c − V⁻_k),
    ∂_k F_c = S_k ×f F_c − I_c y_k − E_c u_k,   y_k = S_k ×ₘ A⁻_k − u_k ×ₘ V⁻_k,

with E_c = −([V_c]×ₘᵀ I_c + I_c [V_c]×ₘ + H(I_c V_c)), H(h) the matrix of a ↦ −a ×f h.
Since (S_k ×ₘ S_j)ᵀ F = −S_jᵀ (S_k ×f F), the rotation of S_j cancels the S_k ×f part of
the forces below it, and with Ī_b, Ē_b, F̄_b the sums over body b's subtree:

    ∂τ_j/∂δ_k = −S_jᵀ (Ī_b y_k + Ē_b u_k),                       b = body(j), k moves j
              =  S_jᵀ (S_k ×f F̄_b − Ī_b y_k − Ē_b u_k),          b = body(k), j moves body(k) only
    ∂τ_j/∂q̇_k = S_jᵀ (Ī_b z_k + Ē_b S_k),                        b = the deeper of the two bodies

(0 between dofs on different branches), z_k = −S_k ×ₘ (V⁻_k + V⁺_k), V⁺_k the velocity
through dof k's joint group. Passive springs and dampers add their diagonals. Point
forces Σ_p J_pᵀ f_p (contacts, fluid plates) and point velocities J_p v follow from the
same rule applied to J_pj = l_j + a_j × (p − o): ∂_k J_pj = a_k × J_pj where k moves j,
a_j × J_pk where j moves body(k).

Everything here is O(B + nv²) small products per state, no tangent pushed through the
pass; `tests/test_rnea_derivatives.py` checks it against jax.jacfwd and finite
differences on every character.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from cio_jax.model import quaternion
from cio_jax.model.character import Character
from cio_jax.model.rigid_body import BALL, FREE, HINGE, SLIDE, Kinematics, Tree, _cross_force, _cross_motion


@dataclasses.dataclass(frozen=True)
class Tables:
    """Static [nv, nv] masks (row j, column k) of the derivative rules."""

    moves: np.ndarray  # dof k moves S_j (Tree.before, plus the dofs of j's own ball or rotation group)
    lower: np.ndarray  # dof j moves body(k), dof k does not move S_j (the second q rule)
    above: np.ndarray  # dof k moves body(j) (the q̇ rule on body(j))
    below: np.ndarray  # dof j moves body(k) and dof k does not move body(j) (the q̇ rule on body(k))
    stiffness: np.ndarray  # [nv] joint stiffness of hinge and slide dofs (0 elsewhere)
    damping: np.ndarray  # [nv]

    @staticmethod
    @functools.lru_cache(maxsize=32)
    def of(m: mujoco.MjModel) -> Tables:
        tree = Tree.of(m)
        nv = m.nv
        group = np.zeros((nv, nv), bool)
        stiffness = np.zeros(nv)
        for j in range(m.njnt):
            t, da = int(m.jnt_type[j]), int(m.jnt_dofadr[j])
            dofs = np.arange(da, da + {FREE: 6, BALL: 3}.get(t, 1))
            for g in ([dofs[:3], dofs[3:]] if t == FREE else [dofs]):
                group[np.ix_(g, g)] = True
            if t in (HINGE, SLIDE):
                stiffness[da] = m.jnt_stiffness[j]
        moves = tree.before | group
        above = tree.chain[m.dof_bodyid]  # [j, k]: k ∈ chain(body j)
        related = above.T  # [j, k]: j ∈ chain(body k)
        return Tables(moves=moves, lower=related & ~moves, above=above, below=related & ~above,
                      stiffness=stiffness, damping=np.asarray(m.dof_damping, float))


# Products of the small blocks. (Written out as sums over the contracted axis, as the
# quaternion algebra is, they ran 5× faster alone on a batch of 6 × 6 blocks but no faster
# inside the whole derivative pass, which XLA fuses either way.)
def _mm(a, b):  # [..., n, k] @ [..., k, m]
    return a @ b


def _mv(a, v):  # [..., n, k] @ [..., k]
    return jnp.einsum("...nk,...k->...n", a, v)


def _vm(v, a):  # [..., k] @ [..., k, m]: vᵀ a
    return jnp.einsum("...k,...km->...m", v, a)


def _rows_dot(a, b):  # [n, k], [m, k] -> [n, m] = a @ bᵀ
    return a @ b.T


def _skew(a):  # [..., 3] -> [..., 3, 3] with skew(a) b = a × b
    x, y, z = jnp.moveaxis(a, -1, 0)
    zero = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1),
                      jnp.stack([-y, x, zero], -1)], -2)


def _blocks(a, b, c, d):  # [[a, b], [c, d]] of [..., 3, 3] blocks -> [..., 6, 6]
    return jnp.concatenate([jnp.concatenate([a, b], -1), jnp.concatenate([c, d], -1)], -2)


def spatial_inertias(m: mujoco.MjModel, kin: Kinematics) -> jax.Array:
    """I_b [B, 6, 6] at the reference point (world frame): the matrix of
    `rigid_body._inertia_times`, [[I_c − m [c]×², m [c]×], [−m [c]×, m 1]], c = x_ipos − o."""
    dt = kin.xpos.dtype
    c = _skew(kin.xipos - kin.reference)
    mass = jnp.asarray(m.body_mass, dt)[:, None, None]
    rot = jnp.einsum("bij,bj,bkj->bik", kin.ximat, jnp.asarray(m.body_inertia, dt), kin.ximat)
    return _blocks(rot - mass * _mm(c, c), mass * c, -mass * c, mass * jnp.eye(3, dtype=dt))


def _motion_matrix(v):  # [..., 6] -> [V]×ₘ [..., 6, 6]
    w, lin = _skew(v[..., :3]), _skew(v[..., 3:])
    return _blocks(w, jnp.zeros_like(w), lin, w)


def _force_matrix(h):  # H(h) [..., 6, 6]: a ×f h = −H(h) a
    n, f = _skew(h[..., :3]), _skew(h[..., 3:])
    return _blocks(n, f, f, jnp.zeros_like(f))


class Derivatives(NamedTuple):
    """Derivatives of `rigid_body.inverse_dynamics` at one state."""

    tau_q: jax.Array  # [nv, nv] ∂τ/∂δ, δ the tangent of q
    tau_qvel: jax.Array  # [nv, nv] ∂τ/∂q̇
    mass: jax.Array  # [nv, nv] ∂τ/∂q̈ = M(q) with armature


def _composite(m: mujoco.MjModel, kin: Kinematics):
    """(I_b [B, 6, 6], the subtree sums Ī of dof j's body [nv, 6, 6], S_jᵀ Ī [nv, 6])."""
    dt = kin.xpos.dtype
    inertia = spatial_inertias(m, kin)
    i_bar = jnp.einsum("jc,cxy->jxy", jnp.asarray(Tree.of(m).subtree[m.dof_bodyid], dt), inertia)
    return inertia, i_bar, _vm(kin.cdof, i_bar)


def _mass(m: mujoco.MjModel, kin: Kinematics, s_i) -> jax.Array:
    """M_jk = S_jᵀ Ī_b S_k, b the deeper of the two dofs' bodies (composite rigid bodies)."""
    tab = Tables.of(m)
    s = kin.cdof
    full = jnp.where(tab.above, _rows_dot(s_i, s), jnp.where(tab.below, _rows_dot(s, s_i), 0.0))
    return full + jnp.diag(jnp.asarray(m.dof_armature, s.dtype))


def mass_matrix(ch: Character, kin: Kinematics) -> jax.Array:
    """M(q) [nv, nv] with armature, from the subtree inertias (checked against mj_fullM in test_rigid_body.py)."""
    return _mass(ch.mj_model, kin, _composite(ch.mj_model, kin)[2])


def inverse_dynamics_derivatives(ch: Character, kin: Kinematics, qvel, qacc) -> Derivatives:
    """∂τ/∂δ, ∂τ/∂q̇ [nv, nv] of `rigid_body.inverse_dynamics` (RNE with gravity, armature,
    springs and dampers) at the pose of `kin`, δ the tangent of q (module docstring), and
    M(q) from the same subtree inertias."""
    m = ch.mj_model
    tree, tab = Tree.of(m), Tables.of(m)
    dt = qvel.dtype
    chain = jnp.asarray(tree.chain, dt)
    to_dof = jnp.asarray(tree.subtree[m.dof_bodyid], dt)  # [nv, B]: the subtree of dof j's body
    s = kin.cdof
    sv = s * qvel[:, None]
    v_before = jnp.asarray(tree.before, dt) @ sv  # V⁻_k
    v_through = jnp.asarray(tab.moves, dt) @ sv  # V⁺_k
    terms = _cross_motion(v_before, s) * qvel[:, None] + s * qacc[:, None]  # Ṡ q̇ + S q̈
    gravity = jnp.concatenate([jnp.zeros(3, dt), -jnp.asarray(m.opt.gravity, dt)])
    a_before = jnp.asarray(tree.before, dt) @ terms + gravity  # A⁻_k
    vel, acc = chain @ sv, chain @ terms + gravity  # [B, 6]
    inertia, i_bar, s_i = _composite(m, kin)  # i_bar [nv, 6, 6] over the subtree of dof j's body
    momentum = _mv(inertia, vel)
    force = _mv(inertia, acc) + _cross_force(vel, momentum)
    vx = _motion_matrix(vel)
    coriolis = -(_mm(jnp.swapaxes(vx, -1, -2), inertia) + _mm(inertia, vx) + _force_matrix(momentum))  # E_c
    e_bar = jnp.einsum("jc,cxy->jxy", to_dof, coriolis)
    f_bar = to_dof @ force
    u = _cross_motion(s, v_before)
    y = _cross_motion(s, a_before) - _cross_motion(u, v_before)
    z = -_cross_motion(s, v_before + v_through)
    s_e = _vm(s, e_bar)  # S_jᵀ Ē_body(j)

    def on_own(a, b):  # [k, 6]: Ī a_k + Ē b_k of body(k)
        return _mv(i_bar, a) + _mv(e_bar, b)

    d_q_upper = -(_rows_dot(s_i, y) + _rows_dot(s_e, u))
    d_q_lower = _rows_dot(s, _cross_force(s, f_bar) - on_own(y, u))
    d_q = jnp.where(tab.moves, d_q_upper, jnp.where(tab.lower, d_q_lower, 0.0))
    d_v_upper = _rows_dot(s_i, z) + _rows_dot(s_e, s)
    d_v_lower = _rows_dot(s, on_own(z, s))
    d_v = jnp.where(tab.above, d_v_upper, jnp.where(tab.below, d_v_lower, 0.0))
    return Derivatives(tau_q=d_q + jnp.diag(jnp.asarray(tab.stiffness, dt)),
                       tau_qvel=d_v + jnp.diag(jnp.asarray(tab.damping, dt)), mass=_mass(m, kin, s_i))


def point_jacobians(ch: Character, kin: Kinematics, points, bodies) -> jax.Array:
    """Translational Jacobians J_p [P, nv, 3] of world points [P, 3] fixed to `bodies` [P]
    (static): row j = l_j + a_j × (p − o) on the dofs that move the body, else 0."""
    mask = Tree.of(ch.mj_model).chain[np.asarray(bodies)]  # [P, nv]
    rows = kin.cdof[None, :, 3:] + quaternion.cross(kin.cdof[None, :, :3], (points - kin.reference)[:, None])
    return jnp.where(mask[:, :, None], rows, 0.0)


def point_force_derivative(ch: Character, kin: Kinematics, jac, forces) -> jax.Array:
    """∂/∂δ [nv, nv] of Σ_p J_p(q)ᵀ f_p for fixed world forces `forces` [P, 3], `jac` the
    points' `point_jacobians`: a_k · X_j where k moves j, a_j · X_k where j moves body(k),
    X_j = Σ_p J_pj × f_p."""
    tab = Tables.of(ch.mj_model)
    a = kin.cdof[:, :3]
    x = jnp.sum(quaternion.cross(jac, forces[:, None]), axis=0)  # [nv, 3]
    return jnp.where(tab.moves, _rows_dot(x, a), jnp.where(tab.lower, _rows_dot(a, x), 0.0))


def point_velocity_derivative(ch: Character, kin: Kinematics, jac, qvel) -> jax.Array:
    """∂/∂δ [P, 3, nv] of the point velocities J_p(q)ᵀ qvel [P, 3] (`jac`: `point_jacobians`)."""
    tab = Tables.of(ch.mj_model)
    dt = qvel.dtype
    a = kin.cdof[:, :3]
    moved = jnp.einsum("jk,pjx->pkx", jnp.asarray(tab.moves, dt), jac * qvel[:, None])  # Σ_j J_pj q̇_j, j moved by k
    turning = jnp.asarray(tab.lower, dt).T @ (a * qvel[:, None])  # [k, 3]: Σ_j a_j q̇_j, j moving body(k)
    out = quaternion.cross(a[None], moved) + quaternion.cross(turning[None], jac)
    return jnp.swapaxes(out, 1, 2)
