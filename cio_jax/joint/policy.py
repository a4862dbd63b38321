"""The policy π_θ: s [ds] → a [da], a tanh MLP (Flax).

    x₀ = (s − μ_s) / σ_s
    x_k = tanh(W_k x_{k−1} + b_k) + γ_k,     γ_k ~ N(0, σ_γ² I) during training only
    a   = μ_a + σ_a ⊙ (W_out x_L + b_out)

Inputs and outputs are normalised by fixed statistics of the training data
(`Normalizer`, set once from the first optimised trajectories). Weight matrices are
initialised with spectral radius ρ just above 1 (METHOD.md): the square hidden-to-hidden
matrices by their largest |eigenvalue|, the rectangular input/output ones by their largest
singular value; biases start at 0.

`Policy` is the pytree the rest of the library passes around (network parameters and
normaliser); `PolicyConfig` holds the static sizes.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.checks import at_least, non_negative, positive


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    hidden: int = 250  # units per hidden layer
    layers: int = 3  # hidden layers
    hidden_noise: float = 1e-2  # σ_γ
    spectral_radius: float = 1.05
    std_floor: float = 0.05  # smallest σ of the normaliser (units of s and a)

    def validate(self) -> PolicyConfig:
        at_least("policy.hidden", self.hidden, 1)
        at_least("policy.layers", self.layers, 1)
        non_negative("policy.hidden_noise", self.hidden_noise)
        positive("policy.spectral_radius", self.spectral_radius)
        positive("policy.std_floor", self.std_floor)
        return self


class Normalizer(NamedTuple):
    s_mean: jax.Array  # [ds]
    s_std: jax.Array
    a_mean: jax.Array  # [da]
    a_std: jax.Array


class Policy(NamedTuple):
    net: dict  # Flax parameters of `MLP`
    norm: Normalizer


class MLP(nn.Module):
    hidden: int
    layers: int
    out: int

    @nn.compact
    def __call__(self, x, noise=None):
        for k in range(self.layers):
            x = jnp.tanh(nn.Dense(self.hidden, name=f"hidden_{k}")(x))
            if noise is not None:
                x = x + noise[k]
        return nn.Dense(self.out, name="out")(x)


def _module(config: PolicyConfig, da: int) -> MLP:
    return MLP(hidden=config.hidden, layers=config.layers, out=da)


def _rescale(w: np.ndarray, rho: float) -> np.ndarray:
    if w.shape[0] == w.shape[1]:
        radius = np.max(np.abs(np.linalg.eigvals(w)))
    else:
        radius = np.linalg.norm(w, 2)
    return w * (rho / radius)


def init(config: PolicyConfig, key, ds: int, da: int, norm: Normalizer | None = None,
         dtype=jnp.float32) -> Policy:
    """Random weights with spectral radius `config.spectral_radius` (host-side: uses an
    eigenvalue routine, call outside jit)."""
    config.validate()
    params = _module(config, da).init(key, jnp.zeros((ds,), dtype))["params"]
    params = jax.tree.map(np.asarray, params)
    for layer in params.values():
        layer["kernel"] = _rescale(layer["kernel"], config.spectral_radius)
        layer["bias"] = np.zeros_like(layer["bias"])
    params = jax.tree.map(lambda a: jnp.asarray(a, dtype), params)
    if norm is None:
        norm = Normalizer(jnp.zeros(ds, dtype), jnp.ones(ds, dtype), jnp.zeros(da, dtype), jnp.ones(da, dtype))
    return Policy(net=params, norm=norm)


def normalizer(states, actions, std_floor: float, dtype=jnp.float32) -> Normalizer:
    """Statistics of samples s [..., ds], a [..., da]."""
    s = states.reshape(-1, states.shape[-1]).astype(dtype)
    a = actions.reshape(-1, actions.shape[-1]).astype(dtype)
    return Normalizer(jnp.mean(s, 0), jnp.maximum(jnp.std(s, 0), std_floor),
                      jnp.mean(a, 0), jnp.maximum(jnp.std(a, 0), std_floor))


def sample_hidden_noise(config: PolicyConfig, key, batch_shape=(), dtype=jnp.float32) -> jax.Array:
    """γ [*batch, layers, hidden] ~ N(0, σ_γ²)."""
    return config.hidden_noise * jax.random.normal(key, (*batch_shape, config.layers, config.hidden), dtype)


def apply(config: PolicyConfig, policy: Policy, s, hidden_noise=None) -> jax.Array:
    """a = π_θ(s) for one s [ds] (vmap for batches); `hidden_noise` [layers, hidden] or
    None (execution, and the policy inside the trajectory optimiser)."""
    norm = policy.norm
    da = norm.a_mean.shape[0]
    dtype = norm.a_mean.dtype  # the network's precision (float32 by default)
    x = (s.astype(dtype) - norm.s_mean) / norm.s_std
    y = _module(config, da).apply({"params": policy.net}, x, hidden_noise)
    return (norm.a_mean + norm.a_std * y).astype(s.dtype)


def hidden_kernels(policy: Policy) -> list[jax.Array]:
    """The kernels of the hidden layers, input layer first (for tests and inspection)."""
    return [policy.net[k]["kernel"] for k in sorted(policy.net) if k.startswith("hidden_")]


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def apply_in_optimizer(config: PolicyConfig, policy: Policy, s) -> jax.Array:
    """`apply` (noiseless) with a JVP built for the trajectory optimiser: the solver pushes
    3n window tangents through s(X), but π needs only its input Jacobian ∂π/∂s [da, ds],
    computed once per window with min(ds, da) directions (reverse mode when da < ds) and
    applied to every tangent. Tangents of the weights (not used by the optimiser) fall back to `jax.jvp`."""
    return apply(config, policy, s)


def _apply_in_optimizer_jvp(config, primals, tangents):
    from jax.custom_derivatives import SymbolicZero

    pol, s = primals
    dpol, ds = tangents
    out = apply(config, pol, s)
    dout = jnp.zeros_like(out)
    if not isinstance(ds, SymbolicZero):
        # ∂π/∂s [da, ds] by whichever mode pushes fewer directions through the network
        jacobian = jax.jacrev if out.shape[0] < s.shape[0] else jax.jacfwd
        jac = jacobian(lambda x: apply(config, pol, x))(s)
        dout = dout + jac @ ds
    pol_tangents = jax.tree.leaves(dpol, is_leaf=lambda t: isinstance(t, SymbolicZero))
    if not all(isinstance(t, SymbolicZero) for t in pol_tangents):
        dense = jax.tree.map(lambda t, p: jnp.zeros_like(p) if isinstance(t, SymbolicZero) else t, dpol, pol,
                             is_leaf=lambda t: isinstance(t, SymbolicZero))
        dout = dout + jax.jvp(lambda p: apply(config, p, s), (pol,), (dense,))[1]
    return out, dout


apply_in_optimizer.defjvp(_apply_in_optimizer_jvp, symbolic_zeros=True)
