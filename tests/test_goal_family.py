"""Tasks solved as one family (cio/goal_family.py, joint/family.py): the goal's path by
hand, the time shift of a branch's start trajectory, and (slow) that the solvers are the
sequence of warm-started solves they claim, against `optimize_tasks` called by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.cio import goal_family, problem, tasks
from cio_jax.cio.costs import CostWeights, TaskData
from cio_jax.model.trajectory import Trajectory


def _tasks(goals, headings):
    n = len(goals)
    return TaskData(q_init=jnp.zeros((n, 1)), v_init=jnp.zeros((n, 1)), goal=jnp.asarray(goals, float),
                    heading=jnp.asarray(headings, float))


def test_turned_goals_by_hand():
    start = np.array([[0.0, 0, 0], [1.0, 1, 0]])
    goal0 = start + np.array([[1.0, 0, 0], [0, 0, 2.0]])
    t = _tasks(start + np.array([[0, 3.0, 0], [0, 0, 2.0]]), [3.0, 0.0])
    heading0 = np.array([-3.0, 0.0])
    for s in (0.0, 1.0):
        got = goal_family.turned(t, start, goal0, heading0, s)
        np.testing.assert_allclose(np.asarray(got.goal), goal0 if s == 0 else np.asarray(t.goal), atol=1e-12)
    half = goal_family.turned(t, start, goal0, heading0, 0.5)
    # task 0: x → y at 45°, distance 1 → 3 linearly: 2 m along (1, 1)/√2; task 1: the same goal
    np.testing.assert_allclose(np.asarray(half.goal), [[np.sqrt(2), np.sqrt(2), 0], [1, 1, 2]], atol=1e-12)
    # heading −3 → 3 turns the short way (−0.283 rad through ±π), not 6 rad
    turn = np.angle(np.exp(1j * 6.0))
    np.testing.assert_allclose(np.asarray(half.heading), [-3.0 + 0.5 * turn, 0.0], atol=1e-12)


def test_shifted_holds_the_tail():
    from cio_jax.joint.family import shifted

    q = jnp.arange(2 * 5 * 1, dtype=float).reshape(2, 5, 1)
    x = Trajectory(q=q, f=q[:, :4], r=q[:, :, :0])
    y = shifted(x, [0, 2])
    np.testing.assert_array_equal(np.asarray(y.q[0]), np.asarray(q[0]))
    np.testing.assert_array_equal(np.asarray(y.q[1, :, 0]), [7, 8, 9, 9, 9])
    np.testing.assert_array_equal(np.asarray(y.f[1, :, 0]), [7, 8, 8, 8])  # each field its own length


def test_family_needs_one_start():
    t = _tasks([[1.0, 0, 0], [0, 1.0, 0]], [0.0, 0.0])._replace(q_init=jnp.asarray([[0.0], [0.1]]))
    with pytest.raises(ValueError, match="share one start"):
        goal_family.solve_family(None, None, t, CostWeights(), 2, 1, 1)


@pytest.mark.slow
def test_solve_family_is_the_warm_started_sequence(hopper):
    # the hopper's batched LM step at T = 4 (~27 s cold, as test_restarts)
    ch, T = hopper, 4
    prob = problem.make_problem(ch, T)
    task = tasks.sample_tasks(ch, jax.random.PRNGKey(0), 3, distance=0.3)
    w = CostWeights()
    got = goal_family.solve_family(prob, ch, task, w, stages=2, iterations=2, root_iterations=3, polish=1)
    # by hand: the forward goal at the median distance from rest, then two turns from it
    start = np.asarray(tasks.root_positions(ch, task.q_init))
    goal0 = start + 0.3 * np.array([1.0, 0, 0])
    heading0 = np.zeros(3)
    root = goal_family.turned(jax.tree.map(lambda a: a[:1], task), start[:1], goal0[:1], heading0[:1], 0.0)
    x = jax.tree.map(lambda a: jnp.repeat(a, 3, 0), problem.optimize_tasks(prob, ch, root, w, 3).x)
    for s, its in ((0.5, 2), (1.0, 3)):
        x = problem.optimize_tasks(prob, ch, goal_family.turned(task, start, goal0, heading0, s), w, its, x0=x).x
    for a, b in zip(jax.tree.leaves(got.x), jax.tree.leaves(x)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-12)  # the same float ops


@pytest.mark.slow
def test_family_trajectories_solve_branches_from_their_parents_tail(hopper):
    from cio_jax.joint import family, outer
    from cio_jax.joint import segments as segments_lib

    ch, T = hopper, 4
    cfg = outer.OuterConfig(horizon=T, n_memory=0, family_stages=1, family_iterations=1)
    segs = segments_lib.make_segments(ch, jax.random.PRNGKey(0), 2, 1, T, distance=0.3)
    setup = outer.make_setup(ch, cfg, segs)
    x = family.family_trajectories(setup, outer.init_state(setup, jax.random.PRNGKey(1)).x, log=lambda m: None)
    prob = problem.make_problem(ch, T)
    all_tasks, _ = segments_lib.initial_states(ch, segs, None, 0)
    roots = goal_family.solve_family(prob, ch, jax.tree.map(lambda a: a[::2], all_tasks), CostWeights(), 1, 1,
                                     family.ROOT_ITERATIONS)
    np.testing.assert_allclose(np.asarray(x.q[::2]), np.asarray(roots.x.q), rtol=0, atol=1e-12)
    # the branches: from their parent's tail, the goal turned from the parent's (by hand)
    tasks_now, _ = segments_lib.initial_states(ch, segs, x, 0)
    child = jax.tree.map(lambda a: a[1::2], tasks_now)
    x0 = family.shifted(jax.tree.map(lambda a: a[::2], x), np.asarray(segs.branch_step)[1::2])
    ref = goal_family.solve_toward(prob, ch, child, CostWeights(), x0, np.asarray(tasks_now.goal)[::2],
                                   np.asarray(tasks_now.heading)[::2], 1, 1, 2)
    np.testing.assert_allclose(np.asarray(x.q[1::2]), np.asarray(ref.x.q), rtol=0, atol=1e-12)
    assert np.all(np.asarray(segs.branch_step)[1::2] >= 1)
