"""`problem.optimize_tasks` starts from `problem.initial_state` (the cost unset), so the LM
iteration is the only program it compiles. Oracle: the same iterations from `solver.init`'s
state (the cost measured first), by hand. The iteration compares a trial with the cost of
its own linearisation, never with `state.cost`, so the trajectories are the same float
operations (equal to 0), and the reported costs differ at most by the summation order of
`min(state.cost, lin.cost)` on a rejected iteration (≤ 1e-12 relative). The hopper's
batched step at N = 3, T = 4, as test_goal_family compiles it.
"""

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.cio import problem, tasks
from cio_jax.cio.costs import CostWeights


def test_optimize_tasks_from_an_unset_cost_equals_the_iterations_from_init(hopper):
    ch, T = hopper, 4
    prob = problem.make_problem(ch, T)
    task = tasks.sample_tasks(ch, jax.random.PRNGKey(0), 3, distance=0.3)
    w = CostWeights()
    got = problem.optimize_tasks(prob, ch, task, w, 3, 0.01, 2)

    init, step = problem.compiled_steps(prob)
    x0 = problem.initial_trajectories(ch, task, T)
    f64 = task.goal.dtype
    state = init(x0, task, w, jnp.asarray(problem.continuation(0, 0.01, 2), f64), jnp.asarray(1e-2, f64))
    for k in range(3):
        state = step(state, task, w, jnp.asarray(problem.continuation(k, 0.01, 2), f64))
    for a, b in zip(jax.tree.leaves(got.x), jax.tree.leaves(state.x)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(np.asarray(got.cost), np.asarray(state.cost), rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(got.mu), np.asarray(state.mu))
    assert np.all(np.isfinite(np.asarray(got.cost)))


def test_initial_state_is_unset_and_on_a_device(hopper):
    task = tasks.sample_tasks(hopper, jax.random.PRNGKey(1), 2, distance=0.3)
    state = problem.initial_state(problem.initial_trajectories(hopper, task, 4), 0.5, task.goal.dtype)
    assert np.all(np.isinf(np.asarray(state.cost))) and np.all(np.asarray(state.mu) == 0.5)
    assert state.cost.shape == state.mu.shape == state.accepted.shape == (2,)
    assert all(leaf.committed for leaf in jax.tree.leaves(state))  # else jit compiles the iteration twice
