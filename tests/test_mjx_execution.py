"""MJX hard physics (execution/mjx_physics.py) against MuJoCo C (execution/hard_physics.py).

Both step the same MjModel (`hard_physics.simulation_model`, semi-implicit Euler, contact
and limits on) in float64 (the suite's jax_enable_x64), with the same controls held for
`substeps` steps and the same flat-plate fluid forces at every substep (C: NumPy and
mj_applyFT between mj_step1 and mj_step2; MJX: xfrc_applied between its position/velocity
and acceleration stages). Where they differ:

- Without contact (the swimmer; the biped high in the air) only round-off and the
  constraint solver's stopping test (joint limits) differ: they agree to 1e-9 over 20
  control steps (measured: 1e-13 swimmer, 6e-12 biped).
- On the ground, MJX's plane–box collision keeps only the box corners within a 1 mm skin
  of the deepest one (`collision_convex.plane_convex`), where C keeps every corner below
  the plane: a foot that tilts lands a corner a substep earlier or later in one than in
  the other. The trajectories of a biped then part a little at every such event, and in
  open loop the parting grows (a fall is chaotic): measured over 20 control steps of random
  controls, 6 mm at most in one control step from the same state and 0.10 m after 20 steps
  in open loop. The tests state 2 cm and 0.25 m.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.execution import execute, hard_physics, mjx_physics
from cio_jax.joint import observation
from cio_jax.joint import policy as policy_lib
from cio_jax.model import physics

K = 20


def _controls(sim, scale, seed=1):
    return np.random.default_rng(seed).uniform(-scale, scale, (K, sim.act.dof.size))


def _tau(ch, sim, u):
    tau = np.zeros(ch.nv)
    tau[sim.act.dof] = u * sim.act.gear  # inside the control range: nothing clipped
    return tau


def _open_loop(ch, substeps, q0, U):
    """(C [(q, v)] and MJX [(q, v)] after each of the K control steps of controls U)."""
    sim = mjx_physics.simulation(ch, substeps)
    adv = jax.jit(lambda d, u: mjx_physics.advance(ch, sim, d, u))
    c = hard_physics.Simulator(ch, substeps)
    c.reset(q0, np.zeros(ch.nv))
    d = mjx_physics.start(ch, sim, q0, 0).data
    out_c, out_x, per_step = [], [], []
    for u in U:
        # one control step from C's state (warm start included), then the open-loop one
        one = d.replace(qpos=jnp.asarray(c.data.qpos), qvel=jnp.asarray(c.data.qvel),
                        qacc_warmstart=jnp.asarray(c.data.qacc_warmstart))
        out_c.append(tuple(a.copy() for a in c.advance(_tau(ch, sim, u))[:2]))
        one, _ = adv(one, u)
        per_step.append(np.asarray(one.qpos))
        d, ok = adv(d, u)
        assert bool(ok)
        out_x.append((np.asarray(d.qpos), np.asarray(d.qvel)))
    return out_c, out_x, per_step


@pytest.mark.slow  # 35 s cold; the closed-loop rollouts test below keeps MJX against C in make test
def test_swimmer_matches_mujoco_c_over_20_control_steps(swimmer):
    sim = mjx_physics.simulation(swimmer, 4)
    out_c, out_x, _ = _open_loop(swimmer, 4, np.array(swimmer.reference_qpos), _controls(sim, 0.3))
    for (qc, vc), (qx, vx) in zip(out_c, out_x):
        np.testing.assert_allclose(qx, qc, atol=1e-9)
        np.testing.assert_allclose(vx, vc, atol=1e-9)


# ~40 s cold on 2 cores (the biped's MJX step with 21 contact pairs compiles slowly)
@pytest.mark.slow
def test_biped_matches_mujoco_c_in_the_air_and_within_the_contact_skin_on_the_ground(biped):
    substeps = 40
    sim = mjx_physics.simulation(biped, substeps)
    U = _controls(sim, 0.3)
    high = np.array(biped.reference_qpos)
    high[2] += 5.0  # 1 s of free fall from 5 m never reaches the floor
    out_c, out_x, _ = _open_loop(biped, substeps, high, U)
    for (qc, vc), (qx, vx) in zip(out_c, out_x):
        np.testing.assert_allclose(qx, qc, atol=1e-9)
        np.testing.assert_allclose(vx, vc, atol=1e-9)

    out_c, out_x, per_step = _open_loop(biped, substeps, np.array(biped.reference_qpos), U)
    root_c = np.array([q[:3] for q, _ in out_c])
    step_err = np.linalg.norm(np.array(per_step)[:, :3] - root_c, axis=1)
    open_err = np.linalg.norm(np.array([q[:3] for q, _ in out_x]) - root_c, axis=1)
    assert step_err.max() < 0.02, step_err
    assert open_err.max() < 0.25, open_err
    assert open_err.max() > 1e-6  # the contact skin does make a difference: the test sees contact


@pytest.fixture(scope="module")
def small_policy(swimmer):
    """A small random policy of the swimmer whose actions stay small (a_std 0.1: no
    actuator at its limit, so the rollout is smooth in the parameters)."""
    cfg = policy_lib.PolicyConfig(hidden=8, layers=1)
    sz = observation.sizes(swimmer, 0)
    pol = policy_lib.init(cfg, jax.random.PRNGKey(3), sz.state, sz.action, dtype=jnp.float64)
    norm = pol.norm._replace(a_std=0.1 * pol.norm.a_std)
    return cfg, pol._replace(norm=norm)


def test_mjx_rollouts_are_the_mujoco_rollouts_of_the_swimmer(swimmer, small_policy):
    """The whole control law (policy, inverse dynamics, clipping, fluid, the step infos)
    against `hard_physics.rollouts`, two rollouts of 5 steps."""
    cfg, pol = small_policy
    q0 = np.tile(np.asarray(swimmer.reference_qpos), (2, 1))
    q0[1, 7:] += 0.1
    goals = np.broadcast_to(np.array([[1.0, 0.5, 0.0], [0.0, -1.0, 0.3]])[:, None], (2, 5, 3))
    headings = np.zeros((2, 5))
    c = hard_physics.rollouts(swimmer, cfg, pol, q0, goals, headings, 4, 0)
    x = mjx_physics.rollouts(swimmer, cfg, pol, q0, goals, headings, 4, 0)
    np.testing.assert_allclose(x.q, c.q, atol=1e-9)
    for name in hard_physics.HardStepInfo._fields:
        np.testing.assert_allclose(getattr(x.info, name), getattr(c.info, name), atol=1e-9, err_msg=name)
    assert np.abs(x.q[:, -1] - x.q[:, 0]).max() > 1e-3  # it moved


# 55–80 s cold on 2 busy cores (one rollout's MJX step compiles apart from the batched one), 7 s warm
@pytest.mark.slow
def test_players_mjx_steps_are_its_mujoco_steps(swimmer, small_policy):
    """cio-play's step function in mjx mode against mujoco mode, 3 steps toward a goal."""
    from cio_jax.cio.costs import CostWeights
    from cio_jax.interactive.player import Player

    cfg, pol = small_policy
    players = {mode: Player(swimmer, cfg, execute.ExecConfig(mode=mode, substeps=4), CostWeights(), pol, 0)
               for mode in ("mujoco", "mjx")}
    for _ in range(3):
        recs = {mode: p.step(np.array([1.0, 0.5, 0.0])) for mode, p in players.items()}
        assert recs["mjx"].root_force_ratio == pytest.approx(recs["mujoco"].root_force_ratio, abs=1e-9)
    np.testing.assert_allclose(players["mjx"].data.qpos, players["mujoco"].data.qpos, atol=1e-9)
    np.testing.assert_allclose(players["mjx"].data.xpos, players["mujoco"].data.xpos, atol=1e-9)


# ~40 s with a warm compilation cache, 2.5–4 min cold on 2 busy cores: the reverse pass through MJX compiles slowly
@pytest.mark.slow
def test_gradient_of_a_short_mjx_rollout_matches_finite_differences(swimmer, small_policy):
    """d(final distance to the goal)/d(policy parameters) of a 3-step MJX rollout: reverse
    mode through the model with one constraint-solver iteration (no while_loop; exact for
    the swimmer, no constraint active), against central differences of the ordinary
    model (the solver's own iteration count) along a random direction."""
    cfg, pol = small_policy
    substeps, steps = 4, 3
    goal = jnp.array([1.0, 0.5, 0.2])
    q0 = jnp.asarray(swimmer.reference_qpos)

    def loss(net, sim):
        ro = mjx_physics.rollout(swimmer, cfg, sim, pol._replace(net=net), q0, jnp.tile(goal, (steps, 1)),
                                 jnp.zeros(steps), 0)
        root = physics.forward_kinematics(swimmer, ro.q[-1]).xpos[swimmer.root_body]
        return jnp.linalg.norm(root - goal)

    diff_sim = mjx_physics.simulation(swimmer, substeps, solver_iterations=1)
    sim = mjx_physics.simulation(swimmer, substeps)
    grad = jax.jit(jax.grad(lambda net: loss(net, diff_sim)))(pol.net)
    leaves = jax.tree.leaves(grad)
    assert all(np.isfinite(np.asarray(g)).all() for g in leaves)
    assert max(float(jnp.abs(g).max()) for g in leaves) > 0

    keys = jax.random.split(jax.random.PRNGKey(7), len(leaves))
    direction = jax.tree.unflatten(jax.tree.structure(pol.net),
                                   [jax.random.normal(k, g.shape, g.dtype) for k, g in zip(keys, leaves)])
    along = sum(float(jnp.vdot(g, d)) for g, d in zip(leaves, jax.tree.leaves(direction)))
    f = jax.jit(lambda net: loss(net, sim))
    eps = 1e-5
    plus = f(jax.tree.map(lambda p, d: p + eps * d, pol.net, direction))
    minus = f(jax.tree.map(lambda p, d: p - eps * d, pol.net, direction))
    fd = float(plus - minus) / (2 * eps)
    assert abs(fd) > 1e-6  # the direction does move the swimmer
    assert along == pytest.approx(fd, rel=1e-4, abs=1e-8)


def test_execution_mode_accepts_mjx():
    assert execute.ExecConfig(mode="mjx").validate().mode == "mjx"
    with pytest.raises(ValueError, match="mjx"):
        dataclasses.replace(execute.ExecConfig(), mode="mjc").validate()
