"""The goal sweep (goal_sweep.py, `outer.goal_sweep`): geometry against closed forms, the
outer step's goals against the rotation (its one compilation across a sweeping run:
test_replay.py, whose set-up sweeps too).

Tolerances: 1e-12 for float64 geometry (a few flops of round-off on unit-scale vectors).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax import goal_sweep, outer, segments


def _angle(a, b):
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.arccos(np.clip(cos, -1.0, 1.0))


def test_axes_are_unit_and_perpendicular(swimmer, hopper):
    segs = segments.make_segments(swimmer, jax.random.PRNGKey(0), 4, 2, 5)
    axis, offset = np.asarray(segs.sweep_axis), np.asarray(segs.offset)
    np.testing.assert_allclose(np.linalg.norm(axis, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(axis * offset, axis=1), 0.0, atol=1e-12)
    assert len({tuple(np.round(a, 6)) for a in axis}) == axis.shape[0]  # drawn per segment
    flat = np.asarray(segments.make_segments(hopper, jax.random.PRNGKey(0), 4, 2, 5).sweep_axis)
    np.testing.assert_array_equal(np.abs(flat), np.tile([0.0, 0.0, 1.0], (12, 1)))  # walkers: ±z


def test_axes_leave_the_other_draws_unchanged(swimmer):
    """The axes come from a key of their own: goals and branch steps are those drawn before
    the sweep existed (earlier runs reproduce)."""
    key = jax.random.PRNGKey(5)
    segs = segments.make_segments(swimmer, key, 3, 1, 6)
    k_goal, _ = jax.random.split(key)
    from cio_jax import tasks

    sampled = tasks.sample_tasks(swimmer, k_goal, 6)
    start = tasks._root_position(swimmer, np.asarray(swimmer.reference_qpos))
    np.testing.assert_allclose(segs.offset, np.asarray(sampled.goal) - start, atol=1e-12)


def test_rotation_turns_offsets_by_the_angle():
    """Rodrigues about a perpendicular unit axis: length kept, turned by exactly the angle,
    still perpendicular to the axis; a quarter turn is axis × offset."""
    rng = np.random.default_rng(0)
    o = rng.normal(size=(5, 3))
    u = np.cross(o, rng.normal(size=(5, 3)))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for angle in (0.0, 0.3, 2.0):
        r = np.asarray(goal_sweep.rotate(jnp.asarray(o), jnp.asarray(u), angle))
        np.testing.assert_allclose(np.linalg.norm(r, axis=1), np.linalg.norm(o, axis=1), atol=1e-12)
        np.testing.assert_allclose(_angle(o, r), angle, atol=1e-7)  # arccos near 0: ~sqrt(eps)
        np.testing.assert_allclose(np.sum(r * u, axis=1), 0.0, atol=1e-12)
    quarter = np.asarray(goal_sweep.rotate(jnp.asarray(o), jnp.asarray(u), np.pi / 2))
    np.testing.assert_allclose(quarter, np.cross(u, o), atol=1e-12)


def test_sweep_angle_starts_at_k0():
    got = [float(goal_sweep.sweep_angle(k, 2.0, 3)) for k in range(6)]
    np.testing.assert_allclose(got, np.deg2rad([0, 0, 0, 0, 2, 4]), atol=1e-15)


@pytest.fixture(scope="module")
def swept(hopper):
    """The hopper set-up of test_outer with goals turning 5° a step from step 1 on."""
    from test_outer import T
    from cio_jax import policy, regression

    cfg = outer.OuterConfig(horizon=T, n_memory=1, to_iterations=1, warmup=2, fit_warmup=1, goal_sweep=5.0,
                            policy=policy.PolicyConfig(hidden=8, layers=2),
                            regression=regression.RegressionConfig(learning_rate=1e-3, batch_size=8, epochs=1))
    segs = segments.make_segments(hopper, jax.random.PRNGKey(0), 2, 1, T, distance=0.3)
    return outer.make_setup(hopper, cfg, segs)


def test_task_goals_follow_the_sweep(swept):
    """The goals an outer step optimises: the fixed ones up to the first fitted step (k₀ = 1
    here), then each turned 5° a step about ±z (the hopper's goals are horizontal); trial
    roots start at the reference pose, so their goal is start + the turned offset."""
    s = swept
    state = outer.init_state(s, jax.random.PRNGKey(1))
    offsets = [np.asarray(outer.segments_at(s, jnp.asarray(k)).offset) for k in range(4)]
    np.testing.assert_array_equal(offsets[0], np.asarray(s.segments.offset))
    np.testing.assert_array_equal(offsets[1], offsets[0])
    for k in (2, 3):
        np.testing.assert_allclose(_angle(offsets[0][:, :2], offsets[k][:, :2]), np.deg2rad(5.0 * (k - 1)),
                                   atol=1e-7)
        np.testing.assert_allclose(offsets[k][:, 2], 0.0, atol=1e-12)
    roots = segments.root_trials(s.segments)
    params = outer.task_params(s, state._replace(iteration=jnp.asarray(3)), jax.random.PRNGKey(0), 0.0)
    unswept = outer.task_params(s, state._replace(iteration=jnp.asarray(0)), jax.random.PRNGKey(0), 0.0)
    np.testing.assert_allclose(np.asarray(params.cost.task.goal)[roots] - np.asarray(unswept.cost.task.goal)[roots],
                               offsets[3][roots] - offsets[0][roots], atol=1e-12)


def test_bad_sweep_config_is_refused(swept, hopper):
    for bad, field in (({"goal_sweep": -1.0}, "goal_sweep"), ({"goal_sweep_start": -2}, "goal_sweep_start")):
        with pytest.raises(ValueError, match=field):
            dataclasses.replace(swept.config, **bad).validate()
    no_axes = swept.segments._replace(sweep_axis=None)
    with pytest.raises(ValueError, match="sweep_axis"):
        outer.make_setup(hopper, swept.config, no_axes)
