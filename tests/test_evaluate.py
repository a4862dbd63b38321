"""Test cases and rollout metrics of cio-eval (evaluate.py) on the swimmer, whose root
body sits at qpos[0:3] (free joint at the torso's origin), so positions are known exactly.

Oracles: the geometry of the drawn test cases (first goal `distance` from the start,
second goal `distance` from the first, the jump at `switch_step`; exact up to rounding,
1e-9 for the forward kinematics); metrics of a hand-made rollout with known distances
(1e-12) and known RMS root force.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.evaluation import evaluate
from cio_jax.execution import execute


def test_test_cases_geometry(swimmer):
    cases = evaluate.make_test_cases(swimmer, jax.random.PRNGKey(0), 6, 10, 4, distance=1.0)
    start = np.asarray(cases.q_init)[:, 0:3]
    goals = np.asarray(cases.goals)
    assert goals.shape == (6, 10, 3) and cases.switch_step == 4
    np.testing.assert_allclose(np.linalg.norm(goals[:, 0] - start, axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(goals[:, -1] - goals[:, 0], axis=1), 1.0, atol=1e-9)
    assert np.all(goals[:, :4] == goals[:, :1]) and np.all(goals[:, 4:] == goals[:, -1:])
    # start poses differ from the reference (held out) but only in the joints
    ref = np.asarray(swimmer.reference_qpos)
    assert np.all(np.abs(np.asarray(cases.q_init)[:, 7:] - ref[7:]).max(axis=1) > 0)
    np.testing.assert_array_equal(np.asarray(cases.q_init)[:, :7], np.tile(ref[:7], (6, 1)))


@pytest.mark.parametrize("kwargs, field", [(dict(n_rollouts=0), "n_rollouts"), (dict(switch_step=10), "switch_step")])
def test_test_cases_reject_bad_sizes(swimmer, kwargs, field):
    args = dict(n_rollouts=2, steps=10, switch_step=4) | kwargs
    with pytest.raises(ValueError, match=field):
        evaluate.make_test_cases(swimmer, jax.random.PRNGKey(0), **args)


def test_rollout_metrics_of_a_known_path(swimmer):
    cases = evaluate.make_test_cases(swimmer, jax.random.PRNGKey(1), 2, 6, 3, distance=1.0)
    g1, g2 = np.asarray(cases.goals[:, 0]), np.asarray(cases.goals[:, -1])
    q = np.tile(np.asarray(cases.q_init)[:, None], (1, 7, 1))
    # rollout 0 reaches the first goal at the jump and ends 0.1 m short of the second;
    # rollout 1 never moves
    q[0, 3:, 0:3] = g1[0]
    q[0, 6, 0:3] = g2[0] + np.array([0.1, 0.0, 0.0])
    forces = jnp.asarray([[0.0, 0.0, 0.0, 0.0, 0.0, 2.0], [1.0] * 6])
    info = execute.StepInfo(root_force_ratio=forces, root_height=jnp.zeros((2, 6)),
                            residual=jnp.zeros((2, 6)), tracking=jnp.zeros((2, 6)))
    rm = evaluate.rollout_metrics(swimmer, execute.Rollout(q=jnp.asarray(q), info=info), cases, 0.2)
    start = np.asarray(cases.q_init)[1, 0:3]
    np.testing.assert_allclose(rm.final_goal_distance, [0.1, np.linalg.norm(start - g2[1])], atol=1e-12)
    np.testing.assert_array_equal(rm.success, [True, False])
    np.testing.assert_allclose(rm.first_goal_distance, [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(rm.root_force_ratio, [np.sqrt(4.0 / 6.0), 1.0], atol=1e-12)
    assert not rm.fell.any() and np.isnan(rm.min_height_ratio).all()  # swimmers cannot fall


def test_reference_cache_solves_once_per_case_set(swimmer, tmp_path, monkeypatch):
    """cio-eval's reference cache: the first call solves (here a stand-in solver that counts
    its calls) and stores, the second with the same cases, sizes and weights loads the same
    arrays without solving; other cases or other weights miss."""
    from cio_jax.cio.costs import CostWeights
    from cio_jax.model.trajectory import Trajectory

    calls = []

    def fake_solve(ch, cases, horizon, n_memory, iterations, weights, c0, ramp):
        calls.append(1)
        n = cases.q_init.shape[0]
        rng = np.random.default_rng(len(calls))
        return Trajectory(q=jnp.asarray(rng.normal(size=(n, horizon + 1, ch.nq))),
                          f=jnp.zeros((n, horizon + 1, ch.n_contacts, 3)), r=jnp.zeros((n, horizon + 1, 0)))

    monkeypatch.setattr(evaluate, "reference_trajectories", fake_solve)
    cases = evaluate.make_test_cases(swimmer, jax.random.PRNGKey(0), 2, 10, 5)
    args = (swimmer, cases, 5, 7)
    first, hit1 = evaluate.cached_reference_trajectories(tmp_path, *args)
    again, hit2 = evaluate.cached_reference_trajectories(tmp_path, *args)
    assert (hit1, hit2, len(calls)) == (False, True, 1)
    np.testing.assert_array_equal(np.asarray(first.q), np.asarray(again.q))
    other = evaluate.make_test_cases(swimmer, jax.random.PRNGKey(1), 2, 10, 5)
    assert not evaluate.cached_reference_trajectories(tmp_path, swimmer, other, 5, 7)[1]
    assert not evaluate.cached_reference_trajectories(tmp_path, *args, CostWeights(torque=2.0))[1]
    assert len(calls) == 3 and len(list(tmp_path.glob("*.npz"))) == 3
    assert not evaluate.cached_reference_trajectories(None, *args)[1] and len(calls) == 4  # no cache: solves


def test_training_task_medians_skip_non_finite_rollouts():
    """cio-eval's training-task summary: a diverged (NaN / inf) execution is left out of the
    median (it is counted apart and fails), so eval.json stays valid JSON."""
    finite_median = evaluate.finite_median
    assert finite_median([0.3, np.nan, 0.1, np.inf, 0.2]) == pytest.approx(0.2)
    assert finite_median([np.nan, np.nan]) is None
    assert finite_median(np.array([[1.0, 2.0], [3.0, 4.0]])) == pytest.approx(2.5)


def test_diverged_rollouts(swimmer):
    """A rollout that blew up (a non-finite pose, or a coordinate moving at or above
    hard_physics.MAX_SPEED between two control steps) is flagged; a steady one, and one
    just below the speed bound, are not. Exact: the speeds are built from the bound."""
    from cio_jax.execution.hard_physics import MAX_SPEED

    q = np.tile(np.asarray(swimmer.reference_qpos), (4, 6, 1))
    q[1, 3:, 8] += 0.99 * MAX_SPEED * swimmer.dt  # fast, but under the bound
    q[2, 4:, 9] += 1e38  # finite, astronomically large (cio-eval's curve saw 2.8e38 rad)
    q[3, 5, 7] = np.nan
    np.testing.assert_array_equal(evaluate.diverged(swimmer, q), [False, False, True, True])


def test_falls_are_a_walkers_root_below_the_fall_ratio(biped, swimmer):
    """`evaluate.fell`, as every fall count uses it: a walker fell when its lowest root
    height is below 0.7 × its standing height at some step; a swimmer never falls."""
    h = biped.standing_height
    roots = np.zeros((3, 4, 3))
    roots[..., 2] = h
    roots[1, 2, 2] = 0.69 * h  # one step below the ratio
    roots[2, :, 2] = 0.71 * h  # low, never below it
    np.testing.assert_array_equal(evaluate.fell(biped, roots), [False, True, False])
    np.testing.assert_array_equal(evaluate.fell(swimmer, roots), [False, False, False])
