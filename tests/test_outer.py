"""The compiled outer step (outer.py) and the training loop (training.py) on the tiny
hopper: 2 trials × 2 segments, T = 5, a 2 × 8 policy.

Checks: one compilation across iterations (the jit cache holds one entry and the
function is traced once); resuming from a checkpoint gives bit-identical results to an
uninterrupted run (same compiled function, keys from fold_in(seed, k)); branched
segments start on their parent's trajectory; the coupling switches on after warm-up.
"""

import jax
import numpy as np
import pytest

from cio_jax import devices
from cio_jax.joint import checkpoint, outer, policy, regression, segments, training

T = 5
SEED = 3


def counted_step(s):
    """The jitted outer step of setup `s` and the list it appends to on every trace."""
    traces = []

    def counted(state, key):
        traces.append(1)
        return outer.outer_step(s, state, key)

    return devices.on_mesh(jax.jit(counted)), traces  # as compiled_outer_step: one placement per call


@pytest.fixture(scope="module")
def setup(hopper):
    cfg = outer.OuterConfig(horizon=T, n_memory=1, to_iterations=1, warmup=2, fit_warmup=1,
                            policy=policy.PolicyConfig(hidden=8, layers=2),
                            regression=regression.RegressionConfig(learning_rate=1e-3, batch_size=8, epochs=1))
    segs = segments.make_segments(hopper, jax.random.PRNGKey(0), 2, 1, T, distance=0.3)
    s = outer.make_setup(hopper, cfg, segs)
    step, traces = counted_step(s)
    state0 = outer.init_state(s, jax.random.PRNGKey(1))
    return dict(setup=s, step=step, traces=traces, state0=state0)


@pytest.fixture(scope="module")
def uninterrupted(setup):
    rows = []
    final = training.train(setup["step"], setup["state0"], SEED, 3, lambda st, row: rows.append(row))
    return final, rows


def test_compiles_once(setup, uninterrupted):
    assert len(setup["traces"]) == 1
    assert setup["step"]._cache_size() == 1


def test_metrics_and_warmup(uninterrupted):
    final, rows = uninterrupted
    assert int(final.iteration) == 3
    assert [r["alpha"] for r in rows] == [0.0, 0.0, 10.0]  # warmup = 2 outer steps
    assert rows[1]["coupling_cost_mean"] == 0.0 and rows[2]["coupling_cost_mean"] > 0.0
    assert [r["fitted"] for r in rows] == [False, True, True] and rows[0]["regression_loss"] is None
    for r in rows:
        assert all(np.isfinite(v) for v in r.values() if v is not None)
    assert rows[-1]["gain_rms"] > 0.0


def test_resume_equals_uninterrupted(setup, uninterrupted, tmp_path):
    final, _ = uninterrupted
    half = training.train(setup["step"], setup["state0"], SEED, 1)
    checkpoint.save(tmp_path / "ckpt.msgpack", half, {"iteration": 1})
    restored, meta = checkpoint.load(tmp_path / "ckpt.msgpack", setup["state0"])
    assert meta["iteration"] == 1
    resumed = training.train(setup["step"], restored, SEED, 3)
    for a, b in zip(jax.tree.leaves(final), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(setup["traces"]) == 1  # the restored state did not trigger a recompile


def test_branches_start_on_parent(setup, uninterrupted, hopper):
    final, _ = uninterrupted
    segs = setup["setup"].segments
    tasks, ptask = segments.initial_states(hopper, segs, final.x, 1)
    for i in np.flatnonzero(np.asarray(segs.parent) >= 0):
        p, b = int(segs.parent[i]), int(segs.branch_step[i])
        np.testing.assert_allclose(tasks.q_init[i], final.x.q[p, b])
        np.testing.assert_allclose(ptask.f_prev[i], final.x.f[p, b - 1])
        np.testing.assert_allclose(ptask.r_init[i], final.x.r[p, b])
        # the goal keeps its offset from the new start
        start = tasks.q_init[i][:2]
        np.testing.assert_allclose(np.linalg.norm(tasks.goal[i][:2] - start), 0.3, rtol=1e-6)
    roots = np.flatnonzero(np.asarray(segs.parent) < 0)
    np.testing.assert_allclose(tasks.q_init[roots], np.broadcast_to(hopper.reference_qpos, (roots.size, hopper.nq)))


@pytest.mark.slow  # 34 s cold: a second outer step compiled (make test-slow)
def test_gains_every_reuses_between_recomputes(setup):
    """gains_every = 2, counted from the first fitted step (fit_start = 1): `outer.gains`
    computes a_s at outer steps 1 and 3 and hands back the previous gains, bit for bit, at
    step 2 (its `lax.cond`; only the gains are compiled here, not another outer step)."""
    import dataclasses

    import jax.numpy as jnp

    base = setup["setup"]
    cfg = dataclasses.replace(base.config, gains_every=2)
    s = outer.make_setup(base.ch, cfg, base.segments)
    st = setup["state0"]
    params = outer.task_params(s, st, jax.random.PRNGKey(0), cfg.alpha)
    previous = jnp.full_like(st.gains, 7.0)

    @jax.jit
    def gains_at_step(k):
        state = st._replace(iteration=k, gains=previous)
        return outer.gains(s, state, state.x, params, lambda: outer.factors(s, state.x, params))

    g1, g2, g3 = (np.asarray(gains_at_step(jnp.asarray(k, jnp.int32))) for k in (1, 2, 3))
    assert np.all(np.isfinite(g1)) and np.any(g1 != 7.0)
    np.testing.assert_array_equal(g2, 7.0)
    np.testing.assert_array_equal(g3, g1)  # the same x and params: the same gains
    with pytest.raises(ValueError, match="gains_every"):
        dataclasses.replace(base.config, gains_every=0).validate()


@pytest.mark.slow  # compiles another outer step (about 40 s alone)
def test_simultaneous_order_compiles_once_and_resumes(setup, tmp_path):
    """order='simultaneous' (one shared linearisation): one trace across steps and a
    bit-identical resume, as the default order."""
    import dataclasses

    base = setup["setup"]
    s = outer.make_setup(base.ch, dataclasses.replace(base.config, order="simultaneous", gains_every=2),
                         base.segments)
    step, traces = counted_step(s)
    rows = []
    final = training.train(step, setup["state0"], SEED, 3, lambda st, row: rows.append(row))
    half = training.train(step, setup["state0"], SEED, 1)
    checkpoint.save(tmp_path / "ckpt.msgpack", half, {"iteration": 1})
    restored, _ = checkpoint.load(tmp_path / "ckpt.msgpack", setup["state0"])
    resumed = training.train(step, restored, SEED, 3)
    for a, b in zip(jax.tree.leaves(final), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(traces) == 1
    assert rows[2]["coupling_cost_mean"] > 0.0
    assert all(np.isfinite(v) for r in rows for v in r.values() if v is not None)
    with pytest.raises(ValueError, match="order"):
        dataclasses.replace(base.config, order="random").validate()


def test_fit_warmup_skips_the_early_fit(setup, uninterrupted):
    """fit_warmup = 1 with warmup = 2: step 0 is CIO alone — policy, optimiser state and
    gains exactly the initial ones, no regression loss — and step 1 fits (the normaliser is
    set from its data, gains non-zero); one compiled function serves both (test_compiles_once)."""
    import dataclasses

    st0 = setup["state0"]
    after0 = training.train(setup["step"], st0, SEED, 1)
    for a, b in zip(jax.tree.leaves((after0.policy, after0.opt_state, after0.gains)),
                    jax.tree.leaves((st0.policy, st0.opt_state, st0.gains))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.any(np.asarray(after0.x.q) != np.asarray(st0.x.q))  # the TO did run
    final, _ = uninterrupted
    assert np.any(np.asarray(final.gains) != 0.0)
    assert np.any(np.asarray(final.policy.norm.s_std) != 1.0)
    assert outer.fit_start(setup["setup"].config) == 1
    with pytest.raises(ValueError, match="fit_warmup"):
        dataclasses.replace(setup["setup"].config, fit_warmup=0).validate()
