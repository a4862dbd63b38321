"""Trajectories of one task: X = [q^0 f^0 r^0 … q^T f^T r^T].

Shapes (S = T + 1 steps, C contact points, nr memory units):
    q: [S, nq]   poses (root position, root quaternion, joint angles)
    f: [S, C, 3] ground contact forces, world frame, N
    r: [S, nr]   recurrent memory (nr = 0 allowed)

Velocity is a per-step difference in the tangent space, v^t = (q^{t+1} ⊖ q^t) / Δt
([T, nv]); acceleration at step t is (v^t − v^{t−1}) / Δt. This is exactly MuJoCo's
semi-implicit Euler step, so a trajectory with zero physics residual is one MuJoCo
could integrate.

A *step* is the same pytree without the leading axis; its tangent is the flat vector
[dq (nv), df (3C), dr (nr)] of size `tangent_size`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cio_jax.model import configuration
from cio_jax.model.character import Character


class Trajectory(NamedTuple):
    q: jax.Array
    f: jax.Array
    r: jax.Array


def tangent_size(ch: Character, n_memory: int) -> int:
    return ch.nv + 3 * ch.n_contacts + n_memory


def standing(ch: Character, q_init, horizon: int, n_memory: int = 0) -> Trajectory:
    """The trivial initialisation: hold `q_init` [nq] for T = `horizon` steps, no forces."""
    steps = horizon + 1
    q_init = jnp.asarray(q_init)
    return Trajectory(
        q=jnp.broadcast_to(q_init, (steps, ch.nq)),
        f=jnp.zeros((steps, ch.n_contacts, 3), q_init.dtype),
        r=jnp.zeros((steps, n_memory), q_init.dtype),
    )


def retract(ch: Character, step: Trajectory, delta) -> Trajectory:
    """step ⊕ delta for one step; `delta` [tangent_size]."""
    nv, nc = ch.nv, 3 * ch.n_contacts
    return Trajectory(
        q=configuration.integrate(ch, step.q, delta[:nv]),
        f=step.f + delta[nv:nv + nc].reshape(step.f.shape),
        r=step.r + delta[nv + nc:],
    )


def velocities(ch: Character, q) -> jax.Array:
    """v^t = (q^{t+1} ⊖ q^t) / Δt for t = 0..T−1: [S, nq] → [T, nv]."""
    diff = jax.vmap(lambda a, b: configuration.difference(ch, a, b))
    return diff(q[:-1], q[1:]) / ch.dt
