"""Tests for `cio_jax.banded` against dense numpy/scipy oracles.

Tolerances: everything runs in float64. The random test matrices are well
conditioned (`A = L Lᵀ + shift·I` with a unit-order shift, condition numbers
O(10–100)), and block Cholesky / block substitution are backward stable and perform
the same arithmetic as the dense algorithms up to the order of summation. The
differences to the dense oracles are therefore O(cond · eps) ≈ 1e-14; 1e-10 leaves
a wide margin while still catching any algebraic error (which would be O(1)).
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import scipy.linalg  # noqa: E402

from cio_jax.linalg import banded  # noqa: E402

TOL = dict(rtol=1e-10, atol=1e-10)
SHAPES = [(1, 1, 3), (7, 1, 4), (9, 2, 3), (12, 3, 2), (5, 0, 3), (3, 4, 2)]
#         single row, b=1,     b=2,      b=3,       block-diagonal, b > K-1 (dense)


def _dense_from_lower_blocks(blocks, symmetric):
    """Independent numpy assembly of the dense matrix from lower blocks."""
    K, bp1, n, _ = blocks.shape
    out = np.zeros((K * n, K * n))
    for k in range(K):
        for d in range(bp1):
            j = k - d
            if j < 0:
                continue
            out[k * n : (k + 1) * n, j * n : (j + 1) * n] = blocks[k, d]
            if symmetric and d > 0:
                out[j * n : (j + 1) * n, k * n : (k + 1) * n] = blocks[k, d].T
    return out


def _lower_blocks_from_dense(dense, K, b, n):
    blocks = np.zeros((K, b + 1, n, n))
    for k in range(K):
        for d in range(b + 1):
            j = k - d
            if j >= 0:
                blocks[k, d] = dense[k * n : (k + 1) * n, j * n : (j + 1) * n]
    return blocks


def _random_spd(rng, K, b, n, shift=1.0):
    """Random SPD block-banded `A = L Lᵀ + shift I` with `L` random banded lower."""
    lb = rng.standard_normal((K, b + 1, n, n)) / np.sqrt(n * (b + 1))
    lb[:, 0] = np.tril(lb[:, 0])
    for k in range(K):
        for d in range(b + 1):
            if k - d < 0:
                lb[k, d] = 0.0
    ld = _dense_from_lower_blocks(lb, symmetric=False)
    a_dense = ld @ ld.T + shift * np.eye(K * n)
    return _lower_blocks_from_dense(a_dense, K, b, n), a_dense


@pytest.fixture(params=SHAPES, ids=lambda s: "K{}-b{}-n{}".format(*s))
def problem(request):
    K, b, n = request.param
    rng = np.random.default_rng(hash(request.param) % 2**32)
    a_blocks, a_dense = _random_spd(rng, K, b, n)
    return dict(K=K, b=b, n=n, rng=rng, a=banded.BandedMatrix(jnp.asarray(a_blocks)),
                a_blocks=a_blocks, a_dense=a_dense)


def test_to_dense_matrix(problem):
    np.testing.assert_allclose(banded.to_dense(problem["a"]), problem["a_dense"], **TOL)


def test_cholesky_matches_dense(problem):
    l = banded.cholesky(problem["a"])
    K, b, n = problem["K"], problem["b"], problem["n"]
    assert l.blocks.shape == (K, b + 1, n, n)
    l_ref = np.linalg.cholesky(problem["a_dense"])
    l_dense = np.asarray(banded.to_dense(l))
    np.testing.assert_allclose(l_dense, l_ref, **TOL)
    np.testing.assert_allclose(np.triu(l_dense, 1), 0.0, atol=0)
    np.testing.assert_allclose(
        l_dense, _dense_from_lower_blocks(np.asarray(l.blocks), symmetric=False), atol=0
    )


@pytest.mark.parametrize("m", [None, 3])
def test_solves_match_dense(problem, m):
    K, n = problem["K"], problem["n"]
    shape = (K, n) if m is None else (K, n, m)
    rhs = problem["rng"].standard_normal(shape)
    rhs_flat = rhs.reshape(K * n, -1)
    l = banded.cholesky(problem["a"])
    l_dense = np.asarray(banded.to_dense(l))

    y = banded.solve_lower(l, jnp.asarray(rhs))
    y_ref = scipy.linalg.solve_triangular(l_dense, rhs_flat, lower=True)
    assert y.shape == shape
    np.testing.assert_allclose(np.asarray(y).reshape(K * n, -1), y_ref, **TOL)

    x = banded.solve_upper(l, jnp.asarray(rhs))
    x_ref = scipy.linalg.solve_triangular(l_dense, rhs_flat, lower=True, trans="T")
    assert x.shape == shape
    np.testing.assert_allclose(np.asarray(x).reshape(K * n, -1), x_ref, **TOL)

    s = banded.solve(l, jnp.asarray(rhs))
    s_ref = np.linalg.solve(problem["a_dense"], rhs_flat)
    assert s.shape == shape
    np.testing.assert_allclose(np.asarray(s).reshape(K * n, -1), s_ref, **TOL)


@pytest.mark.parametrize("m", [None, 2])
def test_matvec_matches_dense(problem, m):
    K, n = problem["K"], problem["n"]
    shape = (K, n) if m is None else (K, n, m)
    x = problem["rng"].standard_normal(shape)
    y = banded.matvec(problem["a"], jnp.asarray(x))
    y_ref = problem["a_dense"] @ x.reshape(K * n, -1)
    assert y.shape == shape
    np.testing.assert_allclose(np.asarray(y).reshape(K * n, -1), y_ref, **TOL)


def test_out_of_matrix_blocks_ignored(problem):
    K, b, n = problem["K"], problem["b"], problem["n"]
    garbage = problem["a_blocks"].copy()
    junk = problem["rng"].standard_normal(garbage.shape)
    for k in range(K):
        for d in range(b + 1):
            if k - d < 0:
                garbage[k, d] = junk[k, d]
    a_g = banded.BandedMatrix(jnp.asarray(garbage))
    x = problem["rng"].standard_normal((K, n))
    np.testing.assert_allclose(banded.to_dense(a_g), problem["a_dense"], **TOL)
    np.testing.assert_allclose(
        banded.matvec(a_g, x), banded.matvec(problem["a"], x), **TOL
    )
    np.testing.assert_allclose(
        banded.cholesky(a_g).blocks, banded.cholesky(problem["a"]).blocks, **TOL
    )


def test_add_diagonal():
    rng = np.random.default_rng(0)
    K, b, n, mu = 4, 2, 3, 0.7
    a_blocks, a_dense = _random_spd(rng, K, b, n)
    a2 = banded.add_diagonal(banded.BandedMatrix(jnp.asarray(a_blocks)), mu)
    np.testing.assert_allclose(banded.to_dense(a2), a_dense + mu * np.eye(K * n), **TOL)


def test_jit_and_vmap_match_loop():
    rng = np.random.default_rng(1)
    K, b, n, m, batch = 6, 2, 3, 2, 3
    mats = [_random_spd(rng, K, b, n)[0] for _ in range(batch)]
    a_batch = banded.BandedMatrix(jnp.asarray(np.stack(mats)))
    rhs = jnp.asarray(rng.standard_normal((batch, K, n, m)))
    mus = jnp.asarray([0.0, 0.5, 2.0])

    def f(a, r, mu):
        a = banded.add_diagonal(a, mu)
        l = banded.cholesky(a)
        return (
            l.blocks,
            banded.solve(l, r),
            banded.solve_lower(l, r[..., 0]),
            banded.matvec(a, r),
        )

    batched = jax.jit(jax.vmap(f))(a_batch, rhs, mus)
    jitted = jax.jit(f)
    for i in range(batch):
        a_i = banded.BandedMatrix(a_batch.blocks[i])
        eager = f(a_i, rhs[i], mus[i])
        single = jitted(a_i, rhs[i], mus[i])
        for out_b, out_e, out_j in zip(batched, eager, single):
            np.testing.assert_allclose(out_b[i], out_e, **TOL)
            np.testing.assert_allclose(out_j, out_e, **TOL)


def test_inverse_band_matches_dense_inverse(problem):
    """The band of A⁻¹ (selected inversion) equals the same blocks of the dense inverse."""
    K, b, n = problem["K"], problem["b"], problem["n"]
    z = banded.inverse_band(banded.cholesky(problem["a"]))
    assert z.blocks.shape == (K, b + 1, n, n)
    z_ref = _lower_blocks_from_dense(np.linalg.inv(problem["a_dense"]), K, b, n)
    np.testing.assert_allclose(z.blocks, z_ref, **TOL)


def test_spd_solve_matches_numpy():
    """The LAPACK-free SPD solve (used inside compiled steps) against numpy (1e-10)."""
    rng = np.random.default_rng(5)
    a = rng.standard_normal((9, 9))
    a = a @ a.T + 0.5 * np.eye(9)
    b = rng.standard_normal((9, 4))
    np.testing.assert_allclose(banded.spd_solve(jnp.asarray(a), jnp.asarray(b)), np.linalg.solve(a, b), **TOL)


@pytest.mark.parametrize("m", [5, 8, 13, 42])  # below, at and above the unrolled leaf (8): the halves recursion
def test_dense_cholesky_and_inverses_match_numpy(m):
    """`dense_cholesky`, `triangular_inverse` and the factor-with-inverse the banded
    factorisation carries, against numpy (1e-10; the matrix's condition number is O(10))."""
    rng = np.random.default_rng(m)
    x = rng.standard_normal((m, m))
    a = x @ x.T / m + np.eye(m)
    l_ref = np.linalg.cholesky(a)
    l, l_inv = banded._cholesky_and_inverse(jnp.asarray(a))
    np.testing.assert_allclose(banded.dense_cholesky(jnp.asarray(a)), l_ref, **TOL)
    np.testing.assert_allclose(l, l_ref, **TOL)
    np.testing.assert_allclose(l_inv, np.linalg.inv(l_ref), **TOL)
    np.testing.assert_allclose(banded.triangular_inverse(jnp.asarray(l_ref)), np.linalg.inv(l_ref), **TOL)


def test_banded_cholesky_with_blocks_above_the_leaf():
    """The banded factor at blocks wider than the unrolled leaf (n = 21, b = 2, as the
    biped's band with n = 42), against the dense Cholesky (1e-10)."""
    K, b, n = 5, 2, 21
    rng = np.random.default_rng(11)
    dense = np.zeros((K * n, K * n))
    for k in range(K):
        for j in range(max(0, k - b), k + 1):
            block = 0.1 * rng.standard_normal((n, n))
            dense[k * n:(k + 1) * n, j * n:(j + 1) * n] = block
    dense = dense @ dense.T + np.eye(K * n)
    a = jnp.asarray(_lower_blocks_from_dense(dense, K, 2 * b, n))  # L Lᵀ of a band-b L has band 2b
    l = banded.cholesky(banded.BandedMatrix(a))
    np.testing.assert_allclose(_dense_from_lower_blocks(np.asarray(l.blocks), symmetric=False),
                               np.linalg.cholesky(dense), **TOL)
