"""Mirror symmetries of a character, acting on the policy's sensory state s and action a.

A mirror plane p ∈ {"x", "y", "z"} of the policy frame is the reflection M = diag(m),
m_p = −1, of the whole scene: character, goal and (for walkers, "y" or "x" only) gravity
stay consistent, so a reflected optimal trajectory is again an optimal trajectory of the
mirrored task when the character's model is itself mirror-symmetric. The regression can
then learn from every mirrored copy of each sample (`augment`) at no optimisation cost.

On the blocks of `observation.py` (G the policy frame, R the root rotation):

    Gᵀ(p − g), Gᵀ v_lin, Gᵀ f_c        → M ·                (true vectors)
    columns j of GᵀR                   → m_j M col_j        (GᵀR → M GᵀR M)
    ω_local                            → det(M) M ω         (a pseudovector)
    hinge angle / rate of joint j      → det(M) σ_j · (its partner j')
    slide coordinate of joint j        → σ_j · (its partner j')
    contact force of point c           → M · (the force at its partner c')
    memory r, ṙ                        → unchanged

Partners are found from the model at its reference pose, in the root's frame: joint j'
has its anchor at M·anchor_j and its axis at σ_j M·axis_j (σ_j = ±1); contact point c'
sits at M·point_c. A model (or reference pose) that is not symmetric under the plane
raises `ValueError` naming the joint or point without a partner.

Every map is a signed permutation, stored as `Mirror(s_index, s_sign, a_index, a_sign)`:
x' = sign · x[index]. `mirror_group` closes the given planes under composition (e.g.
("y", "z") → {M_y, M_z, M_y M_z}: M_y M_z is the half-turn about x).
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np

from cio_jax import observation
from cio_jax.character import Character

PLANES = ("x", "y", "z")
_TOL = 1e-6  # m and unit-axis tolerance of the partner search (MJCF numbers are exact decimals)


class Mirror(NamedTuple):
    s_index: np.ndarray  # [ds] int
    s_sign: np.ndarray  # [ds] ±1
    a_index: np.ndarray  # [da] int
    a_sign: np.ndarray  # [da] ±1


def _reference_frame(ch: Character):
    m = ch.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = ch.reference_qpos
    mujoco.mj_kinematics(m, d)
    return d, d.xpos[ch.root_body].copy(), d.xmat[ch.root_body].reshape(3, 3).copy()


def _partner(points: np.ndarray, target: np.ndarray) -> int | None:
    hit = np.nonzero(np.linalg.norm(points - target, axis=1) < _TOL)[0]
    return int(hit[0]) if hit.size else None


def _joint_map(ch: Character, diag: np.ndarray, ref):
    """(partner, sign) of every non-root joint under M = diag(diag); `ref` = _reference_frame(ch)."""
    m = ch.mj_model
    d, p0, r0 = ref
    root = {int(m.dof_jntid[i]) for i in ch.root_dofs}
    joints = [j for j in range(m.njnt) if j not in root]
    anchor = (d.xanchor[joints] - p0) @ r0  # rows R0ᵀ(x − p0)
    axis = d.xaxis[joints] @ r0
    det = float(np.prod(diag))
    out = {}
    for row, j in enumerate(joints):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        kind = int(m.jnt_type[j])
        if kind not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            raise ValueError(f"mirror: joint {name!r} is neither hinge nor slide; only those can be mirrored")
        candidates = [k for k in range(len(joints))
                      if np.linalg.norm(anchor[k] - diag * anchor[row]) < _TOL
                      and int(m.jnt_type[joints[k]]) == kind]
        found = None
        for k in candidates:
            for sigma in (1.0, -1.0):
                if np.linalg.norm(axis[k] - sigma * diag * axis[row]) < _TOL:
                    found = (joints[k], sigma)
        if found is None:
            raise ValueError(f"mirror: joint {name!r} has no mirror partner (anchor and axis reflected) "
                             f"at the reference pose; the model is not symmetric under this plane")
        partner, sigma = found
        sign = sigma * (det if kind == mujoco.mjtJoint.mjJNT_HINGE else 1.0)
        if m.jnt_limited[j] and not np.allclose(np.sort(sign * m.jnt_range[j]), m.jnt_range[partner]):
            raise ValueError(f"mirror: joint {name!r} range {m.jnt_range[j].tolist()} does not mirror its "
                             f"partner's {m.jnt_range[partner].tolist()}")
        for field, arr in (("stiffness", m.jnt_stiffness), ("damping", m.dof_damping[m.jnt_dofadr]),
                           ("armature", m.dof_armature[m.jnt_dofadr])):
            if not np.isclose(arr[j], arr[partner]):
                raise ValueError(f"mirror: joint {name!r} {field} {arr[j]} differs from its partner's {arr[partner]}")
        out[j] = (partner, sign)
    actuated = set(ch.actuated_dofs.tolist())
    for j, (jp, _) in out.items():
        if (int(m.jnt_dofadr[j]) in actuated) != (int(m.jnt_dofadr[jp]) in actuated):
            raise ValueError(f"mirror: joint {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)!r} and its "
                             f"partner differ in being actuated")
    return out


def _contact_map(ch: Character, diag: np.ndarray, ref) -> np.ndarray:
    d, p0, r0 = ref
    world = d.xpos[ch.contact_body] + np.einsum("cij,cj->ci", d.xmat[ch.contact_body].reshape(-1, 3, 3),
                                                 ch.contact_local_pos)
    local = (world - p0) @ r0
    out = np.zeros(ch.n_contacts, np.int64)
    for c in range(ch.n_contacts):
        k = _partner(local, diag * local[c])
        if k is None:
            raise ValueError(f"mirror: contact point {ch.contact_names[c]!r} has no mirror partner at the "
                             f"reference pose; the model is not symmetric under this plane")
        out[c] = k
    return out


def _check_geoms(ch: Character, diag: np.ndarray, ref) -> None:
    """Mass and fluid plates sit on geoms: each needs a partner of the same type and size at
    its reflected centre (reference pose, root frame)."""
    m = ch.mj_model
    d, p0, r0 = ref
    local = (d.geom_xpos - p0) @ r0
    for g in range(m.ngeom):
        if m.geom_bodyid[g] == 0:
            continue  # the world's geoms (the ground) are not the character
        k = [h for h in range(m.ngeom) if m.geom_bodyid[h] != 0
             and np.linalg.norm(local[h] - diag * local[g]) < _TOL
             and m.geom_type[h] == m.geom_type[g] and np.allclose(m.geom_size[h], m.geom_size[g])]
        if not k:
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"#{g}"
            raise ValueError(f"mirror: geom {name!r} has no mirror partner (same type and size at its "
                             f"reflected centre); the model is not symmetric under this plane")


def _diag(planes) -> np.ndarray:
    diag = np.ones(3)
    for p in planes:
        diag[PLANES.index(p)] *= -1.0
    return diag


def validate_planes(ch: Character, planes) -> tuple[str, ...]:
    planes = tuple(planes)
    for p in planes:
        if p not in PLANES:
            raise ValueError(f"mirror: unknown plane {p!r}; allowed planes are {list(PLANES)}")
    if len(set(planes)) != len(planes):
        raise ValueError(f"mirror: repeated plane in {list(planes)}")
    if ch.spec.goal_space == "horizontal" and set(planes) - {"y"}:
        raise ValueError(f"mirror: a walker (goal_space 'horizontal') allows only plane 'y' ('z' flips "
                         f"gravity, 'x' the goal heading), got {list(planes)}")
    return planes


def mirror(ch: Character, planes, n_memory: int) -> Mirror:
    """The signed permutations of s and a for the reflection in all of `planes` at once."""
    planes = validate_planes(ch, planes)
    diag = _diag(planes)
    det = float(np.prod(diag))
    m = ch.mj_model
    ds, da = observation.sizes(ch, n_memory)
    free = observation._free_root(ch)
    dof = int(ch.root_dofs[0])
    nv = ch.nv
    ref = _reference_frame(ch)
    if not np.allclose(ref[2], np.eye(3), atol=_TOL):
        raise ValueError("mirror: the reference pose's root is rotated; the mirror planes are the root's axes "
                         "at the reference pose, which must be the world's (the policy frame's)")
    _check_geoms(ch, diag, ref)
    joints = _joint_map(ch, diag, ref)
    contacts = _contact_map(ch, diag, ref)
    if not np.allclose(reflect_pose(ch, ch.reference_qpos, planes), ch.reference_qpos, atol=_TOL):
        raise ValueError("mirror: the reference pose is not mirror-symmetric (its reflection differs), "
                         "so mirrored samples would start elsewhere")

    def q_slot(j):  # position of joint j's angle in the joints block of s
        a = int(m.jnt_qposadr[j])
        return a if a < free else a - 7

    def velocity_map(offset):
        idx, sign = np.arange(nv) + offset, np.ones(nv)
        idx[dof:dof + 3], sign[dof:dof + 3] = offset + dof + np.arange(3), diag
        idx[dof + 3:dof + 6], sign[dof + 3:dof + 6] = offset + dof + 3 + np.arange(3), det * diag
        for j, (jp, sg) in joints.items():
            idx[int(m.jnt_dofadr[j])] = offset + int(m.jnt_dofadr[jp])
            sign[int(m.jnt_dofadr[j])] = sg
        return idx, sign

    def force_map(offset):
        idx = offset + (3 * contacts[:, None] + np.arange(3)[None, :]).reshape(-1)
        return idx, np.tile(diag, ch.n_contacts)

    nj, nr = ch.nq - 7, n_memory
    s_idx, s_sign = np.arange(ds), np.ones(ds)
    s_sign[0:3] = diag
    s_sign[3:6] = diag[0] * diag
    s_sign[6:9] = diag[1] * diag
    for j, (jp, sg) in joints.items():
        s_idx[9 + q_slot(j)], s_sign[9 + q_slot(j)] = 9 + q_slot(jp), sg
    v0 = 9 + nj + nr
    s_idx[v0:v0 + nv], s_sign[v0:v0 + nv] = velocity_map(v0)
    s_idx[v0 + nv:], s_sign[v0 + nv:] = force_map(v0 + nv)

    a_idx, a_sign = np.arange(da), np.ones(da)
    a_idx[:nv], a_sign[:nv] = velocity_map(0)
    a_idx[nv + nr:], a_sign[nv + nr:] = force_map(nv + nr)
    return Mirror(s_idx, s_sign, a_idx, a_sign)


def mirror_group(ch: Character, planes, n_memory: int) -> tuple[Mirror, ...]:
    """Every non-identity element of the group generated by the reflections in `planes`."""
    planes = validate_planes(ch, planes)
    subsets = [c for r in range(1, len(planes) + 1) for c in itertools.combinations(planes, r)]
    return tuple(mirror(ch, c, n_memory) for c in subsets)


def reflect_pose(ch: Character, q, planes) -> np.ndarray:
    """The world-mirrored pose [nq] of q [nq] (root p → M p, R → M R M, joints to their
    partners): its bodies sit at M times the original positions."""
    diag = _diag(validate_planes(ch, planes))
    det = float(np.prod(diag))
    m = ch.mj_model
    free = observation._free_root(ch)
    q = np.asarray(q, np.float64)
    out = q.copy()
    out[free:free + 3] = diag * q[free:free + 3]
    out[free + 4:free + 7] = det * diag * q[free + 4:free + 7]  # quaternion of M R M: (w, det M v)
    for j, (jp, sg) in _joint_map(ch, diag, _reference_frame(ch)).items():
        out[int(m.jnt_qposadr[jp])] = sg * q[int(m.jnt_qposadr[j])]
    return out


def apply(mir: Mirror, s, a):
    """Mirrored (s [..., ds], a [..., da])."""
    return (s[..., mir.s_index] * jnp.asarray(mir.s_sign, s.dtype),
            a[..., mir.a_index] * jnp.asarray(mir.a_sign, a.dtype))


def augment(group: tuple[Mirror, ...], s, a):
    """s [M, ds], a [M, da] and all their mirrored copies: [(1 + |group|) M, ·]."""
    copies = [(s, a)] + [apply(g, s, a) for g in group]
    return jnp.concatenate([c[0] for c in copies]), jnp.concatenate([c[1] for c in copies])
