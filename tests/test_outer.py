"""The compiled outer step (outer.py) and the training loop (training.py) on the tiny
hopper: 2 trials × 2 segments, T = 5, a 2 × 8 policy.

Checks: one compilation across iterations (the jit cache holds one entry and the
function is traced once); resuming from a checkpoint gives bit-identical results to an
uninterrupted run (same compiled function, keys from fold_in(seed, k)); branched
segments start on their parent's trajectory; the coupling switches on after warm-up.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax import checkpoint, outer, policy, regression, segments, training

T = 5
SEED = 3


@pytest.fixture(scope="module")
def setup(hopper):
    cfg = outer.OuterConfig(horizon=T, n_memory=1, to_iterations=1, warmup=1,
                            policy=policy.PolicyConfig(hidden=8, layers=2),
                            regression=regression.RegressionConfig(learning_rate=1e-3, batch_size=8, epochs=1))
    segs = segments.make_segments(hopper, jax.random.PRNGKey(0), 2, 1, T, distance=0.3)
    s = outer.make_setup(hopper, cfg, segs)
    traces = []

    def counted(state, key):
        traces.append(1)
        return outer.outer_step(s, state, key)

    step = jax.jit(counted)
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
    assert [r["alpha"] for r in rows] == [0.0, 10.0, 10.0]  # warmup = 1 outer step
    assert rows[0]["coupling_cost_mean"] == 0.0 and rows[1]["coupling_cost_mean"] > 0.0
    for r in rows:
        assert all(np.isfinite(v) for v in r.values())
    assert rows[-1]["gain_rms"] > 0.0


def test_resume_equals_uninterrupted(setup, uninterrupted, tmp_path):
    final, _ = uninterrupted
    half = training.train(setup["step"], setup["state0"], SEED, 1)
    checkpoint.save(tmp_path / "ckpt.pkl", half, {"iteration": 1})
    restored, meta = checkpoint.load_like(tmp_path / "ckpt.pkl", setup["state0"])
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


def test_gains_every_reuses_between_recomputes(setup):
    """gains_every = 2: the gains of step 0 are computed, step 1 keeps them exactly,
    step 2 recomputes them (different trajectories, different gains)."""
    import dataclasses

    base = setup["setup"]
    cfg = dataclasses.replace(base.config, gains_every=2)
    s = outer.make_setup(base.ch, cfg, base.segments)
    step = outer.compiled_outer_step(s)
    st = setup["state0"]
    seen = []
    for k in range(3):
        st, _ = step(st, outer.iteration_key(SEED, k))
        seen.append(np.asarray(st.gains))
    assert np.any(seen[0] != 0.0)
    np.testing.assert_array_equal(seen[1], seen[0])
    assert np.max(np.abs(seen[2] - seen[1])) > 0.0
    with pytest.raises(ValueError, match="gains_every"):
        dataclasses.replace(base.config, gains_every=0).validate()


def test_simultaneous_order_compiles_once_and_resumes(setup, tmp_path):
    """order='simultaneous' (one shared linearisation): one trace across steps and a
    bit-identical resume, as the default order."""
    import dataclasses

    base = setup["setup"]
    s = outer.make_setup(base.ch, dataclasses.replace(base.config, order="simultaneous", gains_every=2),
                         base.segments)
    traces = []

    def counted(state, key):
        traces.append(1)
        return outer.outer_step(s, state, key)

    step = jax.jit(counted)
    rows = []
    final = training.train(step, setup["state0"], SEED, 3, lambda st, row: rows.append(row))
    half = training.train(step, setup["state0"], SEED, 1)
    checkpoint.save(tmp_path / "ckpt.pkl", half, {"iteration": 1})
    restored, _ = checkpoint.load_like(tmp_path / "ckpt.pkl", setup["state0"])
    resumed = training.train(step, restored, SEED, 3)
    for a, b in zip(jax.tree.leaves(final), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(traces) == 1
    assert rows[1]["coupling_cost_mean"] > 0.0 and all(np.isfinite(v) for r in rows for v in r.values())
    with pytest.raises(ValueError, match="order"):
        dataclasses.replace(base.config, order="random").validate()


def test_fit_warmup_skips_the_early_fit(setup):
    """fit_warmup = 1 with warmup = 3: steps 0 and 1 are CIO alone (policy, optimiser state
    and gains exactly the initial ones, no regression loss), step 2 fits (the normaliser is
    set from its data, gains non-zero), and the trajectories of a CIO-only step equal
    those of the default's (its TO does not depend on the network while α = 0)."""
    import dataclasses

    base = setup["setup"]
    cfg = dataclasses.replace(base.config, warmup=3)
    late = outer.make_setup(base.ch, dataclasses.replace(cfg, fit_warmup=1), base.segments)
    st0 = setup["state0"]
    rows = []
    final = training.train(outer.compiled_outer_step(late), st0, SEED, 3, lambda st, row: rows.append((st, row)))
    ref = training.train(setup["step"], st0, SEED, 1)  # the module's setup: α = 0 in step 0 too
    for st, row in rows[:2]:
        assert not row["fitted"] and row["regression_loss"] is None
        for a, b in zip(jax.tree.leaves((st.policy, st.opt_state, st.gains)),
                        jax.tree.leaves((st0.policy, st0.opt_state, st0.gains))):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(rows[0][0].x.q), np.asarray(ref.x.q))
    assert rows[2][1]["fitted"] and np.isfinite(rows[2][1]["regression_loss"])
    assert np.any(np.asarray(final.gains) != 0.0)
    assert np.any(np.asarray(final.policy.norm.s_std) != 1.0)
    assert outer.fit_start(late.config) == 2
    with pytest.raises(ValueError, match="fit_warmup"):
        dataclasses.replace(cfg, fit_warmup=0).validate()
