"""cio-train's last phase (execution/imitation.py) on the tiny hopper: 2 segments, T = 10.

Slow: the phase compiles a rollout of re-plans, its coupled twin and the policy's own
rollout (minutes on 2 cores).

  * The fit reproduces re-planning: a network fitted to re-planning's executions of the
    training segments, acting alone in the same T = 1 execution, follows re-planning's
    executed root path to `FOLLOW_TOL` (median gap measured 5.1 mm; 3.1 mm without the
    kicked executions in its data), where a random network of the same size drifts
    `RANDOM_FACTOR` × as far or more (measured 26.6 mm: 5.3×).
  * A coupled DAgger round adds its kept labels to the data, and the phase reports each
    stage (fit, round, the policy alone); the kicked executions' labels are in the first
    fit's data (the phase runs with `kicked=1` and a decayed step).
  * Kicked starts (`imitation.kicked`): σ m/s on the root's horizontal velocity and nothing
    else (fast); refused, naming the field, for a character that does not walk.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.checks import ConfigError
from cio_jax.evaluation import evaluate
from cio_jax.execution import execute, imitation
from cio_jax.joint import coupling, observation, outer, policy, regression, segments

T = 10
FOLLOW_TOL = 0.01  # m, median over segments and steps of |root(policy) − root(re-planning)|: 2× measured
RANDOM_FACTOR = 3.0


@pytest.fixture(scope="module")
def phase(hopper):
    cfg = outer.OuterConfig(horizon=T, n_memory=1, policy=policy.PolicyConfig(hidden=32, layers=2),
                            regression=regression.RegressionConfig(batch_size=8))
    setup = outer.make_setup(hopper, cfg, segments.make_segments(hopper, jax.random.PRNGKey(0), 2, 0, T, 0.3))
    state = outer.init_state(setup, jax.random.PRNGKey(1))
    config = imitation.ImitationConfig(epochs=600, iterations=10, rounds=1, max_cost_ratio=1e6, kicked=1, kick=0.05,
                                       final_learning_rate=1e-5)
    segs = imitation.Segments(setup, state, execute.ExecConfig(), config)
    stages = []
    pol = imitation.imitate(segs, state.policy, jax.random.PRNGKey(2), on_stage=stages.append)
    return hopper, segs, state, pol, stages


def _root_gap(ch, q, ref):
    return np.median(np.linalg.norm(evaluate.root_positions(ch, q)[..., :2]
                                    - evaluate.root_positions(ch, ref)[..., :2], axis=-1))


@pytest.mark.slow  # both tests: 5 min cold on 2 cores, mostly compiling
def test_the_fitted_policy_follows_replanning(phase):
    ch, segs, state, pol, stages = phase
    expert_q = stages[0].q
    assert stages[0].labels_kept == 2 * T  # every re-plan of these easy segments is data
    fitted = _root_gap(ch, segs.policy_executions(segs.setup.config.policy, pol), expert_q)
    fresh = imitation.new_policy(segs.setup.config.policy, imitation.samples(segs.rollouts()),
                                 jax.random.PRNGKey(3), state.policy.norm.a_mean.dtype)
    untrained = _root_gap(ch, segs.policy_executions(segs.setup.config.policy, fresh), expert_q)
    assert fitted <= FOLLOW_TOL, (fitted, untrained)
    assert untrained >= RANDOM_FACTOR * fitted, (fitted, untrained)


@pytest.mark.slow
def test_a_dagger_round_adds_its_labels(phase):
    _, _, _, _, stages = phase
    assert [s.name.split(":")[0] for s in stages] == ["re-planning acts", "DAgger round 1", "the policy alone"]
    assert 2 * T < stages[0].n_samples <= 2 * (2 * T)  # + the kicked executions' kept labels (1 draw)
    assert stages[1].n_samples == stages[0].n_samples + stages[1].labels_kept
    assert stages[1].labels_kept > 0 and np.isfinite(stages[1].train_error)
    assert np.isnan(stages[2].train_error)



def test_a_kick_changes_the_roots_horizontal_velocity_only(biped):
    kicks = imitation.random_kicks(jax.random.PRNGKey(0), 0.1, 3, 5, np.float64)
    assert kicks.shape == (3, 5, 2)
    np.testing.assert_allclose(np.linalg.norm(kicks, axis=-1), 0.1, rtol=1e-12)
    v = np.arange(biped.nv, dtype=np.float64)
    p = outer.PARAM_AXES._replace(ptask=coupling.PolicyTask(v_prev=jnp.asarray(v), f_prev=jnp.zeros((biped.n_contacts, 3)),
                                                             r_init=jnp.zeros(1)))
    out = np.asarray(imitation.kicked_start(biped, p, kicks[0, 0]).ptask.v_prev)
    horizontal = np.asarray(biped.root_dofs)[:2]
    np.testing.assert_array_equal(np.delete(out, horizontal), np.delete(v, horizontal))
    np.testing.assert_allclose(out[horizontal] - v[horizontal], kicks[0, 0], rtol=0, atol=1e-15)


def test_kick_sizes_cycle_over_the_draws():
    """`kick_sizes` = J: draw d is kicked by kick · (d mod J + 1) / J; J = 1 is `kick` for all,
    the same directions as a scalar σ (bit-equal: the same key, the same product)."""
    config = imitation.ImitationConfig(kicked=5, kick=0.1, kick_sizes=2)
    np.testing.assert_allclose(imitation.kick_sizes(config), [0.05, 0.1, 0.05, 0.1, 0.05], rtol=1e-15)
    kicks = imitation.random_kicks(jax.random.PRNGKey(0), imitation.kick_sizes(config), 5, 3, np.float64)
    np.testing.assert_allclose(np.linalg.norm(kicks, axis=-1), np.broadcast_to([[0.05], [0.1]] * 2 + [[0.05]], (5, 3)),
                               rtol=1e-12)
    one = imitation.ImitationConfig(kicked=3, kick=0.1)
    np.testing.assert_array_equal(imitation.random_kicks(jax.random.PRNGKey(0), imitation.kick_sizes(one), 3, 4, np.float64),
                                  imitation.random_kicks(jax.random.PRNGKey(0), 0.1, 3, 4, np.float64))


def test_kicked_starts_need_a_walker(swimmer):
    cfg = outer.OuterConfig(horizon=T, n_memory=1, policy=policy.PolicyConfig(hidden=8, layers=1))
    setup = outer.make_setup(swimmer, cfg, segments.make_segments(swimmer, jax.random.PRNGKey(0), 2, 0, T, 0.3))
    state = outer.init_state(setup, jax.random.PRNGKey(1))
    with pytest.raises(ConfigError, match="imitation.kicked: kicked starts need a walker with a free root"):
        imitation.Segments(setup, state, execute.ExecConfig(), imitation.ImitationConfig(epochs=1, kicked=1))


@pytest.fixture(scope="module")
def chunked_segments(hopper):
    """The hopper's phase on 5 segments in chunks of one (5 > MIN_CHUNKS: a loop over chunks)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("CIO_JAX_TASK_CHUNK", "1")  # read when Segments builds its programs
    n, horizon = 5, 6
    cfg = outer.OuterConfig(horizon=horizon, n_memory=1, policy=policy.PolicyConfig(hidden=8, layers=1))
    setup = outer.make_setup(hopper, cfg, segments.make_segments(hopper, jax.random.PRNGKey(0), n, 0, horizon, 0.3))
    state = outer.init_state(setup, jax.random.PRNGKey(1))
    segs = imitation.Segments(setup, state, execute.ExecConfig(),
                              imitation.ImitationConfig(epochs=1, iterations=2, kicked=1, kick=0.05))
    mp.undo()
    one_vmap = jax.jit(jax.vmap(lambda xi, p, kick: segs._one(xi, imitation.kicked_start(hopper, p, kick), None, None),
                                in_axes=(0, outer.PARAM_AXES, 0)))
    return segs, state, one_vmap


# The phase's re-planning rollouts run in the solver's task chunks: the same labels and
# costs as one vmap over the segments, to rounding amplified through the LM iterations and
# the closed loop (measured: 6e-10 absolute on the biped's labels, 5e-9 relative here;
# 1e-7 is 20x that). The coupling of a DAgger round evaluates the float32 network, whose
# rounding depends on the batch (measured 3.4e-8 on labels of order 0.1-1: 1e-6).


def _assert_equal_rollouts(chunked, ref, atol):
    labels = np.asarray(chunked.labels).reshape(ref.labels.shape)
    np.testing.assert_allclose(labels, np.asarray(ref.labels), rtol=1e-7, atol=atol)
    if hasattr(chunked, "cost"):
        np.testing.assert_allclose(np.asarray(chunked.cost), np.asarray(ref.cost), rtol=1e-7 if atol < 1e-6 else 1e-5)


def test_the_kicked_rollouts_in_task_chunks_equal_one_vmap(chunked_segments):
    """The kicked starts: their draws flattened into the task batch, chunked, and back."""
    segs, _, one_vmap = chunked_segments
    key = jax.random.PRNGKey(3)
    kicks = imitation.random_kicks(key, 0.05, 1, segs.x.q.shape[0], np.float64)
    _assert_equal_rollouts(segs.kicked_rollouts(key), one_vmap(segs.x, segs.params, kicks[0]), 1e-9)


def test_executions_start_at_the_tasks_own_start(chunked_segments):
    """The phase's executions start where the task starts (`mpc.segment_start`: q_init, as a
    test hands the policy its state), not at X̄'s first pose, which the optimiser's soft
    initial condition moves (the biped's by up to 7 mm; here moved by hand by 1 cm): the
    first pose and the first sensed state are the task's."""
    segs, _, one_vmap = chunked_segments
    ch, p, n = segs.setup.ch, segs.params, segs.x.q.shape[0]
    moved = segs.x._replace(q=segs.x.q.at[:, 0, :3].add(0.01))
    roll = one_vmap(moved, p, jnp.zeros((n, 2)))
    task, ptask = p.cost.task, p.ptask
    np.testing.assert_array_equal(np.asarray(roll.q[:, 0]), np.asarray(task.q_init))
    s0 = jax.vmap(lambda q, r, v, f, g, h: observation.observe(ch, q, r, v, f, g, h))(
        task.q_init, ptask.r_init, ptask.v_prev, ptask.f_prev, task.goal, task.heading)
    np.testing.assert_allclose(np.asarray(roll.states[:, 0]), np.asarray(s0), atol=1e-12)


@pytest.mark.slow  # 2 more rollout programs to compile: ~2 min cold on 2 cores
def test_replanning_and_dagger_rollouts_in_task_chunks_equal_one_vmap(chunked_segments):
    """Re-planning acting, and the policy acting with coupled re-plans labelling."""
    segs, state, one_vmap = chunked_segments
    n = segs.x.q.shape[0]
    pconfig = segs.setup.config.policy
    coupled_vmap = jax.jit(jax.vmap(lambda xi, p, pol: segs._one(xi, p, pconfig, pol), in_axes=(0, outer.PARAM_AXES, None)))
    _assert_equal_rollouts(segs.mpc_rollouts(), one_vmap(segs.x, segs.params, jnp.zeros((n, 2))), 1e-9)
    _assert_equal_rollouts(segs.mpc_rollouts(pconfig, state.policy),
                           coupled_vmap(segs.x, segs.params, state.policy), 1e-6)
