"""Policy execution (execute.py): the T = 1 optimisation on the biped.

Oracle: MuJoCo's own forward step (C engine, semi-implicit Euler — the same discretisation
as our trajectories) of the biped in free fall with random joint velocities and zero
torques. A "policy" that commands exactly MuJoCo's next velocity and no contact forces
(network output zeroed, action mean = that action) is physically consistent, so the soft
physics has zero residual there and the control step must land on MuJoCo's next state:
1e-8 (the Gauss–Newton iterations only move by rounding). With the acceleration
regulariser off (it is not physics: free fall has |q̈| = g).
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cio_jax.cio.costs import CostWeights
from cio_jax.execution import execute
from cio_jax.joint import observation, policy

NR = 2


def _constant_policy(cfg, ds, action):
    pol = policy.init(cfg, jax.random.PRNGKey(0), ds, action.shape[0], dtype=jnp.float64)
    net = dict(pol.net)
    net["out"] = jax.tree.map(jnp.zeros_like, net["out"])
    norm = pol.norm._replace(a_mean=jnp.asarray(action))
    return policy.Policy(net=net, norm=norm)


@pytest.fixture(scope="module")
def fall(biped):
    m = biped.mj_model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    d.qpos[:] = biped.reference_qpos
    d.qpos[2] += 2.0  # high above the ground: no contact point near it
    d.qvel[:] = 0.3 * rng.normal(size=m.nv)
    d.ctrl[:] = 0.0
    q0, v0 = d.qpos.copy(), d.qvel.copy()
    mujoco.mj_step(m, d)
    return q0, v0, d.qpos.copy(), d.qvel.copy()


@pytest.fixture(scope="module")
def step_fn(biped):
    cfg = policy.PolicyConfig(hidden=8, layers=1)
    ecfg = execute.ExecConfig(iterations=3)
    weights = dataclasses.replace(CostWeights(), acceleration=0.0)

    @jax.jit
    def step(pol, state, goal, heading):
        return execute.control_step(biped, cfg, ecfg, weights, pol, state, goal, heading)

    return cfg, step


def test_step_matches_mujoco_forward_step(biped, fall, step_fn):
    q0, v0, q1, v1 = fall
    cfg, step = step_fn
    goal, heading = jnp.array([1.0, 0.0, 0.9]), jnp.asarray(0.4)
    ds, da = observation.sizes(biped, NR)
    r = jnp.asarray([0.1, -0.2])
    action = observation.act(biped, jnp.asarray(v1), r, r, jnp.zeros((biped.n_contacts, 3)), heading)
    pol = _constant_policy(cfg, ds, action)
    state = execute.ExecState(q=jnp.asarray(q0), v_prev=jnp.asarray(v0),
                              f_prev=jnp.zeros((biped.n_contacts, 3)), r=r)
    nxt, info = step(pol, state, goal, heading)
    np.testing.assert_allclose(nxt.v_prev, v1, atol=1e-8)
    np.testing.assert_allclose(nxt.q[:3], q1[:3], atol=1e-8)
    np.testing.assert_allclose(nxt.q[7:], q1[7:], atol=1e-8)
    np.testing.assert_allclose(np.abs(nxt.q[3:7] @ q1[3:7]), 1.0, atol=1e-12)  # same rotation
    np.testing.assert_allclose(nxt.f_prev, 0.0, atol=1e-8)
    np.testing.assert_allclose(nxt.r, r, atol=1e-10)
    assert float(info.root_force_ratio) < 1e-8


def test_step_trades_tracking_for_physics(biped, fall, step_fn):
    """A physically impossible command (hover: zero velocity, no forces, in the air) is not
    followed blindly: the step's root force is far below the command's."""
    q0, v0, _, _ = fall
    cfg, step = step_fn
    goal, heading = jnp.array([1.0, 0.0, 0.9]), jnp.asarray(0.0)
    ds, da = observation.sizes(biped, NR)
    pol = _constant_policy(cfg, ds, jnp.zeros(da))
    state = execute.ExecState(q=jnp.asarray(q0), v_prev=jnp.zeros(biped.nv),
                              f_prev=jnp.zeros((biped.n_contacts, 3)), r=jnp.zeros(NR))
    nxt, info = step(pol, state, goal, heading)
    # hovering needs a root force of m g (ratio 1); the step falls instead
    assert float(info.root_force_ratio) < 0.2
    assert float(nxt.v_prev[2]) < -0.2


@pytest.mark.slow  # the same MuJoCo oracle as test_step_matches_mujoco_forward_step, through replay (~1 min cold)
def test_replay_of_the_physical_action_lands_on_mujoco(biped, fall):
    """`execute.replay` (no policy: the desired actions are given) of MuJoCo's own next
    velocity reproduces MuJoCo's forward step, as the constant-policy control step does
    (same 1e-8 tolerance: a physically consistent command has zero residual)."""
    q0, v0, q1, v1 = fall
    heading = jnp.asarray(0.4)
    r = jnp.asarray([0.1, -0.2])
    action = observation.act(biped, jnp.asarray(v1), r, r, jnp.zeros((biped.n_contacts, 3)), heading)
    state = execute.ExecState(q=jnp.asarray(q0), v_prev=jnp.asarray(v0),
                              f_prev=jnp.zeros((biped.n_contacts, 3)), r=r)
    ro = jax.jit(lambda st, a: execute.replay(biped, execute.ExecConfig(iterations=3), CostWeights(), st, a,
                                              jnp.array([1.0, 0.0, 0.9]), heading))(state, action[None])
    np.testing.assert_allclose(ro.q[1, :3], q1[:3], atol=1e-8)
    np.testing.assert_allclose(ro.q[1, 7:], q1[7:], atol=1e-8)
    assert ro.q.shape == (2, biped.nq) and float(ro.info.root_force_ratio[0]) < 1e-8


@pytest.mark.slow  # compiles two biped replays (about a minute alone)
def test_replay_with_feedback_is_the_replay_of_the_corrected_action(biped, fall):
    """`execute.replay(..., feedback=(s̄, a_s))` commands ā + a_s (s − s̄) with the sensed s:
    one step from a state whose s is s̄ + Δ equals the open-loop replay of ā + a_s Δ (the
    same T = 1 solve on the same command: float64 rounding, 1e-10)."""
    q0, v0, _, v1 = fall
    heading, goal = jnp.asarray(0.4), jnp.array([1.0, 0.0, 0.9])
    r = jnp.asarray([0.1, -0.2])
    state = execute.ExecState(q=jnp.asarray(q0), v_prev=jnp.asarray(v0),
                              f_prev=jnp.zeros((biped.n_contacts, 3)), r=r)
    a_bar = observation.act(biped, jnp.asarray(v1), r, r, jnp.zeros((biped.n_contacts, 3)), heading)
    s = observation.observe(biped, state.q, state.r, state.v_prev, state.f_prev, goal, heading)
    key_d, key_g = jax.random.split(jax.random.PRNGKey(0))
    delta = 0.01 * jax.random.normal(key_d, s.shape)
    gains = 0.1 * jax.random.normal(key_g, (a_bar.shape[0], s.shape[0]))
    run = jax.jit(lambda a, fb: execute.replay(biped, execute.ExecConfig(iterations=3), CostWeights(), state, a,
                                               goal, heading, feedback=fb))
    closed = run(a_bar[None], ((s - delta)[None], gains[None]))
    opened = run((a_bar + gains @ delta)[None], None)
    np.testing.assert_allclose(closed.q, opened.q, rtol=0, atol=1e-10)
    assert float(jnp.max(jnp.abs(closed.q[1] - run(a_bar[None], None).q[1]))) > 1e-6  # the feedback acts
