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

from cio_jax.model import quaternion
from cio_jax.model.character import Character

_SMALL = 1e-12


def quat_exp(w):
    """Rotation vector [..., 3] → unit quaternion [..., 4] (smooth at 0)."""
    th2 = jnp.sum(w * w, axis=-1, keepdims=True)
    small = th2 < _SMALL
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    c = jnp.where(small, 1.0 - th2 / 8.0, jnp.cos(0.5 * th))
    s = jnp.where(small, 0.5 - th2 / 48.0, jnp.sin(0.5 * th) / th)
    return jnp.concatenate([c, s * w], axis=-1)


def quat_log(q):
    """Unit quaternion [..., 4] → rotation vector [..., 3] of the shortest rotation (smooth at 0)."""
    q = jnp.where(q[..., :1] < 0, -q, q)
    w, v = q[..., :1], q[..., 1:]
    s2 = jnp.sum(v * v, axis=-1, keepdims=True)
    small = s2 < _SMALL
    s = jnp.sqrt(jnp.where(small, 1.0, s2))
    w_safe = jnp.where(small, 1.0, w)
    factor = jnp.where(small, 2.0 / w_safe * (1.0 - s2 / (3.0 * w_safe**2)), 2.0 * jnp.arctan2(s, w) / s)
    return factor * v


@functools.cache
def _pieces(ch: Character) -> tuple[tuple[str, int, int, int], ...]:
    """The joints in qpos (= dof) order as (kind, qpos address, dof address, length):
    "linear" runs of position entries (free-joint positions, hinges, slides; neighbours
    merged) and "quaternion" entries (free and ball rotations). Both maps below are one
    concatenation of slices in this order: no scatter, no gather (the former costs one
    scatter per tangent direction under jacfwd, the latter ran many times slower on the
    CPU). Cached per character; used at trace time only."""
    m = ch.mj_model
    pieces: list[list] = []

    def linear(qa, da, n):
        last = pieces[-1] if pieces else None
        if last and last[0] == "linear" and last[1] + last[3] == qa and last[2] + last[3] == da:
            last[3] += n
        else:
            pieces.append(["linear", qa, da, n])

    for j in range(m.njnt):
        t, qa, da = int(m.jnt_type[j]), int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
        if t == 0:  # free: position, then rotation
            linear(qa, da, 3)
            pieces.append(["quaternion", qa + 3, da + 3, 4])
        elif t == 1:
            pieces.append(["quaternion", qa, da, 4])
        else:
            linear(qa, da, 1)
    return tuple(tuple(p) for p in pieces)


def integrate(ch: Character, q, dq):
    """q ⊕ dq: [nq], [nv] → [nq]."""
    out = []
    for kind, qa, da, n in _pieces(ch):
        if kind == "linear":
            out.append(q[qa:qa + n] + dq[da:da + n])
        else:
            out.append(quaternion.mul(q[qa:qa + 4], quat_exp(dq[da:da + 3])))
    return jnp.concatenate(out)


def difference(ch: Character, q1, q2):
    """q2 ⊖ q1: the tangent dq [nv] with integrate(q1, dq) = q2."""
    out = []
    for kind, qa, _, n in _pieces(ch):
        if kind == "linear":
            out.append(q2[qa:qa + n] - q1[qa:qa + n])
        else:
            out.append(quat_log(quaternion.mul(quaternion.conj(q1[qa:qa + 4]), q2[qa:qa + 4])))
    return jnp.concatenate(out)


def _tangent_of_quaternion(quat):
    """[3, 4]: dδ = G dquat, the body-frame rotation vector of a change of the quaternion
    coordinates, (2/|q|²) Im(q* ⊗ dq) (the kinematics normalises q, so the radial part
    does nothing)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    rows = jnp.stack([jnp.stack([-x, w, z, -y]), jnp.stack([-y, -z, w, x]), jnp.stack([-z, y, -x, w])])
    return 2.0 / jnp.sum(quat * quat) * rows


def to_coordinates(ch: Character, q, d_tangent):
    """A derivative in the tangent of q [..., nv] (`integrate`'s δ) as one in q's
    coordinates [..., nq]: d_tangent @ ∂δ/∂q, by the same pieces (no scatter)."""
    out = []
    for kind, qa, da, n in _pieces(ch):
        if kind == "linear":
            out.append(d_tangent[..., da:da + n])
        else:
            out.append(d_tangent[..., da:da + 3] @ _tangent_of_quaternion(q[qa:qa + 4]))
    return jnp.concatenate(out, axis=-1)
