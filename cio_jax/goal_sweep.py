"""Goal sweep: every segment's goal turns slowly during training (ours, beyond the paper).

With N fixed goals the network sees N goal directions and memorises them (README: a
policy that reaches its own trials' goals stops short 10° away from them). The paper's
remedy is more trials (100–200 of them); on two cores we cannot afford them. Instead, from
outer step k₀ on, segment i's goal offset (from its start) turns about its own axis u_i
at ω per outer step,

    o_i(k) = R(u_i, ω · max(k − k₀, 0)) o_i(0),      u_i ⊥ o_i(0), |u_i| = 1   (Rodrigues)

so it stays `distance` away and sweeps a great circle (walkers: u_i = ±z, a circle in
the ground plane; the heading keeps its offset from the travel direction). The warm-started
trajectories follow it, as a continuation in the goal, so over a run the regression sees a
continuum of goal directions instead of N — if the outer step's LM iterations re-converge
a goal that moves ω·|o| per step: on the swimmer they did at 0.5° (0.009 m a step at 1 m),
not at 2° (README). Measured there, it did not make the policy generalise (README), so it
is off by default.

Shapes: N segments; offsets and axes [N, 3]; the angle a scalar (rad).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cio_jax.character import Character


def sweep_axes(ch: Character, key, offset) -> jax.Array:
    """A unit axis [N, 3] perpendicular to each offset [N, 3]: uniformly random about it
    (3D goals), or +z / −z at random (horizontal goals)."""
    n = offset.shape[0]
    if ch.spec.goal_space == "horizontal":
        sign = jnp.where(jax.random.bernoulli(key, 0.5, (n,)), 1.0, -1.0).astype(offset.dtype)
        return jnp.zeros_like(offset).at[:, 2].set(sign)
    v = jax.random.normal(key, offset.shape, offset.dtype)
    o = offset / jnp.linalg.norm(offset, axis=1, keepdims=True)
    v = v - jnp.sum(v * o, axis=1, keepdims=True) * o  # the component perpendicular to o
    return v / jnp.linalg.norm(v, axis=1, keepdims=True)


def rotate(offset, axis, angle) -> jax.Array:
    """Rodrigues' rotation of offsets [N, 3] about unit axes [N, 3] by `angle` (rad)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    cross = jnp.cross(axis, offset)
    along = jnp.sum(axis * offset, axis=1, keepdims=True) * axis
    return c * offset + s * cross + (1.0 - c) * along


def sweep_angle(iteration, degrees_per_step: float, start: int) -> jax.Array:
    """ω · max(k − k₀, 0) in radians at outer step `iteration` (k)."""
    steps = jnp.maximum(jnp.asarray(iteration) - start, 0)
    return jnp.deg2rad(degrees_per_step) * steps
