"""Re-planning at every control step (execution/mpc.py) on the tiny hopper, T = 10.

All three are slow: a rollout of re-plans compiles for minutes on 2 cores (the MPC step
nests the banded LM solver inside the execution's scan).

  * The policy mode executes the policy exactly: a network whose output layer is zero
    acts a constant action (its normaliser's mean), so its closed loop must equal
    `execute.replay` of that constant sequence (same T = 1 solves: rounding, 1e-10), and
    its recorded states are the sensed states of that replay.
  * Feedback that acts: kicked back from its goal at step 1 (0.5 m/s), open-loop replay
    of the trajectory's actions carries the kick to the end, while re-planning at every
    step wins part of it back (measured in the docstring of the test). The hopper cannot
    win much back in nine 50 ms steps; on the real characters over 40 steps re-planning
    holds where open loop fails (docs/experiments.md §20, benchmarks/feedback_ladder.py).
  * The labelling re-plan coupled to a policy (DAgger's labels, benchmarks/dagger.py
    `--coupling`): α = 0 is the plain re-plan, a large α gives the policy's own action.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.cio import tasks
from cio_jax.cio.costs import CostParams, CostWeights
from cio_jax.evaluation import evaluate
from cio_jax.execution import execute, mpc
from cio_jax.joint import coupling, observation, replanning
from cio_jax.joint import policy as policy_lib
from cio_jax.model import configuration, trajectory

T, NR, KICK_STEP, KICK_SPEED = 10, 1, 1, 0.5


@pytest.fixture(scope="module")
def case(hopper):
    ch = hopper
    task = jax.tree.map(lambda a: a[0], tasks.sample_tasks(ch, jax.random.PRNGKey(0), 1, distance=0.3))
    weights = CostWeights()
    cp = CostParams(task, weights, jnp.asarray(1.0))
    ptask = coupling.PolicyTask(v_prev=jnp.zeros(ch.nv), f_prev=jnp.zeros((ch.n_contacts, 3)), r_init=jnp.zeros(NR))
    pinned, _ = replanning.make_problem(ch, T, NR)
    x0 = trajectory.standing(ch, task.q_init, T, NR)
    x = jax.jit(lambda x, p: replanning.replan(pinned, x, p, 0, 200).x)(
        x0, replanning.PinParams(cp, ptask, x0, *replanning.pin_weights(T + 1, 0)))
    params = replanning.PinParams(cp, ptask, x, *replanning.pin_weights(T + 1, 0))  # .cost, .ptask: all MPC reads
    return ch, pinned, weights, x, params


def _kick(ch, x, task):
    """KICK_SPEED m/s of root velocity at step KICK_STEP, straight away from the goal."""
    travel = np.asarray(task.goal)[:2] - np.asarray(x.q[0, :2])
    dv = np.zeros(ch.nv)
    root = int(ch.root_dofs[0])
    dv[root:root + 2] = -KICK_SPEED * travel / np.linalg.norm(travel)
    return jnp.asarray(KICK_STEP), jnp.asarray(dv)


@pytest.mark.slow  # ~1.5 min of compile alone, 3.5 min shared
def test_policy_mode_executes_the_policy(case):
    ch, pinned, weights, x, params = case
    econfig = execute.ExecConfig()
    ds, da = observation.sizes(ch, NR)
    pconfig = policy_lib.PolicyConfig(hidden=8, layers=1)
    task = params.cost.task
    a_const = jax.vmap(lambda xi: replanning.action_at(ch, x, xi, task.heading))(jnp.arange(T)).mean(0)
    norm = policy_lib.Normalizer(jnp.zeros(ds), jnp.ones(ds), a_const.astype(jnp.float32), jnp.ones(da))
    pol = policy_lib.init(pconfig, jax.random.PRNGKey(0), ds, da, norm=norm)
    pol = pol._replace(net={**pol.net, "out": jax.tree.map(jnp.zeros_like, pol.net["out"])})
    run = jax.jit(lambda x: mpc.mpc_rollout(pinned, ch, econfig, weights, x, params, 2, policy=(pconfig, pol)))(x)
    start = mpc.segment_start(params)
    actions = jnp.tile(policy_lib.apply(pconfig, pol, jnp.zeros(ds)), (T, 1))
    ref = execute.replay(ch, econfig, weights, start, actions, task.goal, task.heading)
    np.testing.assert_allclose(run.q, ref.q, atol=1e-10)
    assert run.states.shape == (T, ds) and run.labels.shape == (T, da) and run.cost.shape == (T,)
    s0 = observation.observe(ch, start.q, start.r, start.v_prev, start.f_prev, task.goal, task.heading)
    np.testing.assert_allclose(run.states[0], s0, atol=1e-12)
    assert np.all(np.isfinite(np.asarray(run.labels)))


@pytest.mark.slow  # ~1 min of compile on 2 cores
def test_replanning_steers_back_from_a_kick(case):
    """Measured (final distance to the goal): the plan 0.157 m, open-loop replay kicked
    0.544 m, re-planning kicked (10 LM iterations a step) 0.482 m. The bound asks for half
    of the 0.062 m won back: an MPC that ignored the executed state would win nothing."""
    ch, pinned, weights, x, params = case
    econfig = execute.ExecConfig()
    task = params.cost.task
    kick = _kick(ch, x, task)
    s_bar, a_bar = coupling.state_action(ch, x, params)
    start = mpc.segment_start(params)
    open_loop = execute.replay(ch, econfig, weights, start, a_bar, task.goal, task.heading, kick=kick).q
    closed = jax.jit(lambda x: mpc.mpc_rollout(pinned, ch, econfig, weights, x, params, 10, kick=kick).q)(x)
    final = lambda q: float(np.linalg.norm(evaluate.root_positions(ch, np.asarray(q)[None])[0, -1, :2]  # noqa: E731
                                           - np.asarray(task.goal)[:2]))
    d_open, d_mpc = final(open_loop), final(closed)
    assert d_open > 0.4 and d_mpc < d_open - 0.03, (d_mpc, d_open)


@pytest.mark.slow  # another re-plan program (the policy's Jacobians inside): ~1 min of compile
def test_the_coupled_replan_moves_its_label_to_the_policy(case):
    """`replanning.coupled_problem`: the re-plan from step t with √α (a − π(s)) at every
    step. α = 0 is the uncoupled re-plan (same iterations: rounding, 1e-8 relative); the
    label's distance to the policy's own action at the (pinned) state s^t shrinks with α.
    Measured, 30 LM iterations from step 3 moved 0.02 off the plan: 3.51 uncoupled, 3.46
    at α = 1, 0.52 at α = 1e6 (the bound: a quarter of the uncoupled distance)."""
    ch, pinned, weights, x, params = case
    t, iterations = 3, 30
    ds, da = observation.sizes(ch, NR)
    pconfig = policy_lib.PolicyConfig(hidden=8, layers=1)
    pol = policy_lib.init(pconfig, jax.random.PRNGKey(1), ds, da)
    coupled = replanning.coupled_problem(pinned, ch, pconfig)
    start = x._replace(q=x.q.at[t].add(0.02))  # a state off the plan: the pin moves step t
    pin = replanning.PinParams(params.cost, params.ptask, start, *replanning.pin_weights(T + 1, t))
    task = params.cost.task

    @jax.jit
    def labels(alphas):
        plain = replanning.action_at(ch, replanning.replan(pinned, x, pin, t, iterations).x, t, task.heading)
        one = lambda a: replanning.action_at(ch, replanning.replan(  # noqa: E731
            coupled, x, replanning.coupled_params(ch, pin, pol, a), t, iterations).x, t, task.heading)
        return plain, jax.vmap(one)(alphas)

    plain, (free, middle, tight) = labels(jnp.asarray([0.0, 1.0, 1e6]))
    np.testing.assert_allclose(free, plain, rtol=1e-8, atol=1e-8)
    s_t = observation.observe(ch, start.q[t], start.r[t],
                              configuration.difference(ch, start.q[t - 1], start.q[t]) / ch.dt,
                              start.f[t - 1], task.goal, task.heading)
    target = policy_lib.apply(pconfig, pol, s_t)
    gap = lambda a: float(np.linalg.norm(np.asarray(a) - np.asarray(target)))  # noqa: E731
    assert gap(tight) < gap(middle) < gap(plain), (gap(tight), gap(middle), gap(plain))
    assert gap(tight) < 0.25 * gap(plain), (gap(tight), gap(plain))
