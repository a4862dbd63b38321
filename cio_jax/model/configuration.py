"""The configuration manifold: positions `q` [nq] and tangent vectors `dq` [nv].

Free and ball joints carry unit quaternions; their tangent is the rotation vector in the
body (local) frame, exactly MuJoCo's convention (`mj_integratePos`,
`mj_differentiatePos`):

    integrate(q, dq):   pos += dq_lin;   quat ← quat ⊗ exp(dq_ang)
    difference(q1, q2): dq with integrate(q1, dq) = q2, i.e. log(quat1⁻¹ ⊗ quat2)

Gauss–Newton updates live in this tangent space, so quaternions stay unit by
construction (no renormalisation that would break derivatives).
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from cio_jax.model.character import Character

_SMALL = 1e-12


def quat_mul(u, v):
    w1, x1, y1, z1 = u[0], u[1], u[2], u[3]
    w2, x2, y2, z2 = v[0], v[1], v[2], v[3]
    return jnp.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def quat_conj(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_exp(w):
    """Rotation vector [3] → unit quaternion [4] (smooth at 0)."""
    th2 = jnp.sum(w * w)
    small = th2 < _SMALL
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    c = jnp.where(small, 1.0 - th2 / 8.0, jnp.cos(0.5 * th))
    s = jnp.where(small, 0.5 - th2 / 48.0, jnp.sin(0.5 * th) / th)
    return jnp.concatenate([c[None], s * w])


def quat_log(q):
    """Unit quaternion [4] → rotation vector [3] of the shortest rotation (smooth at 0)."""
    q = jnp.where(q[0] < 0, -q, q)
    w, v = q[0], q[1:]
    s2 = jnp.sum(v * v)
    small = s2 < _SMALL
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    w_safe = jnp.where(small, 1.0, w)
    factor = jnp.where(small, 2.0 / w_safe * (1.0 - s2 / (3.0 * w_safe**2)), 2.0 * jnp.arctan2(s, w) / s)
    return factor * v


def quat_to_mat(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


@functools.cache
def _tables(ch: Character):
    """Static index tables (cached per character; used at trace time only)."""
    m = ch.mj_model
    quat_joints, lin_q, lin_v = [], [], []
    for j in range(m.njnt):
        t, qa, da = int(m.jnt_type[j]), int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
        if t == 0:
            lin_q.extend(range(qa, qa + 3))
            lin_v.extend(range(da, da + 3))
            quat_joints.append((qa + 3, da + 3))
        elif t == 1:
            quat_joints.append((qa, da))
        else:
            lin_q.append(qa)
            lin_v.append(da)
    return quat_joints, np.asarray(lin_q, np.int32), np.asarray(lin_v, np.int32)


def integrate(ch: Character, q, dq):
    """q ⊕ dq: [nq], [nv] → [nq]."""
    quat_joints, lin_q, lin_v = _tables(ch)
    out = q.at[lin_q].add(dq[lin_v])
    for qa, da in quat_joints:
        out = out.at[qa:qa + 4].set(quat_mul(q[qa:qa + 4], quat_exp(dq[da:da + 3])))
    return out


def difference(ch: Character, q1, q2):
    """q2 ⊖ q1: the tangent dq [nv] with integrate(q1, dq) = q2."""
    quat_joints, lin_q, lin_v = _tables(ch)
    dq = jnp.zeros(ch.nv, dtype=q1.dtype).at[lin_v].set(q2[lin_q] - q1[lin_q])
    for qa, da in quat_joints:
        dq = dq.at[da:da + 3].set(quat_log(quat_mul(quat_conj(q1[qa:qa + 4]), q2[qa:qa + 4])))
    return dq
