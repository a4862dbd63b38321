"""Sensory state and action (observation.py) on the biped (free root, 8 contacts) and
the swimmer (3D goals, no contacts).

Oracles: invariance under a world yaw rotation + translation applied to the task and the
trajectory together (the goal frame removes it; exact up to rounding, 1e-12);
`decode_action` inverts `act` (1e-12); the sizes formula against the arrays.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.joint import observation
from cio_jax.model import quaternion
from cio_jax.model.trajectory import Trajectory


class _Task:
    def __init__(self, goal, heading, v_prev, f_prev):
        self.goal, self.heading, self.v_prev, self.f_prev = goal, heading, v_prev, f_prev


def _yaw_quat(a):
    return np.array([np.cos(a / 2), 0, 0, np.sin(a / 2)])


def _rotz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _transform(q, a, shift):
    q = np.array(q)
    q[0:3] = _rotz(a) @ q[0:3] + shift
    q[3:7] = np.asarray(quaternion.mul(jnp.asarray(_yaw_quat(a)), jnp.asarray(q[3:7])))
    return q


def _random_poses(ch, rng, joint_noise, turn_noise, steps=3):
    """`steps` poses near the reference (free root first): joints, position and rotation perturbed."""
    q = np.tile(ch.reference_qpos, (steps, 1))
    q[:, 7:] += joint_noise * rng.normal(size=(steps, ch.nq - 7))
    q[:, 0:3] += 0.05 * rng.normal(size=(steps, 3))
    quat = q[:, 3:7] + turn_noise * rng.normal(size=(steps, 4))
    q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    return q


@pytest.fixture(scope="module")
def window(biped):
    rng = np.random.default_rng(0)
    q = _random_poses(biped, rng, joint_noise=0.1, turn_noise=0.05)
    f = rng.normal(size=(3, biped.n_contacts, 3)) * 40.0
    r = rng.normal(size=(3, 2))
    return Trajectory(jnp.asarray(q), jnp.asarray(f), jnp.asarray(r))


def test_sizes(biped, window):
    task = _Task(jnp.array([1.0, 0.5, 0.9]), jnp.asarray(0.3), jnp.zeros(biped.nv), jnp.zeros((biped.n_contacts, 3)))
    s, a = observation.window_state_action(biped, window, task, first=False)
    ds, da = observation.sizes(biped, 2)
    assert s.shape == (ds,) and a.shape == (da,)


@pytest.mark.parametrize("first", [True, False])
def test_goal_frame_invariance(biped, window, first):
    rng = np.random.default_rng(1)
    goal, heading = np.array([1.0, 0.5, 0.9]), 0.3
    v_prev = rng.normal(size=biped.nv)
    f_prev = rng.normal(size=(biped.n_contacts, 3)) * 30
    task = _Task(jnp.asarray(goal), jnp.asarray(heading), jnp.asarray(v_prev), jnp.asarray(f_prev))
    s, a = observation.window_state_action(biped, window, task, first)

    yaw, shift = 1.1, np.array([-2.0, 3.0, 0.0])
    rot = _rotz(yaw)
    q2 = np.stack([_transform(q, yaw, shift) for q in np.asarray(window.q)])
    f2 = np.asarray(window.f) @ rot.T
    v2 = v_prev.copy()
    v2[0:3] = rot @ v_prev[0:3]  # world-frame linear velocity turns; body-frame angular does not
    task2 = _Task(jnp.asarray(rot @ goal + shift), jnp.asarray(heading + yaw), jnp.asarray(v2),
                  jnp.asarray(f_prev @ rot.T))
    moved = Trajectory(jnp.asarray(q2), jnp.asarray(f2), window.r)
    s2, a2 = observation.window_state_action(biped, moved, task2, first)
    np.testing.assert_allclose(s2, s, atol=1e-12)
    np.testing.assert_allclose(a2, a, atol=1e-12)


def test_decode_inverts_act(biped):
    rng = np.random.default_rng(2)
    v = jnp.asarray(rng.normal(size=biped.nv))
    f = jnp.asarray(rng.normal(size=(biped.n_contacts, 3)) * 50)
    r, r_next = jnp.asarray(rng.normal(size=3)), jnp.asarray(rng.normal(size=3))
    heading = jnp.asarray(0.7)
    a = observation.act(biped, v, r, r_next, f, heading)
    d = observation.decode_action(biped, a, heading, 3)
    np.testing.assert_allclose(d.v, v, atol=1e-12)
    np.testing.assert_allclose(d.f, f, atol=1e-10)
    np.testing.assert_allclose(d.r_rate, (r_next - r) / biped.dt, atol=1e-12)


def test_swimmer_decode_inverts_act():
    """The swimmer's goal frame (the world's axes, 3D goals, no contacts): decode ∘ act is
    the identity, 1e-12."""
    from cio_jax.model.character import load_character
    from cio_jax.model.characters import SWIMMER

    swimmer = load_character(SWIMMER)
    rng = np.random.default_rng(4)
    v = jnp.asarray(rng.normal(size=swimmer.nv))
    r, r_next = jnp.asarray(rng.normal(size=2)), jnp.asarray(rng.normal(size=2))
    a = observation.act(swimmer, v, r, r_next, jnp.zeros((0, 3)), jnp.asarray(0.0))
    d = observation.decode_action(swimmer, a, jnp.asarray(0.0), 2)
    np.testing.assert_allclose(d.v, v, atol=1e-12)
    np.testing.assert_allclose(d.r_rate, (r_next - r) / swimmer.dt, atol=1e-12)
