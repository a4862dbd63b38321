"""Restarts of stuck tasks (cio/restarts.py): the donor rule by hand; a restart leaves the
other tasks bit for bit, and a stuck task takes exactly what a solve from its donor's
trajectory gives, only where that lowers its cost; `restart_rounds` (the library's rounds,
which cio-optimize runs) stops as its CLI loop did."""

from typing import NamedTuple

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


class _State(NamedTuple):  # stands in for a solver state: restart_rounds reads only .x
    x: int


def test_restart_rounds_runs_rounds_until_none_improves(monkeypatch):
    # restart_rounds' loop, with a stand-in for a round (restart_stuck) and for the metrics:
    # task 2 fails, round 1 lowers its cost but it still fails, round 2 lowers nothing: stop
    from cio_jax.cio import metrics

    goal = [{"goal_distance": d} for d in (0.1, 0.2, 0.9)]
    after = [{"goal_distance": d} for d in (0.1, 0.2, 0.6)]
    computed, rounds, seen = [], [], []
    monkeypatch.setattr(metrics, "batch_metrics", lambda ch, x, t: computed.append(x) or after)

    def one_round(problem_, ch, t, w, state, stuck, iterations, mu0, callback=None, export_key=None):
        rounds.append((state, stuck.tolist(), iterations, mu0))
        improved = [2] if len(rounds) == 1 else []
        return _State(state.x + 1), {"restarted": [2], "donors": [1], "improved": improved}

    monkeypatch.setattr(restarts, "restart_stuck", one_round)
    criteria = {"goal_distance": ("<=", 0.5)}
    state, per_task, reports = restarts.restart_rounds(
        None, None, None, None, _State(0), criteria, rounds=5, iterations=7, mu0=0.1, per_task=goal,
        on_round=lambda r, stuck, report: seen.append((r, stuck.tolist(), report)))
    assert [r[1:] for r in rounds] == [([False, False, True], 7, 0.1)] * 2 and state == _State(2)
    assert [r["improved"] for r in reports] == [[2], []] and per_task is after and computed == [1]
    assert [(r, report is None) for r, _, report in seen] == [(1, True), (1, False), (2, True), (2, False)]
    # nothing to do: no criteria, no rounds, every task passing or every task failing
    for kwargs in ({"criteria": {}}, {"rounds": 0}, {"criteria": {"goal_distance": ("<=", 1.0)}},
                   {"criteria": {"goal_distance": ("<=", 0.0)}}):
        rounds.clear()
        args = {"criteria": criteria, "rounds": 3, **kwargs}
        state, per_task, reports = restarts.restart_rounds(None, None, None, None, _State(0), per_task=goal, **args)
        assert (state, per_task, reports, rounds) == (_State(0), goal, [], [])
    with pytest.raises(ValueError, match="rounds: must be an integer >= 0"):
        restarts.restart_rounds(None, None, None, None, 0, criteria, rounds=-1, per_task=goal)

    def diverging(*args, **kwargs):
        raise FloatingPointError("non-finite cost at iteration 3 in tasks [2]")

    monkeypatch.setattr(restarts, "restart_stuck", diverging)
    with pytest.raises(FloatingPointError, match=r"^in restart 1: non-finite cost at iteration 3"):
        restarts.restart_rounds(None, None, None, None, 0, criteria, per_task=goal)


@pytest.mark.slow
def test_restart_rounds_is_the_rounds_of_restart_stuck(solved):
    # a library caller gets cio-optimize's restarts: the task farthest from its goal fails
    from cio_jax.cio import metrics

    ch, prob, task, state = solved
    per_task = metrics.batch_metrics(ch, state.x, task)
    distance = sorted(m["goal_distance"] for m in per_task)
    criteria = {"goal_distance": ("<=", distance[1])}
    stuck = np.array([m["goal_distance"] > distance[1] for m in per_task])
    new, after, reports = restarts.restart_rounds(prob, ch, task, CostWeights(), state, criteria, rounds=1,
                                                  iterations=4)
    ref, report = restarts.restart_stuck(prob, ch, task, CostWeights(), state, stuck, iterations=4)
    assert reports == [report] and report["restarted"] == np.flatnonzero(stuck).tolist()
    for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(ref)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert after == metrics.batch_metrics(ch, new.x, task)
