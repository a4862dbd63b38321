"""Four ways to write the quaternion product and rotation matrix, timed on the CPU: the
component-by-component form of `cio_jax/model/quaternion.py`, a static gather of the
components, an einsum with a constant sign tensor, and slices with one concatenate.

Five products and matrices chained on [20000, 7, 4] float64 quaternions, jitted: the
primal, and jacfwd over 7 directions (one per quaternion of a row, vmapped over rows);
median of 5 calls ended by `block_until_ready` (experiments.md §16).

    python benchmarks/quaternion_forms.py
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def main():
    import jax
    import jax.numpy as jnp

    import cio_jax  # noqa: F401  (XLA flags)
    from cio_jax.model import quaternion

    jax.config.update("jax_enable_x64", True)
    perm = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
    sign = np.array([[1, 1, 1, 1], [-1, 1, -1, 1], [-1, 1, 1, -1], [-1, -1, 1, 1]], np.float64)
    tensor = np.zeros((4, 4, 4))
    for k in range(4):
        for i in range(4):
            tensor[k, i, perm[k, i]] = sign[k, i]
    # (q qᵀ).flat entries and coefficients of the nine entries of R
    index = np.array([[0, 5, 10, 15], [6, 3, 0, 0], [7, 2, 0, 0], [6, 3, 0, 0], [0, 5, 10, 15],
                      [11, 1, 0, 0], [7, 2, 0, 0], [11, 1, 0, 0], [0, 5, 10, 15]])
    coef = np.array([[1, 1, -1, -1], [2, -2, 0, 0], [2, 2, 0, 0], [2, 2, 0, 0], [1, -1, 1, -1],
                     [2, -2, 0, 0], [2, -2, 0, 0], [2, 2, 0, 0], [1, -1, -1, 1]], np.float64)
    mat_map = np.zeros((16, 9))
    for r in range(9):
        for k in range(4):
            mat_map[index[r, k], r] += coef[r, k]

    def gather_mul(u, v):
        return jnp.sum(u[..., :, None] * (v[..., perm] * sign), axis=-2)

    def gather_mat(q):
        outer = (q[..., :, None] * q[..., None, :]).reshape(*q.shape[:-1], 16)
        return jnp.sum(outer[..., index] * coef, axis=-1).reshape(*q.shape[:-1], 3, 3)

    def einsum_mul(u, v):
        return jnp.einsum("...k,kij,...j->...i", u, tensor, v)

    def einsum_mat(q):
        outer = (q[..., :, None] * q[..., None, :]).reshape(*q.shape[:-1], 16)
        return (outer @ mat_map).reshape(*q.shape[:-1], 3, 3)

    def slice_mul(u, v):
        w1, x1, y1, z1 = (u[..., i:i + 1] for i in range(4))
        w2, x2, y2, z2 = (v[..., i:i + 1] for i in range(4))
        return jnp.concatenate([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)

    rng = np.random.default_rng(0)
    u = jnp.asarray(rng.normal(size=(20000, 7, 4)))
    v = jnp.asarray(rng.normal(size=(20000, 7, 4)))

    def median_ms(fn):
        jax.block_until_ready(fn(u, v))
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(u, v))
            times.append(time.perf_counter() - t0)
        return 1e3 * statistics.median(times)

    forms = {"components (kept)": (quaternion.mul, quaternion.to_mat), "gather": (gather_mul, gather_mat),
             "einsum": (einsum_mul, einsum_mat), "slices": (slice_mul, quaternion.to_mat)}
    for name, (mul, mat) in forms.items():
        def chain(a, b, mul=mul, mat=mat):
            x = a
            for _ in range(5):
                x = mul(x, b)
                x = x + mat(x)[..., 0, :].sum(-1, keepdims=True)
            return x

        primal = jax.jit(chain)
        tangent = jax.jit(jax.vmap(lambda a, b, chain=chain: jax.jacfwd(
            lambda t: chain(a + t[:, None] * jnp.ones(4), b))(jnp.zeros(7))))
        print(f"{name:18s} primal {median_ms(primal):8.2f} ms   jacfwd {median_ms(tangent):8.2f} ms", flush=True)


if __name__ == "__main__":
    main()
