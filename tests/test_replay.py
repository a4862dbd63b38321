"""The replay buffer of the outer step (`outer.replay`, `outer.Replay`) on test_outer's tiny
hopper: a ring buffer of the last R passes' noisy samples, filled only in fitted steps,
holding exactly (s + ε, a + a_s ε) of each pass; one compilation; refused with mirrors.
The goals sweep (5° a step), as with replay in use: one compiled step serves both.

Tolerance 1e-12: the stored samples and their recomputation are the same float64 sums.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax import outer, policy, regression, segments, training
from test_outer import SEED, T, counted_step


@pytest.fixture(scope="module")
def replaying(hopper):
    cfg = outer.OuterConfig(horizon=T, n_memory=1, to_iterations=1, warmup=2, fit_warmup=1, replay=2, goal_sweep=5.0,
                            policy=policy.PolicyConfig(hidden=8, layers=2),
                            regression=regression.RegressionConfig(learning_rate=1e-3, batch_size=8, epochs=1))
    segs = segments.make_segments(hopper, jax.random.PRNGKey(0), 2, 1, T, distance=0.3)
    s = outer.make_setup(hopper, cfg, segs)
    step, traces = counted_step(s)
    rows = []
    state3 = training.train(step, outer.init_state(s, jax.random.PRNGKey(1)), SEED, 3, lambda st, r: rows.append(r))
    state4 = training.train(step, state3, SEED, 4, lambda st, r: rows.append(r))
    return dict(setup=s, step=step, traces=traces, state3=state3, state4=state4, rows=rows)


def test_ring_buffer_fills_in_fitted_steps(replaying):
    """fit_start = 1: steps 1, 2, 3 store (count 3); with R = 2 step 3 overwrote slot 0,
    slot 1 still holds step 2's samples; one trace for all, finite metrics."""
    s3, s4 = replaying["state3"].replay, replaying["state4"].replay
    assert len(replaying["traces"]) == 1 and replaying["step"]._cache_size() == 1
    assert int(s3.count) == 2 and int(s4.count) == 3
    assert all(np.isfinite(v) for r in replaying["rows"] for v in r.values() if v is not None)
    m = 4 * T  # N = 4 segments
    assert s4.inputs.shape[:2] == (2, m)
    np.testing.assert_array_equal(np.asarray(s4.inputs[1]), np.asarray(s3.inputs[1]))
    assert np.any(np.asarray(s4.inputs[0]) != np.asarray(s3.inputs[0]))


def test_stored_samples_are_the_pass_samples(replaying):
    """Slot 0 after step 3 = the noisy samples of step 3's trajectories: s + ε and
    a + a_s ε with that step's ε and its new gains."""
    s, st3, st4 = replaying["setup"], replaying["state3"], replaying["state4"]
    k_noise, _ = jax.random.split(outer.iteration_key(SEED, 3))
    params = outer.task_params(s, st3, k_noise, outer.coupling_weight(s, st3.iteration))
    clean = outer._samples(s, st4.x, params)
    expected = regression.noisy_samples(clean.inputs, clean.targets, params.noise.reshape(clean.inputs.shape),
                                        st4.gains.reshape(-1, *st4.gains.shape[-2:]))
    np.testing.assert_allclose(np.asarray(st4.replay.inputs[0]), np.asarray(expected.inputs), atol=1e-12)
    np.testing.assert_allclose(np.asarray(st4.replay.targets[0]), np.asarray(expected.targets), atol=1e-12)


def test_replay_refused_with_mirrors(replaying):
    with pytest.raises(ValueError, match="replay"):
        dataclasses.replace(replaying["setup"].config, mirror=("y",)).validate()
    with pytest.raises(ValueError, match="replay"):
        dataclasses.replace(replaying["setup"].config, replay=-1).validate()
