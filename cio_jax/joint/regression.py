"""One pass of noisy policy regression (optax), with the proximal term on θ.

Samples i = (task, t) of the optimised trajectories, with the sensor noise ε frozen for
the pass: input s_i + ε_i, target a_i + a_s,i ε_i. `epochs` sweeps of minibatch SGD, each
over a fresh random permutation of all M samples (⌊M / B⌋ minibatches of size B), on

    L(θ) = α/2 · mean_i ‖(a_i + a_s,i ε_i) − π_θ(s_i + ε_i; γ_i)‖² + η/2 ‖θ − θ̄‖²

with fresh hidden-layer noise γ_i (std σ_γ) per minibatch and θ̄ the weights at the start of
the pass. Only the network is trained; the normaliser stays fixed.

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

from cio_jax.checks import at_least, positive
from cio_jax.joint import policy as policy_lib


@dataclasses.dataclass(frozen=True)
class RegressionConfig:
    learning_rate: float = 1e-4  # 1e-3 jitters a 3×250 net: one pass raised the error (README)
    batch_size: int = 64
    epochs: int = 20  # sweeps over all samples per outer step (noise ε frozen across them)

    def validate(self) -> RegressionConfig:
        positive("regression.learning_rate", self.learning_rate)
        at_least("regression.batch_size", self.batch_size, 1)
        at_least("regression.epochs", self.epochs, 1)
        return self


class Samples(NamedTuple):
    inputs: jax.Array  # [M, ds]  s + ε
    targets: jax.Array  # [M, da]  a + a_s ε


def optimizer(config: RegressionConfig, steps: int | None = None,
              final_learning_rate: float | None = None) -> optax.GradientTransformation:
    """Adam at `config.learning_rate`; with `final_learning_rate`, its step decayed to that
    over `steps` updates (cosine): a fit from scratch (the imitation phase's), not the
    outer step's passes, whose optimiser state carries over from step to step."""
    if final_learning_rate is None:
        return optax.adam(config.learning_rate)
    return optax.adam(optax.cosine_decay_schedule(config.learning_rate, steps,
                                                  alpha=final_learning_rate / config.learning_rate))


def noisy_samples(states, actions, noise, gains) -> Samples:
    """s [..., ds], a [..., da], ε [..., ds], a_s [..., da, ds] → flat samples."""
    ds, da = states.shape[-1], actions.shape[-1]
    targets = actions + jnp.einsum("...ij,...j->...i", gains, noise)
    return Samples((states + noise).reshape(-1, ds), targets.reshape(-1, da))


def loss(pconfig: policy_lib.PolicyConfig, net, norm, batch: Samples, hidden_noise, alpha,
         eta=0.0, anchor=None) -> jax.Array:
    """The pass's loss on one minibatch."""
    pol = policy_lib.Policy(net=net, norm=norm)
    pred = jax.vmap(lambda s, g: policy_lib.apply(pconfig, pol, s, g))(batch.inputs, hidden_noise)
    sq = jnp.sum((batch.targets - pred) ** 2, axis=-1)
    value = 0.5 * alpha * jnp.mean(sq)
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
                    opt_state, samples: Samples, key, alpha, eta,
                    final_learning_rate: float | None = None) -> PassResult:
    """`rconfig.epochs` epochs of minibatch SGD over `samples` (jit-able; sizes and
    `final_learning_rate` static); `opt_state` of `optimizer(rconfig, …, final_learning_rate)`."""
    m = samples.inputs.shape[0]
    batch = min(rconfig.batch_size, m)
    n_batches = m // batch
    k_perm, k_noise = jax.random.split(key)
    perm_keys = jax.random.split(k_perm, rconfig.epochs)
    perm = jax.vmap(lambda k: jax.random.permutation(k, m)[: n_batches * batch])(perm_keys)
    perm = perm.reshape(rconfig.epochs * n_batches, batch)
    opt = optimizer(rconfig, rconfig.epochs * n_batches, final_learning_rate)
    anchor = pol.net
    dtype = pol.norm.a_mean.dtype
    grad_fn = jax.value_and_grad(loss, argnums=1)

    def step(carry, inputs):
        net, state = carry
        idx, k = inputs
        mb = jax.tree.map(lambda a: a[idx], samples)
        gamma = policy_lib.sample_hidden_noise(pconfig, k, (batch,), dtype)
        value, grads = grad_fn(pconfig, net, pol.norm, mb, gamma, alpha, eta, anchor)
        updates, state = opt.update(grads, state, net)
        return (optax.apply_updates(net, updates), state), value

    keys = jax.random.split(k_noise, rconfig.epochs * n_batches)
    (net, opt_state), values = jax.lax.scan(step, (pol.net, opt_state), (perm, keys))
    return PassResult(policy_lib.Policy(net=net, norm=pol.norm), opt_state, jnp.mean(values))
