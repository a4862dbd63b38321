"""One regression pass (regression.py) on a fixed problem: a smooth target map."""

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.joint import policy, regression


def test_pass_lowers_loss():
    rng = np.random.default_rng(0)
    s = jnp.asarray(rng.normal(size=(512, 6)))
    w = rng.normal(size=(6, 3))
    a = jnp.tanh(s @ w) + 0.1 * s[:, :3]
    noise = 0.01 * jnp.asarray(rng.normal(size=s.shape))
    gains = jnp.zeros((512, 3, 6))
    samples = regression.noisy_samples(s, a, noise, gains)
    cfg = policy.PolicyConfig(hidden=32, layers=2)
    rcfg = regression.RegressionConfig(learning_rate=3e-3, batch_size=32)
    pol = policy.init(cfg, jax.random.PRNGKey(0), 6, 3, policy.normalizer(s, a, 0.05))
    opt_state = regression.optimizer(rcfg).init(pol.net)
    step = jax.jit(lambda p, o, k: regression.regression_pass(cfg, rcfg, p, o, samples, k, 10.0, 1e-2))
    before = float(regression.error(cfg, pol, samples))
    errors = []
    for k in range(3):
        res = step(pol, opt_state, jax.random.PRNGKey(k))
        pol, opt_state = res.policy, res.opt_state
        errors.append(float(regression.error(cfg, pol, samples)))
    # one pass = 16 Adam steps; each pass must lower the error on this fixed problem
    assert errors[0] < 0.7 * before, (before, errors)
    assert errors[2] < errors[1] < errors[0], errors
    assert np.isfinite(float(res.loss))


def test_targets_use_gains():
    s = jnp.zeros((2, 3, 4))
    a = jnp.ones((2, 3, 2))
    eps = jnp.ones((2, 3, 4))
    gains = jnp.ones((2, 3, 2, 4)) * 0.5
    smp = regression.noisy_samples(s, a, eps, gains)
    assert smp.inputs.shape == (6, 4) and smp.targets.shape == (6, 2)
    np.testing.assert_allclose(smp.targets, 3.0)  # 1 + 0.5 · 4
    np.testing.assert_allclose(smp.inputs, 1.0)


def test_epochs_equal_repeated_sweeps():
    """`epochs=10` is ten sweeps in one call: its error after one call is far below one
    sweep's (same samples, same start), and an invalid value names the field."""
    rng = np.random.default_rng(1)
    s = jnp.asarray(rng.normal(size=(256, 5)))
    a = jnp.sin(s[:, :2] * 2.0)
    samples = regression.noisy_samples(s, a, jnp.zeros_like(s), jnp.zeros((256, 2, 5)))
    cfg = policy.PolicyConfig(hidden=32, layers=2)
    pol = policy.init(cfg, jax.random.PRNGKey(0), 5, 2, policy.normalizer(s, a, 0.05))
    errors = {}
    for epochs in (1, 10):
        rcfg = regression.RegressionConfig(learning_rate=1e-2, batch_size=32, epochs=epochs)
        res = regression.regression_pass(cfg, rcfg, pol, regression.optimizer(rcfg).init(pol.net), samples,
                                         jax.random.PRNGKey(0), 10.0, 1e-2)
        errors[epochs] = float(regression.error(cfg, res.policy, samples))
    # 80 Adam steps against 8 (measured: 0.79 → 0.19 in float32); half is a loose bound
    assert errors[10] < 0.5 * errors[1], errors
    import pytest
    with pytest.raises(ValueError, match="regression.epochs"):
        regression.RegressionConfig(epochs=0).validate()


def test_a_decayed_step_settles_where_a_constant_one_jitters():
    """`final_learning_rate`: the step decays (cosine) over the pass, so a step too large to
    settle at (3e-2 here) still ends in a fit. Measured: noiseless error 1.2e-4 decayed
    against 7.9e-3 constant (66×); the bar asks for 10×."""
    rng = np.random.default_rng(0)
    s = jnp.asarray(rng.normal(size=(256, 6)))
    a = jnp.tanh(s @ rng.normal(size=(6, 3)))
    samples = regression.Samples(s, a)
    cfg = policy.PolicyConfig(hidden=32, layers=2, hidden_noise=0.0)
    rcfg = regression.RegressionConfig(learning_rate=3e-2, batch_size=32, epochs=100)
    pol = policy.init(cfg, jax.random.PRNGKey(0), 6, 3, policy.normalizer(s, a, 0.05))
    errors = {}
    for final in (None, 1e-4):
        opt_state = regression.optimizer(rcfg, 1, final).init(pol.net)
        out = regression.regression_pass(cfg, rcfg, pol, opt_state, samples, jax.random.PRNGKey(1), 1.0, 0.0, final)
        errors[final] = float(regression.error(cfg, out.policy, samples))
    assert errors[1e-4] < errors[None] / 10, errors
