"""One regression pass (regression.py) on a fixed problem: a smooth target map."""

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import policy, regression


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


def _two_regions():
    """Current samples with s₀ < 0 and a pool with s₀ > 0 of the same smooth map."""
    rng = np.random.default_rng(2)
    s = rng.normal(size=(512, 4))
    s[:, 0] = np.abs(s[:, 0])
    a = np.sin(2.0 * s[:, :2]) + 0.5 * s[:, 2:3]
    current = regression.Samples(jnp.asarray(s[:256] * [-1, 1, 1, 1]), jnp.asarray(a[:256] * [-1, 1]))
    pool = regression.Samples(jnp.asarray(s[256:]), jnp.asarray(a[256:]))
    return current, pool


def test_empty_replay_pool_is_the_plain_pass():
    """With no valid pool rows the pool's half of every minibatch weighs 0: the same
    network as the pass without a pool (same permutations and noise; 1e-5 relative: float32
    round-off of a weighted mean against a mean, compounded over 16 Adam steps)."""
    current, pool = _two_regions()
    cfg = policy.PolicyConfig(hidden=16, layers=2)
    rcfg = regression.RegressionConfig(learning_rate=3e-3, batch_size=32, epochs=2)
    pol = policy.init(cfg, jax.random.PRNGKey(0), 4, 2, policy.normalizer(*current, 0.05))
    opt = regression.optimizer(rcfg).init(pol.net)
    plain = regression.regression_pass(cfg, rcfg, pol, opt, current, jax.random.PRNGKey(3), 10.0, 1e-2)
    empty = regression.regression_pass(cfg, rcfg, pol, opt, current, jax.random.PRNGKey(3), 10.0, 1e-2,
                                       pool, jnp.asarray(0))
    for x, y in zip(jax.tree.leaves(plain.policy.net), jax.tree.leaves(empty.policy.net)):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-5, atol=1e-7)


def test_replay_pool_is_learned():
    """A pass that replays a pool of samples from another region of input space fits that
    region far better than the pass on the current samples alone, and still fits the
    current ones (within 2× of the plain pass's error: half of each minibatch is theirs)."""
    current, pool = _two_regions()
    cfg = policy.PolicyConfig(hidden=32, layers=2)
    rcfg = regression.RegressionConfig(learning_rate=3e-3, batch_size=32, epochs=20)
    both = regression.Samples(*(jnp.concatenate([c, p]) for c, p in zip(current, pool)))
    pol = policy.init(cfg, jax.random.PRNGKey(0), 4, 2, policy.normalizer(*both, 0.05))
    opt = regression.optimizer(rcfg).init(pol.net)
    plain = regression.regression_pass(cfg, rcfg, pol, opt, current, jax.random.PRNGKey(3), 10.0, 0.0)
    replayed = regression.regression_pass(cfg, rcfg, pol, opt, current, jax.random.PRNGKey(3), 10.0, 0.0,
                                          pool, jnp.asarray(pool.inputs.shape[0]))
    err = lambda res, smp: float(regression.error(cfg, res.policy, smp))  # noqa: E731
    assert err(replayed, pool) < 0.5 * err(plain, pool), (err(replayed, pool), err(plain, pool))
    assert err(replayed, current) < 2.0 * err(plain, current), (err(replayed, current), err(plain, current))
