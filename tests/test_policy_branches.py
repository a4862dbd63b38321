"""Policy branches (policy_branches.py) on the tiny hopper: 2 trials × 3 segments, T = 5.

Oracle: `execute.rollout` of the policy, run separately for each child from its parent's
trajectory at step b − k' (k' = min(k, b), k = 2; at 0 the parent's own start) toward its
parent's goal: the child's start pose is the rollout's pose after k' steps (1e-8: the float32 network rounds differently in another batching,
~1e-7 relative in the action), its goal keeps its offset. Before the coupling starts (warm-up), starts stay on the parents' trajectories.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax import configuration, execute, outer, physics, policy, policy_branches, regression, segments

# slow (make test-slow): compiling the policy's rollouts inside task_params takes ~2 min here
pytestmark = pytest.mark.slow

T = 5
K = 2


@pytest.fixture(scope="module")
def trained(hopper):
    cfg = outer.OuterConfig(horizon=T, n_memory=1, to_iterations=1, warmup=1, policy_branch_steps=K,
                            policy=policy.PolicyConfig(hidden=8, layers=2),
                            regression=regression.RegressionConfig(learning_rate=1e-3, batch_size=8, epochs=1))
    segs = segments.make_segments(hopper, jax.random.PRNGKey(0), 2, 2, T, distance=0.3)
    setup = outer.make_setup(hopper, cfg, segs)
    state0 = outer.init_state(setup, jax.random.PRNGKey(1))
    # starts depend on the iteration (coupled or not), the trajectories and the network only
    state1 = state0._replace(iteration=jnp.ones((), jnp.int32))
    params = jax.jit(lambda s: outer.task_params(setup, s, jax.random.PRNGKey(3), setup.config.alpha))
    return setup, state0, state1, params


def test_depths(trained):
    setup = trained[0]
    np.testing.assert_array_equal(policy_branches.depths(setup.segments), [0, 1, 2, 0, 1, 2])


def test_children_start_where_the_policy_goes(trained, hopper):
    setup, _, state1, params_of = trained
    params = params_of(state1)  # iteration 1: coupled (warmup = 1)
    task, ptask = params.cost.task, params.ptask
    segs = setup.segments
    roll = jax.jit(lambda st, g, h: execute.rollout(hopper, setup.config.policy, setup.execution, setup.weights,
                                                    state1.policy, st, jnp.broadcast_to(g, (T, 3)),
                                                    jnp.broadcast_to(h, (T,))))
    checked = set()
    for i in np.flatnonzero(np.asarray(segs.parent) >= 0):
        p, b = int(segs.parent[i]), int(segs.branch_step[i])
        k = min(K, b)
        j = b - k
        x = state1.x
        if j == 0:
            start = execute.ExecState(q=task.q_init[p], v_prev=ptask.v_prev[p], f_prev=ptask.f_prev[p],
                                      r=ptask.r_init[p])
        else:
            v = configuration.difference(hopper, x.q[p, j - 1], x.q[p, j]) / hopper.dt
            start = execute.ExecState(q=x.q[p, j], v_prev=v, f_prev=x.f[p, j - 1], r=x.r[p, j])
        ro = roll(start, task.goal[p], task.heading[p])
        assert np.max(np.abs(np.asarray(ro.q[k] - ro.q[0]))) > 1e-4  # the policy moved it: not trivial
        np.testing.assert_allclose(task.q_init[i], ro.q[k], atol=1e-8)
        checked.add(j == 0)
        root = physics.forward_kinematics(hopper, task.q_init[i]).xpos[hopper.root_body]
        np.testing.assert_allclose(task.goal[i][:2], root[:2] + segs.offset[i][:2], atol=1e-10)
    assert checked == {True, False}, "both kinds of start (on the parent's start, on its trajectory) were checked"


def test_warmup_keeps_trajectory_starts(trained, hopper):
    setup, state0, _, params_of = trained
    params = params_of(state0)  # the same compiled function: the iteration is a traced value
    tasks, _ = segments.initial_states(hopper, setup.segments, state0.x, setup.config.n_memory)
    np.testing.assert_array_equal(np.asarray(params.cost.task.q_init), np.asarray(tasks.q_init))
