"""One pass of noisy policy regression (optax), with the proximal term on θ.

Samples i = (task, t) of the optimised trajectories, with the sensor noise ε frozen for
the pass: input s_i + ε_i, target a_i + a_s,i ε_i. `epochs` sweeps of minibatch SGD, each
over a fresh random permutation of all M samples (⌊M / B⌋ minibatches of size B), on

    L(θ) = α/2 · mean_i ‖(a_i + a_s,i ε_i) − π_θ(s_i + ε_i; γ_i)‖² + η/2 ‖θ − θ̄‖²

with fresh hidden-layer noise γ_i (std σ_γ) per minibatch and θ̄ the weights at the start of
the pass. Only the network is trained; the normaliser stays fixed.

With a replay `pool` (the noisy samples of earlier passes, `outer.replay`: what the network
learned of goals the trajectories have left behind under `outer.goal_sweep`), every
minibatch of B current samples is joined by B drawn uniformly from the pool's valid rows,
and the mean runs over all 2B (the pool's half weighs 0 while it is empty).

METHOD says "a single pass" per outer step, but the paper's totals (about 200 outer
iterations, about 10000 network epochs) are 50 epochs per outer step; `epochs` sets it
(default 20: on a trained swimmer's samples one pass at learning rate 1e-3 raised the
noiseless error 0.37 → 0.63, 10 passes at 1e-4 lowered it to 0.28, 50 to 0.22).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from cio_jax import policy as policy_lib


@dataclasses.dataclass(frozen=True)
class RegressionConfig:
    learning_rate: float = 1e-4  # 1e-3 jitters a 3×250 net: one pass raised the error (README)
    batch_size: int = 64
    epochs: int = 20  # sweeps over all samples per outer step (noise ε frozen across them)

    def validate(self) -> "RegressionConfig":
        if not self.learning_rate > 0:
            raise ValueError(f"regression.learning_rate: must be > 0, got {self.learning_rate}")
        if not (isinstance(self.batch_size, int) and self.batch_size >= 1):
            raise ValueError(f"regression.batch_size: must be an integer >= 1, got {self.batch_size!r}")
        if not (isinstance(self.epochs, int) and self.epochs >= 1):
            raise ValueError(f"regression.epochs: must be an integer >= 1, got {self.epochs!r}")
        return self


class Samples(NamedTuple):
    inputs: jax.Array  # [M, ds]  s + ε
    targets: jax.Array  # [M, da]  a + a_s ε


def optimizer(config: RegressionConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate)


def noisy_samples(states, actions, noise, gains) -> Samples:
    """s [..., ds], a [..., da], ε [..., ds], a_s [..., da, ds] → flat samples."""
    ds, da = states.shape[-1], actions.shape[-1]
    targets = actions + jnp.einsum("...ij,...j->...i", gains, noise)
    return Samples((states + noise).reshape(-1, ds), targets.reshape(-1, da))


def loss(pconfig: policy_lib.PolicyConfig, net, norm, batch: Samples, hidden_noise, alpha,
         eta=0.0, anchor=None, weights=None) -> jax.Array:
    """The pass's loss on one minibatch; `weights` [B] (None: all 1) weigh its samples'
    squared errors in a weighted mean."""
    pol = policy_lib.Policy(net=net, norm=norm)
    pred = jax.vmap(lambda s, g: policy_lib.apply(pconfig, pol, s, g))(batch.inputs, hidden_noise)
    sq = jnp.sum((batch.targets - pred) ** 2, axis=-1)
    value = 0.5 * alpha * (jnp.mean(sq) if weights is None else jnp.sum(weights * sq) / jnp.sum(weights))
    if anchor is not None:
        sq = sum(jnp.sum((a - b) ** 2) for a, b in zip(jax.tree.leaves(net), jax.tree.leaves(anchor)))
        value = value + 0.5 * eta * sq
    return value


def error(pconfig: policy_lib.PolicyConfig, pol: policy_lib.Policy, samples: Samples) -> jax.Array:
    """Mean squared error ‖target − π(input)‖² of the noiseless network (per sample)."""
    pred = jax.vmap(lambda s: policy_lib.apply(pconfig, pol, s))(samples.inputs)
    return jnp.mean(jnp.sum((samples.targets - pred) ** 2, axis=-1))


class PassResult(NamedTuple):
    policy: policy_lib.Policy
    opt_state: optax.OptState
    loss: jax.Array  # mean minibatch loss over the pass


def regression_pass(pconfig: policy_lib.PolicyConfig, rconfig: RegressionConfig, pol: policy_lib.Policy,
                    opt_state, samples: Samples, key, alpha, eta, pool: Samples | None = None,
                    pool_rows=None) -> PassResult:
    """`rconfig.epochs` epochs of minibatch SGD over `samples` (jit-able; sizes static),
    each minibatch joined by as many drawn from the first `pool_rows` (traced) rows of
    `pool` [P, ...] when given."""
    m = samples.inputs.shape[0]
    batch = min(rconfig.batch_size, m)
    n_batches = m // batch
    k_perm, k_noise = jax.random.split(key)
    perm_keys = jax.random.split(k_perm, rconfig.epochs)
    perm = jax.vmap(lambda k: jax.random.permutation(k, m)[: n_batches * batch])(perm_keys)
    perm = perm.reshape(rconfig.epochs * n_batches, batch)
    opt = optimizer(rconfig)
    anchor = pol.net
    dtype = pol.norm.a_mean.dtype
    grad_fn = jax.value_and_grad(loss, argnums=1)

    weights = pool_idx = None
    if pool is not None:
        # the pool's rows per minibatch: uniform over its valid rows (a key apart, so the
        # permutations and noise are those of the pass without a pool); indexed in place,
        # so the pool is never copied
        pool_idx = jax.random.randint(jax.random.fold_in(key, 1), perm.shape, 0, jnp.maximum(pool_rows, 1))
        weights = jnp.concatenate([jnp.ones(batch, dtype), jnp.full((batch,), pool_rows > 0, dtype)])

    def step(carry, inputs):
        net, state = carry
        idx, j, k = inputs
        mb = jax.tree.map(lambda a: a[idx], samples)
        gamma = policy_lib.sample_hidden_noise(pconfig, k, (batch,), dtype)
        if pool is not None:
            mb = Samples(*(jnp.concatenate([c, p[j]]) for c, p in zip(mb, pool)))
            gamma = jnp.concatenate([gamma, policy_lib.sample_hidden_noise(pconfig, jax.random.fold_in(k, 1),
                                                                           (batch,), dtype)])
        value, grads = grad_fn(pconfig, net, pol.norm, mb, gamma, alpha, eta, anchor, weights)
        updates, state = opt.update(grads, state, net)
        return (optax.apply_updates(net, updates), state), value

    keys = jax.random.split(k_noise, rconfig.epochs * n_batches)
    (net, opt_state), values = jax.lax.scan(step, (pol.net, opt_state), (perm, pool_idx, keys))
    return PassResult(policy_lib.Policy(net=net, norm=pol.norm), opt_state, jnp.mean(values))
