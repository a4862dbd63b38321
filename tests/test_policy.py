"""The MLP policy (policy.py): spectral-radius initialisation, normalisation, hidden noise."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.joint import policy


def test_initial_spectral_radius():
    cfg = policy.PolicyConfig(hidden=64, layers=3, spectral_radius=1.05)
    pol = policy.init(cfg, jax.random.PRNGKey(0), ds=20, da=7)
    kernels = policy.hidden_kernels(pol)
    assert [k.shape for k in kernels] == [(20, 64), (64, 64), (64, 64)]
    for k in kernels[1:]:  # square hidden-to-hidden: largest |eigenvalue| (float32: 1e-5)
        np.testing.assert_allclose(np.max(np.abs(np.linalg.eigvals(np.asarray(k, np.float64)))), 1.05, rtol=1e-5)
    # rectangular input and output layers: largest singular value
    np.testing.assert_allclose(np.linalg.norm(np.asarray(kernels[0], np.float64), 2), 1.05, rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(pol.net["out"]["kernel"], np.float64), 2), 1.05, rtol=1e-5)
    assert all(np.all(np.asarray(layer["bias"]) == 0) for layer in pol.net.values())


def test_normalisation_and_noise():
    cfg = policy.PolicyConfig(hidden=16, layers=2, hidden_noise=0.1)
    rng = np.random.default_rng(0)
    s = jnp.asarray(rng.normal(size=(100, 5)) * 3 + 2)
    a = jnp.asarray(rng.normal(size=(100, 4)) * 0.5 - 1)
    norm = policy.normalizer(s, a, std_floor=0.05)
    np.testing.assert_allclose(norm.s_mean, np.mean(np.asarray(s), 0), rtol=1e-5)
    pol = policy.init(cfg, jax.random.PRNGKey(1), 5, 4, norm)
    # zero output layer → the output is the action mean exactly
    zero = jax.tree.map(jnp.zeros_like, pol.net["out"])
    flat = pol._replace(net={**pol.net, "out": zero})
    np.testing.assert_allclose(policy.apply(cfg, flat, s[0]), norm.a_mean, rtol=1e-6)
    out = policy.apply(cfg, pol, s[0])
    assert out.dtype == s.dtype and out.shape == (4,)
    noise = policy.sample_hidden_noise(cfg, jax.random.PRNGKey(2))
    assert noise.shape == (2, 16)
    np.testing.assert_allclose(np.std(np.asarray(policy.sample_hidden_noise(cfg, jax.random.PRNGKey(3), (2000,)))), 0.1, rtol=0.02)
    assert not np.allclose(policy.apply(cfg, pol, s[0], noise), out)
    np.testing.assert_allclose(policy.apply(cfg, pol, s[0], jnp.zeros((2, 16))), out)


@pytest.mark.parametrize("field,value", [("hidden", 0), ("layers", -1), ("hidden_noise", -0.1), ("spectral_radius", 0.0)])
def test_config_errors(field, value):
    import dataclasses
    with pytest.raises(ValueError, match=f"policy.{field}"):
        dataclasses.replace(policy.PolicyConfig(), **{field: value}).validate()


@pytest.mark.parametrize("ds,da", [(5, 3), (3, 5)])  # reverse-mode and forward-mode input Jacobian
def test_optimizer_jvp_matches_autodiff(ds, da):
    """`apply_in_optimizer`'s custom JVP (input Jacobian once, applied to all tangents)
    against plain forward-mode autodiff of `apply`, w.r.t. the input and the weights
    (float32 network: 1e-6)."""
    cfg = policy.PolicyConfig(hidden=16, layers=2)
    pol = policy.init(cfg, jax.random.PRNGKey(0), ds, da)
    s = jnp.asarray(np.random.default_rng(0).normal(size=ds), jnp.float64)
    inner = lambda x: jnp.sin(x) * 2  # noqa: E731  (a chain rule in front)
    ref = jax.jacfwd(lambda x: policy.apply(cfg, pol, inner(x)))(s)
    ours = jax.jacfwd(lambda x: policy.apply_in_optimizer(cfg, pol, inner(x)))(s)
    np.testing.assert_allclose(ours, ref, atol=1e-6)
    g_ref = jax.jacfwd(lambda p: policy.apply(cfg, p, s))(pol)
    g_ours = jax.jacfwd(lambda p: policy.apply_in_optimizer(cfg, p, s))(pol)
    for a, b in zip(jax.tree.leaves(g_ref), jax.tree.leaves(g_ours)):
        np.testing.assert_allclose(a, b, atol=1e-6)
