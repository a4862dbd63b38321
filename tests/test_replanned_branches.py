"""The re-planned branches sample source (experimental/replanned_branches.py) on the
tiny hopper: 1 trial × 2 segments, T = 6, a 2 × 8 policy.

Checks (exact bookkeeping, and the pin's give for the re-planned state):
  * the samples have the core's layout [N·T, ds | da];
  * in the warm-up (α = 0) every sample is X̄'s own (the source is off);
  * with the coupling on, the samples before each segment's branch step b are X̄'s own,
    and the re-planned sample at b sees the state the *policy* reached after b control
    steps (`execute.visited_states`): its s equals that state's observation up to the
    pin's give (|gradient| / W, measured below 1e-3 on this hopper, bound 1e-2 of the
    observation's scale), and differs from X̄'s s^b (the policy does not follow X̄ exactly);
  * a bad setting names its field.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.execution import execute
from cio_jax.experimental.replanned_branches import ReplannedBranches
from cio_jax.joint import observation, outer, policy, segments

T, MAX_STEPS = 6, 3


@pytest.fixture(scope="module")
def case(hopper):
    cfg = outer.OuterConfig(horizon=T, n_memory=1, to_iterations=1, warmup=2,
                            policy=policy.PolicyConfig(hidden=8, layers=2))
    segs = segments.make_segments(hopper, jax.random.PRNGKey(0), 1, 1, T, distance=0.3)
    setup = outer.make_setup(hopper, cfg, segs)
    state = outer.init_state(setup, jax.random.PRNGKey(1))
    source = ReplannedBranches(MAX_STEPS, iterations=2)
    key = jax.random.PRNGKey(3)

    def run(alpha):
        params = outer.task_params(setup, state, jax.random.PRNGKey(2), alpha)
        return source(setup, state.x, params, None, key), outer.samples(setup, state.x, params), params

    on = jax.jit(lambda: run(10.0))()
    off = jax.jit(lambda: run(0.0))()
    branch = np.asarray(jax.random.randint(key, (2,), 1, MAX_STEPS + 1))
    return setup, state, on, off, branch


@pytest.mark.slow  # the source compiled twice (α on and off): ~2 min on 2 cores
def test_layout_and_warmup(case):
    setup, _, _, (samples, clean, _), _ = case
    ds, da = setup.sizes
    assert samples.inputs.shape == (2 * T, ds) and samples.targets.shape == (2 * T, da)
    np.testing.assert_array_equal(samples.inputs, clean.inputs)
    np.testing.assert_array_equal(samples.targets, clean.targets)


@pytest.mark.slow
def test_replans_from_the_policy_state(case):
    setup, state, (samples, clean, params), _, branch = case
    ch, cfg = setup.ch, setup.config
    s_new = np.asarray(samples.inputs).reshape(2, T, -1)
    s_bar = np.asarray(clean.inputs).reshape(2, T, -1)
    for i, b in enumerate(branch):
        np.testing.assert_array_equal(s_new[i, :b], s_bar[i, :b])
        take = lambda a: a[i]  # noqa: E731
        goal, heading = take(params.cost.task.goal), take(params.cost.task.heading)
        start = execute.ExecState(q=state.x.q[i, 0], v_prev=take(params.ptask.v_prev),
                                  f_prev=take(params.ptask.f_prev), r=state.x.r[i, 0])
        vis = execute.visited_states(ch, cfg.policy, setup.execution, setup.weights, state.policy, start,
                                     jnp.tile(goal, (MAX_STEPS, 1)), jnp.full((MAX_STEPS,), heading))
        st = jax.tree.map(lambda a: a[b], vis)
        s_policy = np.asarray(observation.observe(ch, st.q, st.r, st.v_prev, st.f_prev, goal, heading))
        scale = np.abs(s_policy).max()
        assert np.abs(s_new[i, b] - s_policy).max() < 1e-2 * scale
        assert np.abs(s_bar[i, b] - s_policy).max() > 10 * np.abs(s_new[i, b] - s_policy).max()


@pytest.mark.parametrize("kwargs, field", [({"max_steps": 0}, "replanned_branches"),
                                           ({"max_steps": 2, "iterations": 0}, "replanned_iterations")])
def test_bad_settings_name_their_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ReplannedBranches(**kwargs)
