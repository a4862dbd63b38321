"""Restarts of stuck tasks (cio/restarts.py): the donor rule by hand; a restart leaves the
other tasks bit for bit, and a stuck task takes exactly what a solve from its donor's
trajectory gives, only where that lowers its cost."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.cio import problem, restarts, tasks
from cio_jax.cio.costs import CostWeights, TaskData


class _Walker:  # nearest_donors reads only spec.goal_space
    class spec:
        goal_space = "horizontal"


class _Swimmer:
    class spec:
        goal_space = "3d"


def _tasks(goals, headings):
    n = len(goals)
    return TaskData(q_init=jnp.zeros((n, 1)), v_init=jnp.zeros((n, 1)), goal=jnp.asarray(goals, float),
                    heading=jnp.asarray(headings, float))


def test_nearest_donors_by_hand():
    # goals on the x axis at 0, 0.3, 1.0, 1.2 m; tasks 0 and 2 pass. Task 1 is 0.3 m from 0,
    # 0.7 m from 2; with headings 0, 1.0, 0, 0 rad the walker's distance adds 0.5 m/rad:
    # 0.3 + 0.5 = 0.8 (task 0) against 0.7 + 0.5 = 1.2 (task 2) → 0; task 3 → 2 (0.2 m)
    t = _tasks([[0, 0, 0], [0.3, 0, 0], [1.0, 0, 0], [1.2, 0, 0]], [0.0, 1.0, 0.0, 0.0])
    passing = np.array([True, False, True, False])
    assert restarts.nearest_donors(_Walker, t, passing).tolist() == [0, 0, 2, 2]
    # headings −3.0, 2.9, 1.4: task 1's turn to task 0 wraps round to 0.383 rad (not 5.9):
    # 0.3 + 0.5·0.383 = 0.49 m against 0.7 + 0.5·1.5 = 1.45 m to task 2 → 0
    t = _tasks([[0, 0, 0], [0.3, 0, 0], [1.0, 0, 0], [1.2, 0, 0]], [-3.0, 2.9, 1.4, 0.0])
    assert restarts.nearest_donors(_Walker, t, passing).tolist()[1] == 0
    # 3D goals ignore headings; nobody passes → −1
    t = _tasks([[0, 0, 0], [0, 0, 0.8], [0, 0, 1.0], [5, 0, 0]], [0, 0, 0, 0])
    assert restarts.nearest_donors(_Swimmer, t, np.array([True, False, True, False])).tolist() == [0, 2, 2, 0]
    assert restarts.nearest_donors(_Swimmer, t, np.zeros(4, bool)).tolist() == [-1] * 4


@pytest.fixture(scope="module")
def solved(hopper):  # compiles the hopper's batched LM step: ~27 s on a cold cache, so the two tests below are slow
    ch, T = hopper, 4
    prob = problem.make_problem(ch, T)
    task = tasks.sample_tasks(ch, jax.random.PRNGKey(0), 3, distance=0.3)
    state = problem.optimize_tasks(prob, ch, task, CostWeights(), iterations=3)
    return ch, prob, task, state


@pytest.mark.slow
def test_restart_keeps_others_and_takes_the_donor_solve(solved):
    ch, prob, task, state = solved
    stuck = np.array([False, True, False])
    new, report = restarts.restart_stuck(prob, ch, task, CostWeights(), state, stuck, iterations=4)
    donor = int(restarts.nearest_donors(ch, task, ~stuck)[1])
    assert report["restarted"] == [1] and report["donors"] == [donor] and donor in (0, 2)
    for i in (0, 2):  # untouched, bit for bit
        for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(state)):
            np.testing.assert_array_equal(np.asarray(a)[i], np.asarray(b)[i])
    # the oracle: the same batch solved from the donors' trajectories, full physics
    x0 = jax.tree.map(lambda a: a[jnp.asarray([0, donor, 2])], state.x)
    ref = problem.optimize_tasks(prob, ch, task, CostWeights(), iterations=4, x0=x0)
    improved = float(ref.cost[1]) < float(state.cost[1])
    assert report["improved"] == ([1] if improved else [])
    expect = ref if improved else state
    for a, b in zip(jax.tree.leaves(new.x), jax.tree.leaves(expect.x)):
        np.testing.assert_array_equal(np.asarray(a)[1], np.asarray(b)[1])
    assert float(new.cost[1]) <= float(state.cost[1])


@pytest.mark.slow
def test_nothing_to_restart(solved):
    ch, prob, task, state = solved
    for stuck in (np.zeros(3, bool), np.ones(3, bool)):  # none stuck; none to learn from
        new, report = restarts.restart_stuck(prob, ch, task, CostWeights(), state, stuck, iterations=2)
        assert new is state and report == {"restarted": [], "donors": [], "improved": []}
