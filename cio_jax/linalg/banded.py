r"""Block-banded Cholesky factorisation and solves.

Notation and shapes
-------------------
We work with a symmetric positive-definite matrix `A` of `K × K` blocks, each block
of size `n × n` (so `A` is `(K n) × (K n)`), which is *block-banded* with
bandwidth `b`:

    A[k, j] = 0    whenever |k - j| > b.

Here `A[k, j]` denotes the `(k, j)`-th `n × n` block. Because `A` is symmetric,
`A[j, k] = A[k, j]ᵀ`, so only the lower blocks are stored:

    blocks[k, d] = A[k, k - d],    blocks.shape == (K, b + 1, n, n),

for `k = 0, ..., K-1` and offset `d = 0, ..., b`. `d = 0` is the diagonal. Entries
with `k - d < 0` lie outside the matrix; they are ignored (treated as zero).

The Cholesky factor `L` (with `A = L Lᵀ`, `L` block lower-triangular) has the same
lower bandwidth `b` and is stored the same way, `blocks[k, d] = L[k, k - d]`, with
each diagonal block `L[k, k]` lower-triangular.

Right-hand sides / vectors have shape `[K, n]` (one vector) or `[K, n, m]` (`m`
vectors), with `x[k]` the `k`-th block row.

Everything is implemented with `jax.lax.scan` over block rows (or, for `matvec`
and `to_dense`, fully vectorised), so the cost is `O(K b² n³)` for the
factorisation and `O(K b n² m)` for solves, and all functions are jit- and
vmap-compatible. The dense n × n pieces (`dense_cholesky`, `triangular_solve`) are
plain XLA ops too, not LAPACK calls (see `dense_cholesky` for why). Only the static
bandwidth `b` is looped over in Python. The public
functions are wrapped in `jax.jit` (so eager calls compile once per shape rather
than re-tracing the scans on every call); they compose with outer `jit`/`vmap`/`grad`
as usual.
"""

from typing import NamedTuple

import jax
import jax.lax as lax
import jax.numpy as jnp


class BandedMatrix(NamedTuple):
    """Symmetric block-banded matrix `A` stored by its lower blocks:
    `blocks[k, d] = A[k, k-d]`, shape `[K, b+1, n, n]`; `blocks[k, d]` for
    `k-d < 0` must be zero (ignored).
    """

    blocks: jax.Array


class BandedCholesky(NamedTuple):
    """Lower block-banded factor `L` with `A = L Lᵀ`, `blocks[k, d] = L[k, k-d]`,
    shape `[K, b+1, n, n]` (`blocks[k, 0]` lower-triangular).
    """

    blocks: jax.Array


def _mask(blocks: jax.Array) -> jax.Array:
    """Zero out the out-of-matrix blocks `blocks[k, d]` with `k - d < 0`."""
    K, bp1 = blocks.shape[:2]
    valid = jnp.arange(K)[:, None] >= jnp.arange(bp1)[None, :]
    return jnp.where(valid[:, :, None, None], blocks, jnp.zeros((), blocks.dtype))


def _as_matrix_rhs(rhs: jax.Array) -> tuple[jax.Array, bool]:
    """Promote `[K, n]` to `[K, n, 1]`; return whether it was a vector."""
    rhs = jnp.asarray(rhs)
    if rhs.ndim == 2:
        return rhs[..., None], True
    if rhs.ndim == 3:
        return rhs, False
    raise ValueError(f"rhs must have shape [K, n] or [K, n, m], got {rhs.shape}.")


def _common_dtype(l, rhs):
    """(factor blocks, rhs as [K, n, m], whether rhs was a vector), both in one dtype."""
    rhs, is_vector = _as_matrix_rhs(rhs)
    dtype = jnp.result_type(l.blocks, rhs)
    return l.blocks.astype(dtype), rhs.astype(dtype), is_vector


def _shift_up(x: jax.Array, d: int) -> jax.Array:
    """`out[k] = x[k + d]` for `k + d < K`, else zero."""
    if d == 0:
        return x
    d = min(d, x.shape[0])
    pad = jnp.zeros((d,) + x.shape[1:], x.dtype)
    return jnp.concatenate([x[d:], pad], axis=0)


def _shift_down(x: jax.Array, d: int) -> jax.Array:
    """`out[k] = x[k - d]` for `k - d >= 0`, else zero."""
    if d == 0:
        return x
    d = min(d, x.shape[0])
    pad = jnp.zeros((d,) + x.shape[1:], x.dtype)
    return jnp.concatenate([pad, x[: x.shape[0] - d]], axis=0)


@jax.jit
def cholesky(a: BandedMatrix) -> BandedCholesky:
    r"""Block-banded Cholesky factorisation `A = L Lᵀ`.

    Row by row (`k = 0, ..., K-1`), first the off-diagonal blocks in increasing
    column order (`d = b, ..., 1`, i.e. columns `k-b, ..., k-1`), then the diagonal:

        L[k, k-d] = (A[k, k-d] − Σ_{e=d+1..b} L[k, k-e] L[k-d, k-e]ᵀ) L[k-d, k-d]^{-T}
        L[k, k]   = chol(A[k, k] − Σ_{e=1..b} L[k, k-e] L[k, k-e]ᵀ)

    The scan carries, of the previous `b` block rows of `L`, their off-diagonal blocks
    and the inverses of their diagonal blocks (so `L[k, k-d]` is a product,
    `acc L[k-d, k-d]⁻ᵀ`, and each diagonal block is factored and inverted once, by matrix
    products: `_cholesky_and_inverse`), initialised with zero off-diagonal blocks and
    identity inverses; together with the zeroed
    out-of-matrix blocks of `A` this makes the first `b` rows need no special case
    (their out-of-matrix blocks of `L` come out exactly zero).

    If `A` is not positive definite the result contains NaNs (as for
    `jnp.linalg.cholesky`; the diagonal blocks are factored by `dense_cholesky`).

    **Arguments:**

    - `a`: the `BandedMatrix` `A`, blocks of shape `[K, b+1, n, n]`.

    **Returns:**

    The `BandedCholesky` factor `L`, blocks of shape `[K, b+1, n, n]`.
    """
    blocks = _mask(a.blocks)
    K, bp1, n, _ = blocks.shape
    b = bp1 - 1
    dtype = blocks.dtype
    eye, zero = jnp.eye(n, dtype=dtype), jnp.zeros((n, n), dtype)

    # off[j][e-1] = L[k-1-j, k-1-j-e], inv[j] = L[k-1-j, k-1-j]⁻¹ (j = 0 … b-1, e = 1 … b):
    # tuples of blocks, not stacked arrays, so no row is copied into a stack per step.
    init = (tuple(tuple(zero for _ in range(b)) for _ in range(b)), tuple(eye for _ in range(b)))

    def step(carry, a_row):
        off, inv = carry
        row = [None] * bp1  # row[d] = L[k, k-d]
        for d in range(b, 0, -1):
            acc = a_row[d]
            for e in range(d + 1, bp1):
                acc = acc - row[e] @ off[d - 1][e - d - 1].T  # L[k, k-e] L[k-d, k-e]ᵀ
            row[d] = acc @ inv[d - 1].T
        acc = a_row[0]
        for e in range(1, bp1):
            acc = acc - row[e] @ row[e].T
        row[0], inv_k = _cholesky_and_inverse(acc)
        carry = (((tuple(row[1:]),) + off)[:b], ((inv_k,) + inv)[:b])
        return carry, tuple(row)

    _, rows = lax.scan(step, init, blocks)
    return BandedCholesky(jnp.stack(rows, axis=1))


@jax.jit
def solve_lower(l: BandedCholesky, rhs: jax.Array) -> jax.Array:
    r"""Forward substitution: solve `L y = rhs`.

        y[k] = L[k, k]^{-1} (rhs[k] − Σ_{d=1..b} L[k, k-d] y[k-d])

    computed by a scan over `k` carrying `y[k-1], ..., y[k-b]` (initially zero).

    **Arguments:**

    - `l`: the `BandedCholesky` factor `L`.
    - `rhs`: shape `[K, n]` or `[K, n, m]`.

    **Returns:**

    `y`, of the same shape as `rhs`.
    """
    blocks, rhs, is_vector = _common_dtype(l, rhs)
    b = blocks.shape[1] - 1

    init = jnp.zeros((b,) + rhs.shape[1:], rhs.dtype)  # prev[j] = y[k-1-j]

    def step(prev, inputs):
        l_row, r = inputs
        acc = r
        for d in range(1, b + 1):
            acc = acc - l_row[d] @ prev[d - 1]
        y = triangular_solve(l_row[0], acc)
        new_prev = jnp.concatenate([y[None], prev], axis=0)[:b]
        return new_prev, y

    _, y = lax.scan(step, init, (blocks, rhs))
    return y[..., 0] if is_vector else y


@jax.jit
def solve_upper(l: BandedCholesky, rhs: jax.Array) -> jax.Array:
    r"""Backward substitution: solve `Lᵀ x = rhs`.

    Since `(Lᵀ)[k, k+d] = L[k+d, k]ᵀ`,

        x[k] = L[k, k]^{-T} (rhs[k] − Σ_{d=1..b} L[k+d, k]ᵀ x[k+d])

    computed by a reverse scan over `k` carrying `x[k+1], ..., x[k+b]` (initially
    zero). The blocks `L[k+d, k] = l.blocks[k+d, d]` are passed as scan inputs via
    copies of `l.blocks[:, d]` shifted up by `d` rows (zero-padded at the end).

    **Arguments:**

    - `l`: the `BandedCholesky` factor `L`.
    - `rhs`: shape `[K, n]` or `[K, n, m]`.

    **Returns:**

    `x`, of the same shape as `rhs`.
    """
    blocks, rhs, is_vector = _common_dtype(l, rhs)
    b = blocks.shape[1] - 1

    # below[k, d] = L[k+d, k] (zero when k+d >= K); below[k, 0] = L[k, k].
    below = jnp.stack([_shift_up(blocks[:, d], d) for d in range(b + 1)], axis=1)
    init = jnp.zeros((b,) + rhs.shape[1:], rhs.dtype)  # nxt[j] = x[k+1+j]

    def step(nxt, inputs):
        below_k, r = inputs
        acc = r
        for d in range(1, b + 1):
            acc = acc - below_k[d].T @ nxt[d - 1]
        x = triangular_solve(below_k[0], acc, transpose=True)
        new_nxt = jnp.concatenate([x[None], nxt], axis=0)[:b]
        return new_nxt, x

    _, x = lax.scan(step, init, (below, rhs), reverse=True)
    return x[..., 0] if is_vector else x


@jax.jit
def solve(l: BandedCholesky, rhs: jax.Array) -> jax.Array:
    r"""Solve `A x = rhs` given the factor `L` of `A = L Lᵀ`:
    `x = L^{-T} (L^{-1} rhs)`.

    **Arguments:**

    - `l`: the `BandedCholesky` factor `L`, e.g. from `cholesky(a)`.
    - `rhs`: shape `[K, n]` or `[K, n, m]`.

    **Returns:**

    `x`, of the same shape as `rhs`.
    """
    return solve_upper(l, solve_lower(l, rhs))


@jax.jit
def matvec(a: BandedMatrix, x: jax.Array) -> jax.Array:
    r"""Compute `A x` using the symmetry `A[k, k+d] = A[k+d, k]ᵀ`:

        (A x)[k] = Σ_{d=0..b} A[k, k-d] x[k-d] + Σ_{d=1..b} A[k+d, k]ᵀ x[k+d]

    Fully vectorised over `k` (shifted copies of `x` and of the blocks).

    **Arguments:**

    - `a`: the `BandedMatrix` `A`.
    - `x`: shape `[K, n]` or `[K, n, m]`.

    **Returns:**

    `A x`, of the same shape as `x`.
    """
    x, is_vector = _as_matrix_rhs(x)
    blocks = _mask(a.blocks)
    b = blocks.shape[1] - 1
    out = jnp.einsum("kij,kjm->kim", blocks[:, 0], x)
    for d in range(1, b + 1):
        # lower part: A[k, k-d] x[k-d]
        out = out + jnp.einsum("kij,kjm->kim", blocks[:, d], _shift_down(x, d))
        # upper part: A[k+d, k]ᵀ x[k+d]
        out = out + jnp.einsum(
            "kji,kjm->kim", _shift_up(blocks[:, d], d), _shift_up(x, d)
        )
    return out[..., 0] if is_vector else out


@jax.jit
def to_dense(a: BandedMatrix | BandedCholesky) -> jax.Array:
    """Assemble the dense `[K n, K n]` matrix.

    For a `BandedMatrix` this is the full symmetric `A` (upper blocks are the
    transposes of the stored lower ones); for a `BandedCholesky` it is the
    lower-triangular `L`. Out-of-matrix blocks (`k - d < 0`) are ignored. Intended
    for testing and debugging: the cost is `O(K² n²)` memory.
    """
    blocks = a.blocks
    K, bp1, n, _ = blocks.shape
    symmetric = isinstance(a, BandedMatrix)
    dense = jnp.zeros((K, n, K, n), blocks.dtype)
    for d in range(min(bp1, K)):
        rows = jnp.arange(d, K)
        cols = rows - d
        # Advanced indices on axes 0 and 2 are separated by a slice, so the
        # indexed shape is [len(rows), n, n].
        dense = dense.at[rows, :, cols, :].set(blocks[d:, d])
        if symmetric and d > 0:
            dense = dense.at[cols, :, rows, :].set(jnp.swapaxes(blocks[d:, d], -1, -2))
    return dense.reshape(K * n, K * n)


@jax.jit
def add_diagonal(a: BandedMatrix, mu) -> BandedMatrix:
    """Return `A + mu I` (`mu` a scalar), i.e. add `mu I_n` to every diagonal block."""
    blocks = a.blocks
    n = blocks.shape[-1]
    eye = jnp.eye(n, dtype=blocks.dtype)
    return BandedMatrix(blocks.at[:, 0].add(jnp.asarray(mu, blocks.dtype) * eye))


@jax.jit
def inverse_band(l: BandedCholesky) -> BandedMatrix:
    r"""The band of `Z = A⁻¹` (blocks `Z[k, k-d]`, `d ≤ b`) from the factor `L` of `A`.

    `A⁻¹` is dense, but feedback gains only need its blocks near the diagonal. From
    `Lᵀ Z = L⁻¹` (block lower-triangular, diagonal `L[i, i]⁻¹`) the backward recursion
    (Takahashi's selected inversion) over block rows `i = K-1, …, 0` is

        Z[i, j] = −L[i, i]^{-T} Σ_{k=i+1..i+b} L[k, i]ᵀ Z[k, j]                 (j = i+1 … i+b)
        Z[i, i] =  L[i, i]^{-T} (L[i, i]⁻¹ − Σ_{k=i+1..i+b} L[k, i]ᵀ Z[i, k]ᵀ)

    which only reads `Z` inside the band of the rows below: cost `O(K b² n³)`, like the
    factorisation. The scan carries the `b × b` window `Z[i+1 … i+b, i+1 … i+b]`.

    **Returns:** a `BandedMatrix` holding the band of `A⁻¹` (same storage as `A`).
    """
    blocks = _mask(l.blocks)
    K, bp1, n, _ = blocks.shape
    b = bp1 - 1
    dtype = blocks.dtype
    if b == 0:
        inv = jax.vmap(triangular_inverse)(blocks[:, 0])
        return BandedMatrix(jnp.einsum("kji,kjl->kil", inv, inv)[:, None])
    # below[i, p] = L[i+1+p, i] (zero past the last row)
    padded = jnp.concatenate([blocks, jnp.zeros((b,) + blocks.shape[1:], dtype)], axis=0)
    below = jnp.stack([padded[1 + p: K + 1 + p, 1 + p] for p in range(b)], axis=1)  # [K, b, n, n]

    def step(window, inputs):
        diag, g = inputs  # L[i, i] [n, n], L[i+1+p, i] [b, n, n]
        # U[q] = Z[i, i+1+q] = −L_ii^{-T} Σ_p g[p]ᵀ W[p, q]
        # one triangular inverse per row (L_ii⁻¹, by halves), the rest are products
        inv_diag = triangular_inverse(diag)
        sums = jnp.einsum("pji,pqjk->qik", g, window)
        upper = -jnp.einsum("ji,qjk->qik", inv_diag, sums)
        rhs = inv_diag - jnp.einsum("pji,pkj->ik", g, upper)
        z_ii = inv_diag.T @ rhs
        z_ii = 0.5 * (z_ii + z_ii.T)
        new = jnp.zeros_like(window)
        new = new.at[0, 0].set(z_ii)
        new = new.at[0, 1:].set(upper[: b - 1])
        new = new.at[1:, 0].set(jnp.swapaxes(upper[: b - 1], -1, -2))
        new = new.at[1:, 1:].set(window[: b - 1, : b - 1])
        return new, (z_ii, upper)

    window0 = jnp.zeros((b, b, n, n), dtype)
    _, (diag_z, upper_z) = lax.scan(step, window0, (blocks[:, 0], below), reverse=True)
    # Z[k, k-d] = Z[k-d, k]ᵀ = upper_z[k-d, d-1]ᵀ
    out = [diag_z]
    for d in range(1, b + 1):
        out.append(_shift_down(jnp.swapaxes(upper_z[:, d - 1], -1, -2), d))
    return BandedMatrix(jnp.stack(out, axis=1))


_LEAF = 8  # dense pieces of at most this size are unrolled column by column


def dense_cholesky(a) -> jax.Array:
    """Lower Cholesky factor L of a symmetric positive-definite a [m, m] (a = L Lᵀ), in
    plain XLA ops, recursively by halves (`_cholesky_and_inverse`: each L₂₁ from the
    inverse of its L₁₁; the inverse of the whole factor is dead code here, removed by
    XLA). NaNs where a is not positive definite, as
    for `jnp.linalg.cholesky`.

    Not `jnp.linalg.cholesky`: jaxlib 0.10's batched CPU potrf kernel splits its batch over
    XLA's intra-op thread pool and blocks until it is done, so two such calls at once (two
    host devices factoring their shares of the tasks, `cio_jax/devices.py`, or two batched
    calls in one program) deadlock a 2-thread pool. By halves, the biped's banded
    factorisation (41 blocks of 42 × 42, 16 tasks a device) runs about 1.5× faster than
    with a `fori_loop` over columns."""
    return _cholesky_and_inverse(a)[0]


def _cholesky_and_inverse(a) -> tuple[jax.Array, jax.Array]:
    """(L, L⁻¹) for a symmetric positive-definite a [m, m], by halves:

        L₁₁ = chol(a₁₁),   L₂₁ = a₂₁ L₁₁⁻ᵀ,   L₂₂ = chol(a₂₂ − L₂₁ L₂₁ᵀ),
        (L⁻¹)₂₁ = −L₂₂⁻¹ L₂₁ L₁₁⁻¹

    down to pieces of `_LEAF` columns, unrolled: all matrix products, no loop."""
    m = a.shape[-1]
    if m <= _LEAF:
        cols = []
        for j in range(m):
            col = a[:, j] - sum((cols[k] * cols[k][j] for k in range(j)), jnp.zeros_like(a[:, j]))
            d = jnp.sqrt(col[j])
            cols.append(jnp.where(jnp.arange(m) >= j, col / d, 0.0))
        l = jnp.stack(cols, axis=1)
        return l, triangular_inverse(l)
    h = m // 2
    l11, m11 = _cholesky_and_inverse(a[:h, :h])
    l21 = a[h:, :h] @ m11.T
    l22, m22 = _cholesky_and_inverse(a[h:, h:] - l21 @ l21.T)
    return _lower_from_quarters(l11, l21, l22), _lower_from_quarters(m11, -m22 @ (l21 @ m11), m22)


def triangular_inverse(l) -> jax.Array:
    """L⁻¹ of a lower-triangular L [m, m], by halves ((L⁻¹)₂₁ = −L₂₂⁻¹ L₂₁ L₁₁⁻¹) down to
    `_LEAF` rows of unrolled substitution: matrix products, no loop."""
    m = l.shape[-1]
    if m <= _LEAF:
        eye = jnp.eye(m, dtype=l.dtype)
        rows = []
        for i in range(m):
            r = eye[i] - sum((l[i, k] * rows[k] for k in range(i)), jnp.zeros(m, l.dtype))
            rows.append(r / l[i, i])
        return jnp.stack(rows, axis=0)
    h = m // 2
    m11, m22 = triangular_inverse(l[:h, :h]), triangular_inverse(l[h:, h:])
    return _lower_from_quarters(m11, -m22 @ (l[h:, :h] @ m11), m22)


def _lower_from_quarters(q11, q21, q22) -> jax.Array:
    top = jnp.concatenate([q11, jnp.zeros((q11.shape[0], q22.shape[1]), q11.dtype)], axis=1)
    return jnp.concatenate([top, jnp.concatenate([q21, q22], axis=1)], axis=0)


def triangular_solve(l, b, transpose: bool = False) -> jax.Array:
    """x = L⁻¹ b (or L⁻ᵀ b with `transpose`) for a lower-triangular L [m, m], b [m] or
    [m, k]: substitution row by row in plain XLA ops (`lax.fori_loop`; not LAPACK's trsm,
    for the reason given in `dense_cholesky`). x starts at 0 and is filled in order, so
    `row @ x` only sums the entries already solved. (Blocked by halves as in
    `dense_cholesky`, the solve measured 1.4× slower on the biped's blocks and compiled
    longer.)"""
    m = l.shape[-1]

    def row(k, x):
        i = m - 1 - k if transpose else k
        coeffs = l[:, i] if transpose else l[i]
        return x.at[i].set((b[i] - coeffs @ x) / l[i, i])

    return jax.lax.fori_loop(0, m, row, jnp.zeros_like(b))


def spd_solve(a, b) -> jax.Array:
    """x = a⁻¹ b for a symmetric positive-definite a [m, m], b [m, k]: `dense_cholesky`
    and two `triangular_solve`s, all plain XLA ops (not `jnp.linalg.solve`, see there)."""
    l = dense_cholesky(a)
    return triangular_solve(l, triangular_solve(l, b), transpose=True)
