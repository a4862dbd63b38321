"""Quaternions q = (w, x, y, z) [..., 4] (MuJoCo's convention), over any leading axes.

    mul(u, v)   Hamilton product u ⊗ v
    conj(q)     conjugate (the inverse of a unit q)
    to_mat(q)   rotation matrix [..., 3, 3] of a unit q, in MuJoCo's homogeneous form
                (R₀₀ = w² + x² − y² − z², …: `mju_quat2Mat`)
    cross(a, b) cross product of 3-vectors [..., 3]

Written component by component: XLA fuses these elementwise products into one loop. (A
static gather of the components, `v[..., perm]`, traces to fewer ops but ran 25× slower
on the CPU, forward and under jacfwd; an einsum with a constant sign tensor 7× slower.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _components(q):
    return jnp.moveaxis(q, -1, 0)


def mul(u: jax.Array, v: jax.Array) -> jax.Array:
    """u ⊗ v [..., 4]."""
    w1, x1, y1, z1 = _components(u)
    w2, x2, y2, z2 = _components(v)
    return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                      w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                      w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)


def conj(q: jax.Array) -> jax.Array:
    """q* [..., 4] (the inverse of a unit q)."""
    return q * jnp.asarray([1.0, -1.0, -1.0, -1.0], q.dtype)


def normalize(x: jax.Array) -> jax.Array:
    """x [..., k] scaled to unit length along the last axis."""
    return x / jnp.sqrt(jnp.sum(x * x, axis=-1, keepdims=True))


def to_mat(q: jax.Array) -> jax.Array:
    """Rotation matrix [..., 3, 3] of a unit quaternion q [..., 4]."""
    w, x, y, z = _components(q)
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    return jnp.stack([
        jnp.stack([ww + xx - yy - zz, 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), ww - xx + yy - zz, 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), ww - xx - yy + zz], -1)], -2)


def cross(a: jax.Array, b: jax.Array) -> jax.Array:
    """a × b over the last axis [..., 3] (broadcasting; jnp.cross is a nested jit, traced
    again under every vmap)."""
    a0, a1, a2 = _components(a)
    b0, b1, b2 = _components(b)
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)
