"""Sensory state s and action a of the policy, in the goal's frame.

METHOD.md: s^t = [q^t, r^t, q̇^{t−1}, f^{t−1}],  a^t = [q̇^t, ṙ^t, f^t].

The goal frame has its origin at the goal, so behaviour does not depend on where the task
sits in the world. Its axes G (`frame`): walkers ("horizontal" goals) R_z(ψ), x along the
goal heading ψ; 3D goals the world's axes (G = I). (The root's own axes for the swimmer,
under which every rotated copy of a state is the same s, measured worse twice and left:
docs/experiments.md §30, §33.) With a free root at position p with rotation R:

    s = [ Gᵀ(p − g) (3),  first two columns of GᵀR (6),  joint angles (nq − 7),  r (nr),
          Gᵀ v_lin, ω_local, joint velocities (nv),  Gᵀ f_c / m g (3C) ]       [ds]
    a = [ Gᵀ v_lin, ω_local, joint velocities (nv),  ṙ (nr),  Gᵀ f_c / m g (3C) ]  [da]

Velocities are MuJoCo's (linear part of a free joint in the world frame, angular part in
the body frame — invariant), so v^t = (q^{t+1} ⊖ q^t)/Δt; forces in units of body weight.
The rotation enters through two columns of a rotation matrix (continuous, no quaternion
sign ambiguity).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cio_jax.model import configuration, quaternion
from cio_jax.model.character import Character

GOAL_OFFSET = slice(0, 3)  # the entries Gᵀ(p − g) of s: where the root is relative to the goal


class Sizes(NamedTuple):
    state: int  # ds
    action: int  # da


def _free_root(ch: Character) -> int:
    m = ch.mj_model
    j = int(m.dof_jntid[ch.root_dofs[0]])
    if m.jnt_type[j] != 0:
        raise NotImplementedError(
            f"character {ch.name!r}: the policy's goal frame needs a free-joint root; "
            f"root_joints={ch.spec.root_joints} are not a free joint")
    return int(m.jnt_qposadr[j])


def sizes(ch: Character, n_memory: int) -> Sizes:
    _free_root(ch)
    nf = 3 * ch.n_contacts
    ds = 3 + 6 + (ch.nq - 7) + n_memory + ch.nv + nf
    da = ch.nv + n_memory + nf
    return Sizes(ds, da)


def frame(ch: Character, heading) -> jax.Array:
    """G [3, 3]: R_z(ψ) of the heading ψ for horizontal goals, the identity for 3D goals."""
    if ch.spec.goal_space != "horizontal":
        return jnp.eye(3, dtype=jnp.result_type(heading, float))
    c, s = jnp.cos(heading), jnp.sin(heading)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def _root_dof(ch: Character) -> int:
    _free_root(ch)
    return int(ch.root_dofs[0])


def _velocity(ch: Character, g, v) -> jax.Array:
    dof = _root_dof(ch)
    return v.at[dof:dof + 3].set(g.T @ v[dof:dof + 3])


def _forces(ch: Character, g, f) -> jax.Array:
    return (f @ g).reshape(-1) / (ch.total_mass * 9.81)  # rows f_cᵀ G = (Gᵀ f_c)ᵀ


def observe(ch: Character, q, r, v_prev, f_prev, goal, heading) -> jax.Array:
    """s [ds] from pose q [nq], memory r [nr], previous velocity [nv] and forces [C, 3]."""
    a = _free_root(ch)
    g = frame(ch, heading).astype(q.dtype)
    pos = g.T @ (q[a:a + 3] - goal)
    rot = g.T @ quaternion.to_mat(q[a + 3:a + 7])
    joints = jnp.concatenate([q[:a], q[a + 7:]])
    return jnp.concatenate([pos, rot[:, :2].T.reshape(-1), joints, r, _velocity(ch, g, v_prev),
                            _forces(ch, g, f_prev)])


def act(ch: Character, v, r, r_next, f, heading) -> jax.Array:
    """a [da] from the velocity v^t [nv], memory r^t → r^{t+1} and forces f^t [C, 3]."""
    g = frame(ch, heading).astype(v.dtype)
    return jnp.concatenate([_velocity(ch, g, v), (r_next - r) / ch.dt, _forces(ch, g, f)])


class Decoded(NamedTuple):
    v: jax.Array  # [nv] world-convention velocity
    r_rate: jax.Array  # [nr]
    f: jax.Array  # [C, 3] world forces, N


def decode_action(ch: Character, a, heading, n_memory: int) -> Decoded:
    """Inverse of `act` (same heading): the action in world conventions."""
    g = frame(ch, heading).astype(a.dtype)
    nv = ch.nv
    dof = _root_dof(ch)
    v = a[:nv]
    v = v.at[dof:dof + 3].set(g @ v[dof:dof + 3])
    f = a[nv + n_memory:].reshape(ch.n_contacts, 3) * (ch.total_mass * 9.81)
    return Decoded(v=v, r_rate=a[nv:nv + n_memory], f=f @ g.T)


def window_state_action(ch: Character, window, task, first: bool):
    """(s^t, a^t) of a window: steps (t−1, t, t+1), or (t, t+1) with the previous
    velocity and forces from the task when `first` (t = 0). `task` carries `goal`,
    `heading`, `v_prev`, `f_prev` (see `coupling.PolicyTask`)."""
    q, f, r = window.q, window.f, window.r
    if first:
        cur, nxt = 0, 1
        v_prev, f_prev = task.v_prev, task.f_prev
    else:
        cur, nxt = 1, 2
        v_prev = configuration.difference(ch, q[0], q[1]) / ch.dt
        f_prev = f[0]
    v = configuration.difference(ch, q[cur], q[nxt]) / ch.dt
    s = observe(ch, q[cur], r[cur], v_prev, f_prev, task.goal, task.heading)
    a = act(ch, v, r[cur], r[nxt], f[cur], task.heading)
    return s, a
