"""Kinematics and recursive Newton–Euler inverse dynamics of a MuJoCo body tree, in JAX.

The same algorithms as MuJoCo's `mj_kinematics`, `mj_comPos`, `mj_comVel` and `mj_rne`,
for the joints our characters use (free, ball, hinge, slide), written as array operations
over all bodies at once. The recursions over the tree become products with static
0/1 matrices of the tree (velocities and accelerations sum the dofs of a body's chain,
forces sum a body's subtree); only the poses compose level by level (the tree depth,
4 for the biped). MJX's versions are general (every model feature, a `Data` of ~100
fields, a pass per body group); differentiated in the optimiser's window Jacobians they
were most of its run time and compile time. A body-by-body Python loop is no better:
XLA fuses the whole chain of small products into each consumer and recomputes it there
(docs/experiments.md §15). Checked against MuJoCo's C engine (`tests/test_rigid_body.py`,
`tests/test_physics.py`).

Notation (world frame; B bodies with the world as body 0, parent(b) < b; J joint slots
per body, the most joints any body has):
    R_b, x_b      body frame rotation [3, 3] and origin [3]         (xmat, xpos)
    c_b, I_b      centre of mass [3] and rotational inertia about it [3, 3]  (xipos)
    o             the reference point of all spatial vectors: the first body's origin
                  (MuJoCo uses the subtree centre of mass; any point gives the same τ)
    S_j = [a; l]  motion of dof j [6]: angular a, linear l = velocity of the point at o
                  (hinge with axis a through p: [a; (p − o) × a], slide: [0; a]); cdof
    V_b = [ω; v]  body velocity at o [6] = Σ_{j ∈ chain(b)} S_j q̇_j
    A_b           body acceleration at o [6] = A_world + Σ_{j ∈ chain(b)} (Ṡ_j q̇_j + S_j q̈_j),
                  A_world = [0; −g] (gravity as a base acceleration), Ṡ_j = V⁻_j ×ₘ S_j
                  with V⁻_j the velocity before joint j: the parent's plus the body's
                  earlier joints (MuJoCo's cdof_dot)
    F_b           I_b A_b + V_b ×f (I_b V_b), spatial inertia I_b at o; τ_j = S_jᵀ Σ_{c ∈
                  subtree(body j)} F_c + armature_j q̈_j − passive_j(q, q̇)

with V ×ₘ M = [ω × m_a; ω × m_l + v × m_a] and V ×f F = [ω × n + v × f; ω × f] for a
force F = [n; f] (torque at o, force).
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

FREE, BALL, SLIDE, HINGE = (int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_BALL),
                            int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))
NONE = -1  # an empty joint slot


class Kinematics(NamedTuple):
    """Poses at q (field names as in `mjx.Data`, so pose readers take either)."""

    xpos: jax.Array  # [B, 3] body frame origins
    xmat: jax.Array  # [B, 3, 3] body frame rotations
    xipos: jax.Array  # [B, 3] centres of mass
    ximat: jax.Array  # [B, 3, 3] principal inertia frames
    geom_xpos: jax.Array  # [G, 3]
    geom_xmat: jax.Array  # [G, 3, 3]
    cdof: jax.Array  # [nv, 6] S_j: dof motions at the reference point
    reference: jax.Array  # [3] o


def _tendon_name(m: mujoco.MjModel, i: int) -> str:
    return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_TENDON, i) or f"tendon{i}"


def _is_fixed(m: mujoco.MjModel, i: int) -> bool:
    """Tendon i is fixed: a linear combination of joint coordinates, no path in space."""
    wraps = m.wrap_type[m.tendon_adr[i]:m.tendon_adr[i] + m.tendon_num[i]]
    return bool(np.all(wraps == int(mujoco.mjtWrap.mjWRAP_JOINT)))


def tendon_effects(m: mujoco.MjModel, i: int) -> list[str]:
    """What tendon i adds to the dynamics: its stiffness, damping, friction loss, armature,
    limit, actuators, equality constraints (empty: it does nothing)."""
    def nonzero(*fields):
        return any(hasattr(m, f) and bool(np.any(np.asarray(getattr(m, f))[i] != 0)) for f in fields)

    effects = [label for label, fields in (
        ("stiffness", ("tendon_stiffness", "tendon_stiffnesspoly")), ("damping", ("tendon_damping", "tendon_dampingpoly")),
        ("friction loss", ("tendon_frictionloss",)), ("armature", ("tendon_armature",)), ("limit", ("tendon_limited",)),
    ) if nonzero(*fields)]
    if np.any((m.actuator_trntype == int(mujoco.mjtTrn.mjTRN_TENDON)) & (m.actuator_trnid[:, 0] == i)):
        effects.append("actuator")
    if np.any((m.eq_type == int(mujoco.mjtEq.mjEQ_TENDON)) & ((m.eq_obj1id == i) | (m.eq_obj2id == i))):
        effects.append("equality constraint")
    return effects


def _idle(m: mujoco.MjModel, i: int) -> bool:
    return _is_fixed(m, i) and not tendon_effects(m, i)


def idle_tendons(m: mujoco.MjModel) -> list[str]:
    """The names of the fixed tendons that do nothing (no `tendon_effects`): the inverse
    dynamics may leave them out (`character.load_character` notes them)."""
    return [_tendon_name(m, i) for i in range(m.ntendon) if _idle(m, i)]


def unsupported(m: mujoco.MjModel) -> list[str]:
    """The model features this module does not implement (empty when it covers them).
    Fixed tendons that do nothing are not among them (`idle_tendons`); the others are
    named, with what they do (spatial tendons, even idle ones, are refused)."""
    problems = []
    if m.neq:
        problems.append(f"equality constraints ({m.neq})")
    acting = [(_tendon_name(m, i), ([] if _is_fixed(m, i) else ["spatial"]) + tendon_effects(m, i))
              for i in range(m.ntendon) if not _idle(m, i)]
    if acting:
        problems.append(f"tendons ({len(acting)}): " + ", ".join(f"{name!r} ({', '.join(what)})" for name, what in acting))
    if m.nmocap:
        problems.append(f"mocap bodies ({m.nmocap})")
    if np.any(m.body_gravcomp != 0):
        problems.append("body gravcomp (must be 0)")
    if m.opt.density > 0 or m.opt.viscosity > 0:
        problems.append("MuJoCo's own fluid model (option density, viscosity; use the spec's "
                        "fluid_geoms and medium_density)")
    for j in range(m.njnt):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        if int(m.jnt_type[j]) in (FREE, BALL) and m.jnt_stiffness[j] != 0:
            problems.append(f"stiffness on the free or ball joint {name!r} (hinge and slide only)")
        if int(m.jnt_type[j]) == FREE and (m.body_jntnum[m.jnt_bodyid[j]] != 1 or m.body_parentid[m.jnt_bodyid[j]] != 0):
            problems.append(f"free joint {name!r} not alone on a child of the world")
    return problems


@dataclasses.dataclass(frozen=True)
class Tree:
    """Static tables of the body tree (NumPy), from the MuJoCo model."""

    parent: np.ndarray  # [B]
    levels: tuple[np.ndarray, ...]  # bodies at depth 1, 2, ...
    slot_type: np.ndarray  # [B, J] joint type per slot (NONE when empty)
    slot_qadr: np.ndarray  # [B, J] qpos address (0 when empty)
    slot_axis: np.ndarray  # [B, J, 3] joint axis, body frame
    slot_pos: np.ndarray  # [B, J, 3] joint anchor, body frame
    slot_qpos0: np.ndarray  # [B, J]
    cdof_row: np.ndarray  # [nv] row of dof j in the stacked candidate motions (see kinematics)
    chain: np.ndarray  # [B, nv] dof j moves body b
    subtree: np.ndarray  # [B, B] body c is in the subtree of body b
    before: np.ndarray  # [nv, nv] dof k moves the frame in which dof j acts (V⁻_j)

    @staticmethod
    @functools.lru_cache(maxsize=32)  # once per model, not at every trace
    def of(m: mujoco.MjModel) -> Tree:
        nb, nv = m.nbody, m.nv
        slots = max([int(n) for n in m.body_jntnum] + [1])
        shape = (nb, slots)
        slot_type, slot_qadr = np.full(shape, NONE), np.zeros(shape, np.int32)
        slot_axis, slot_pos, slot_qpos0 = np.zeros(shape + (3,)), np.zeros(shape + (3,)), np.zeros(shape)
        depth = np.zeros(nb, np.int32)
        chain = np.zeros((nb, nv), bool)
        before = np.zeros((nv, nv), bool)
        cdof_row = np.zeros(nv, np.int32)
        # candidate motions, stacked: hinge [B·J], slide [B·J], rotations [B·J·3], translations [3]
        hinge0, slide0, rot0, trans0 = 0, nb * slots, 2 * nb * slots, 5 * nb * slots
        for b in range(1, nb):
            p = int(m.body_parentid[b])
            depth[b] = depth[p] + 1
            chain[b] = chain[p]
            for k in range(int(m.body_jntnum[b])):
                j = int(m.body_jntadr[b]) + k
                t, qa, da = int(m.jnt_type[j]), int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
                slot_type[b, k], slot_qadr[b, k] = t, qa
                slot_axis[b, k], slot_pos[b, k], slot_qpos0[b, k] = m.jnt_axis[j], m.jnt_pos[j], m.qpos0[qa]
                n = {FREE: 6, BALL: 3}.get(t, 1)
                dofs = np.arange(da, da + n)
                groups = [dofs[:3], dofs[3:]] if t == FREE else [dofs]
                for g in groups:  # V⁻: the chain so far (a free joint's rotations follow its translations)
                    before[np.ix_(g, np.flatnonzero(chain[b]))] = True
                    chain[b, g] = True
                if t == FREE:
                    cdof_row[dofs[:3]] = trans0 + np.arange(3)
                if t in (FREE, BALL):
                    cdof_row[dofs[-3:]] = rot0 + 3 * (b * slots + k) + np.arange(3)
                else:
                    cdof_row[da] = (hinge0 if t == HINGE else slide0) + b * slots + k
        subtree = np.zeros((nb, nb), bool)
        for c in range(nb):
            b = c
            while True:
                subtree[b, c] = True
                if b == 0:
                    break
                b = int(m.body_parentid[b])
        subtree[0] = False  # the world takes no part in τ
        return Tree(parent=np.asarray(m.body_parentid, np.int32),
                    levels=tuple(np.flatnonzero(depth == d) for d in range(1, int(depth.max()) + 1)),
                    slot_type=slot_type, slot_qadr=slot_qadr, slot_axis=slot_axis, slot_pos=slot_pos,
                    slot_qpos0=slot_qpos0, cdof_row=cdof_row, chain=chain, subtree=subtree, before=before)


def chain_mask(m: mujoco.MjModel) -> np.ndarray:
    """[B, nv] bool: dof j moves body b (its body is b or an ancestor of b)."""
    return Tree.of(m).chain


def _rotate(rot, v):  # [..., 3, 3] @ [..., 3]
    return jnp.einsum("...ij,...j->...i", rot, v)


def _local_frames(tree: Tree, m: mujoco.MjModel, q):
    """Each body's frame in its parent's frame after its joints [B, 3], [B, 4], and per
    joint slot the anchor and axis before the slot's joint moves it [B, J, 3] (same frame).
    MuJoCo's joint rules, applied to every body at once slot by slot."""
    dt = q.dtype
    pos = jnp.asarray(m.body_pos, dt)
    quat = jnp.asarray(m.body_quat, dt)
    identity = jnp.asarray([1.0, 0.0, 0.0, 0.0], dt)
    anchors, axes = [], []
    for k in range(tree.slot_type.shape[1]):
        kind = tree.slot_type[:, k][:, None]
        qa = tree.slot_qadr[:, k]
        rot = quaternion.to_mat(quat)
        axis = _rotate(rot, jnp.asarray(tree.slot_axis[:, k], dt))
        anchor = pos + _rotate(rot, jnp.asarray(tree.slot_pos[:, k], dt))
        angle = q[qa] - tree.slot_qpos0[:, k]
        half = 0.5 * angle[:, None]
        hinge = jnp.concatenate([jnp.cos(half), jnp.sin(half) * tree.slot_axis[:, k]], axis=-1)
        ball = q[np.minimum(qa[:, None] + np.arange(4), m.nq - 1)]
        ball = jnp.where(kind == BALL, ball, identity)
        ball = quaternion.normalize(ball)
        free = q[np.minimum(qa[:, None] + np.arange(7), m.nq - 1)]
        free_quat = jnp.where(kind == FREE, free[:, 3:], identity)
        free_quat = quaternion.normalize(free_quat)
        turned = quaternion.mul(quat, jnp.where(kind == BALL, ball, hinge))
        about_anchor = anchor - _rotate(quaternion.to_mat(turned), jnp.asarray(tree.slot_pos[:, k], dt))
        new_pos = jnp.where(kind == SLIDE, pos + axis * angle[:, None],
                            jnp.where((kind == HINGE) | (kind == BALL), about_anchor, pos))
        new_pos = jnp.where(kind == FREE, free[:, :3], new_pos)
        new_quat = jnp.where((kind == HINGE) | (kind == BALL), turned, quat)
        new_quat = jnp.where(kind == FREE, free_quat, new_quat)
        anchors.append(jnp.where(kind == FREE, free[:, :3], anchor))
        axes.append(axis)
        pos, quat = new_pos, new_quat
    return pos, quat, jnp.stack(anchors, 1), jnp.stack(axes, 1)


def kinematics(ch: Character, q) -> Kinematics:
    """Forward kinematics at pose q [nq] (mj_kinematics, then the dof motions of
    mj_comPos at the reference point)."""
    m = ch.mj_model
    tree = Tree.of(m)
    dt = q.dtype
    local_pos, local_quat, local_anchor, local_axis = _local_frames(tree, m, q)
    # compose with the parents one tree level at a time, appending each level's bodies
    # (`row[b]`: body b's row so far; static gathers, no scatter per tangent under jacfwd)
    xpos = jnp.zeros((1, 3), dt)
    xquat = jnp.asarray([[1.0, 0.0, 0.0, 0.0]], dt)
    row = np.zeros(m.nbody, np.int64)
    for level in tree.levels:
        parent = row[tree.parent[level]]
        row[level] = xpos.shape[0] + np.arange(level.size)
        xpos = jnp.concatenate([xpos, xpos[parent] + _rotate(quaternion.to_mat(xquat[parent]), local_pos[level])])
        xquat = jnp.concatenate([xquat, quaternion.mul(xquat[parent], local_quat[level])])
    xpos, xquat = xpos[row], xquat[row]
    xmat = quaternion.to_mat(xquat)
    parent_mat, parent_pos = xmat[tree.parent], xpos[tree.parent]
    anchor = parent_pos[:, None] + jnp.einsum("bij,bkj->bki", parent_mat, local_anchor)  # [B, J, 3]
    axis = jnp.einsum("bij,bkj->bki", parent_mat, local_axis)
    reference = xpos[1] if m.nbody > 1 else xpos[0]

    lever = anchor - reference
    zeros = jnp.zeros_like(axis)
    hinge = jnp.concatenate([axis, quaternion.cross(lever, axis)], -1).reshape(-1, 6)
    slide = jnp.concatenate([zeros, axis], -1).reshape(-1, 6)
    body_axes = jnp.swapaxes(xmat, -1, -2)[:, None]  # [B, 1, 3 (k), 3]: column k of R_b
    rot = jnp.concatenate([jnp.broadcast_to(body_axes, lever.shape[:2] + (3, 3)),
                           quaternion.cross(lever[:, :, None], body_axes)], -1).reshape(-1, 6)
    trans = jnp.concatenate([jnp.zeros((3, 3), dt), jnp.eye(3, dtype=dt)], -1)
    cdof = jnp.concatenate([hinge, slide, rot, trans])[tree.cdof_row]

    gbody = m.geom_bodyid
    gmat = quaternion.to_mat(jnp.asarray(m.geom_quat, dt))
    return Kinematics(
        xpos=xpos, xmat=xmat,
        xipos=xpos + _rotate(xmat, jnp.asarray(m.body_ipos, dt)),
        ximat=xmat @ quaternion.to_mat(jnp.asarray(m.body_iquat, dt)),
        geom_xpos=xpos[gbody] + _rotate(xmat[gbody], jnp.asarray(m.geom_pos, dt)),
        geom_xmat=xmat[gbody] @ gmat,
        cdof=cdof, reference=reference,
    )


def point_jacobian(ch: Character, kin: Kinematics, point, body) -> jax.Array:
    """Translational Jacobian [nv, 3] of the world point `point` [3] fixed to `body`
    (mj_jac's jacp, transposed): row j = l_j + a_j × (point − o) on the dofs that move it."""
    mask = jnp.asarray(chain_mask(ch.mj_model))[body]
    rows = kin.cdof[:, 3:] + quaternion.cross(kin.cdof[:, :3], point - kin.reference)
    return jnp.where(mask[:, None], rows, 0.0)


def body_velocities(ch: Character, kin: Kinematics, qvel) -> jax.Array:
    """V_b [B, 6] = Σ_{j ∈ chain(b)} S_j q̇_j, at the reference point."""
    return jnp.asarray(chain_mask(ch.mj_model), qvel.dtype) @ (kin.cdof * qvel[:, None])


def point_velocities(kin: Kinematics, vel, points, bodies) -> jax.Array:
    """Velocities [P, 3] of world points [P, 3] fixed to `bodies` [P] (static) given the
    body velocities `vel` [B, 6]: v + ω × (p − o)."""
    v = vel[np.asarray(bodies)]
    return v[:, 3:] + quaternion.cross(v[:, :3], points - kin.reference)


def point_forces(ch: Character, kin: Kinematics, points, bodies, forces) -> jax.Array:
    """Σ_p J_pᵀ f_p [nv]: the generalized force of world forces `forces` [P, 3] acting at
    `points` [P, 3] fixed to `bodies` [P] (static), as spatial forces [(p − o) × f; f]
    summed over each dof's subtree; no point Jacobian is formed."""
    m = ch.mj_model
    tree = Tree.of(m)
    dt = forces.dtype
    onto = np.zeros((m.nbody, len(bodies)))
    onto[np.asarray(bodies), np.arange(len(bodies))] = 1.0
    spatial = jnp.concatenate([quaternion.cross(points - kin.reference, forces), forces], -1)
    per_body = jnp.asarray(tree.subtree.astype(float) @ onto, dt) @ spatial  # [B, 6]
    return jnp.sum(kin.cdof * per_body[m.dof_bodyid], axis=1)


def _cross_motion(v, s):  # [..., 6] ×ₘ [..., 6]
    return jnp.concatenate([quaternion.cross(v[..., :3], s[..., :3]),
                            quaternion.cross(v[..., :3], s[..., 3:]) + quaternion.cross(v[..., 3:], s[..., :3])], -1)


def _cross_force(v, f):  # [..., 6] ×f [..., 6]
    return jnp.concatenate([quaternion.cross(v[..., :3], f[..., :3]) + quaternion.cross(v[..., 3:], f[..., 3:]),
                            quaternion.cross(v[..., :3], f[..., 3:])], -1)


def _inertia_times(m: mujoco.MjModel, kin: Kinematics, vel):
    """I_b V_b at o for every body [B, 6]: [I_c ω + c × p; p] with p = m (v + ω × c)."""
    c = kin.xipos - kin.reference
    w = vel[:, :3]
    local = jnp.einsum("bji,bj->bi", kin.ximat, w) * m.body_inertia  # principal axes
    momentum = m.body_mass[:, None] * (vel[:, 3:] + quaternion.cross(w, c))
    return jnp.concatenate([_rotate(kin.ximat, local) + quaternion.cross(c, momentum), momentum], -1)


def bias_and_inertia_forces(ch: Character, kin: Kinematics, qvel, qacc) -> jax.Array:
    """RNE [nv]: M(q) q̈ + c(q, q̇) with gravity, or M(q) q̈ alone when qvel is None (at
    rest, no gravity); without armature and passive forces (mj_rne with flg_acc)."""
    m = ch.mj_model
    tree = Tree.of(m)
    dt = qacc.dtype
    chain, subtree = jnp.asarray(tree.chain, dt), jnp.asarray(tree.subtree, dt)
    s = kin.cdof
    acc = chain @ (s * qacc[:, None])
    if qvel is not None:
        sv = s * qvel[:, None]
        before = jnp.asarray(tree.before, dt) @ sv  # V⁻_j [nv, 6]
        acc = acc + chain @ (_cross_motion(before, s) * qvel[:, None])
        acc = acc.at[:, 3:].add(-jnp.asarray(m.opt.gravity, dt))
        vel = chain @ sv  # [B, 6]
        force = _inertia_times(m, kin, acc) + _cross_force(vel, _inertia_times(m, kin, vel))
    else:
        force = _inertia_times(m, kin, acc)
    body_force = (subtree @ force)[m.dof_bodyid]  # [nv, 6]: all the forces the dof carries
    return jnp.sum(s * body_force, axis=1)


def passive_forces(ch: Character, q, qvel) -> jax.Array:
    """Joint springs (hinge, slide) and dampers [nv] (mj_passive without fluid)."""
    m = ch.mj_model
    out = -jnp.asarray(m.dof_damping, qvel.dtype) * qvel
    for j in range(m.njnt):
        if int(m.jnt_type[j]) in (HINGE, SLIDE) and m.jnt_stiffness[j] != 0:
            a, d = int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
            out = out.at[d].add(-m.jnt_stiffness[j] * (q[a] - m.qpos_spring[a]))
    return out


def inverse_dynamics(ch: Character, q, qvel, qacc) -> tuple[jax.Array, Kinematics]:
    """(qfrc_inverse [nv], kinematics at q): M(q) q̈ + c(q, q̇) + armature ⊙ q̈ −
    passive(q, q̇), as `mujoco.mj_inverse` with contacts and constraints disabled."""
    kin = kinematics(ch, q)
    tau = (bias_and_inertia_forces(ch, kin, qvel, qacc)
           + jnp.asarray(ch.mj_model.dof_armature, qacc.dtype) * qacc - passive_forces(ch, q, qvel))
    return tau, kin


def mass_matrix_times(ch: Character, kin: Kinematics, qacc) -> jax.Array:
    """M(q) q̈ [nv] including armature (one RNE pass at rest without gravity)."""
    return (bias_and_inertia_forces(ch, kin, None, qacc)
            + jnp.asarray(ch.mj_model.dof_armature, qacc.dtype) * qacc)
