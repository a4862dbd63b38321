"""The task batch split over two host devices (`cio_jax.devices`) equals the unsplit batch.

The device count is fixed when JAX starts its CPU backend, so the checks run in a fresh
process with CIO_JAX_HOST_DEVICES=2 (on any machine, one core or many).
"""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from cio_jax import devices

SCRIPT = textwrap.dedent("""
    import json, sys
    import cio_jax
    import jax, jax.numpy as jnp, numpy as np
    from typing import NamedTuple
    jax.config.update("jax_enable_x64", True)
    cio_jax.enable_compilation_cache()  # $CIO_JAX_JIT_CACHE, as the suite's (conftest.py)
    sys.path.insert(0, "tests")
    from conftest import HOPPER
    from cio_jax import devices
    from cio_jax.cio import problem, tasks
    from cio_jax.cio.costs import CostParams, CostWeights
    from cio_jax import solver

    out = {"devices": len(jax.devices()), "mesh": devices.task_mesh().size}

    # a toy function: a shared leaf (None), a per-task NamedTuple leaf, an empty argument,
    # and a batch (5) the two devices do not divide
    class Pair(NamedTuple):
        per_task: object
        shared: object
    def f(x, pair, nothing):
        return x * pair.per_task + pair.shared.sum(), (x ** 2).sum()
    axes = (0, Pair(0, None), 0)
    x = jnp.arange(15.0).reshape(5, 3)
    pair = Pair(jnp.arange(5.0)[:, None], jnp.ones(4))
    split = jax.jit(devices.over_tasks(f, axes))(x, pair, None)
    whole = jax.vmap(f, in_axes=axes)(x, pair, None)
    out["toy_max_error"] = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(split, whole))
    try:
        devices.over_tasks(f, (1, Pair(0, None), 0))(x, pair, None)
        out["bad_axis"] = "accepted"
    except ValueError as e:
        out["bad_axis"] = str(e)
    if sys.argv[1] == "toy":
        print("RESULT " + json.dumps(out))
        raise SystemExit

    # three LM iterations of three hopper tasks (T = 4): split against unsplit
    ch = cio_jax.load_character(HOPPER)
    task = tasks.sample_tasks(ch, jax.random.PRNGKey(0), 3, distance=0.3)
    prob = problem.make_problem(ch, 4)
    w, one = CostWeights(), jnp.asarray(1.0)
    def step(state, t):
        return solver.iterate(prob, state, CostParams(t, w, one))
    x0 = problem.initial_trajectories(ch, task, 4)
    init = jax.vmap(lambda x, t: solver.init(prob, x, CostParams(t, w, one)))
    split_step = problem.batched_iterate(prob)
    whole_step = jax.jit(jax.vmap(step))
    a = b = init(x0, task)
    for _ in range(3):
        a = split_step(a, task, w, one)
        b = whole_step(b, task)
    out["shards"] = len(a.cost.sharding.device_set)
    out["cost_split"] = np.asarray(a.cost).tolist()
    out["cost_whole"] = np.asarray(b.cost).tolist()
    out["x_max_rel_error"] = max(float(np.max(np.abs(np.asarray(p) - np.asarray(q)))
                                       / (1.0 + float(np.max(np.abs(np.asarray(q))))))
                                 for p, q in zip(jax.tree.leaves(a.x), jax.tree.leaves(b.x)) if q.size)
    print("RESULT " + json.dumps(out))
""")


def _run(part: str) -> dict:
    env = dict(os.environ, **{devices.ENV_HOST_DEVICES: "2"})
    env.pop("XLA_FLAGS", None)
    done = subprocess.run([sys.executable, "-c", SCRIPT, part], capture_output=True, text=True, env=env, timeout=900,
                          cwd=os.path.dirname(os.path.dirname(__file__)))
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and lines, done.stderr[-3000:]
    return json.loads(lines[-1][len("RESULT "):])


@pytest.fixture(scope="module")
def two_devices():
    return _run("toy")


def test_two_host_devices_and_a_mesh(two_devices):
    assert two_devices["devices"] == 2 and two_devices["mesh"] == 2


def test_over_tasks_equals_vmap_with_padding(two_devices):
    # the same elementwise arithmetic on each device: exact
    assert two_devices["toy_max_error"] == 0.0
    assert "in_axes must be 0 or None" in two_devices["bad_axis"]


@pytest.mark.slow  # compiles the hopper's LM iteration twice, split and unsplit (3–6 min cold)
def test_split_solve_equals_unsplit():
    # Each device runs the per-task program on its share of the batch (2 + 1 padded to
    # 2 + 2): the same float64 arithmetic up to XLA's batching of reductions (~1e-15
    # relative); accept/reject decisions are far from ties, so after 3 iterations costs
    # agree to 1e-10 relative and trajectories to 1e-9 (relative to their scale).
    two_devices = _run("solve")
    assert two_devices["shards"] == 2
    for a, b in zip(two_devices["cost_split"], two_devices["cost_whole"]):
        assert a == pytest.approx(b, rel=1e-10)
    assert two_devices["x_max_rel_error"] < 1e-9
    assert len({round(c, 6) for c in two_devices["cost_whole"]}) == 3  # three different tasks


def test_host_device_count_from_the_environment(monkeypatch):
    monkeypatch.setenv(devices.ENV_HOST_DEVICES, "3")
    assert devices.host_device_count() == 3
    assert "device_count=3" in devices.xla_flags_with_host_devices("--foo")
    assert devices.xla_flags_with_host_devices("--xla_force_host_platform_device_count=1").endswith("=1")
    monkeypatch.setenv(devices.ENV_HOST_DEVICES, "cores")
    assert devices.host_device_count() >= 1
    monkeypatch.delenv(devices.ENV_HOST_DEVICES)
    assert devices.host_device_count() == 1  # opt-in (devices.py)
    monkeypatch.setenv(devices.ENV_HOST_DEVICES, "two")
    with pytest.raises(ValueError, match="CIO_JAX_HOST_DEVICES: must be an integer >= 1"):
        devices.host_device_count()


def test_chunked_over_tasks_equals_vmap(monkeypatch):
    """`over_tasks` run 2 tasks at a time (lax.map over chunks, the batch of 9 padded to 10)
    equals one vmap over all 9: the same elementwise arithmetic per task, so exactly; a
    batch of at most `MIN_CHUNKS` chunks stays one vmap."""
    from typing import NamedTuple

    import jax
    import jax.numpy as jnp

    class Pair(NamedTuple):
        per_task: object
        shared: object

    def f(x, pair, nothing, scale):
        return {"y": x * pair.per_task + pair.shared.sum() * scale, "norm": (x ** 2).sum()}

    axes = (0, Pair(0, None), 0, None)
    x = jnp.arange(27.0).reshape(9, 3)
    pair = Pair(jnp.arange(9.0)[:, None], jnp.ones(4))
    whole = jax.vmap(f, in_axes=axes)(x, pair, None, 2.0)
    monkeypatch.setenv(devices.ENV_TASK_CHUNK, "2")
    assert devices.task_chunk() == 2 and 9 > devices.MIN_CHUNKS * 2
    chunked = jax.jit(devices.over_tasks(f, axes))(x, pair, None, 2.0)
    assert chunked["y"].shape == (9, 3) and chunked["norm"].shape == (9,)
    for key in whole:
        assert jnp.array_equal(chunked[key], whole[key]), key
    jaxpr = str(jax.make_jaxpr(devices.over_tasks(f, axes))(x, pair, None, 2.0))
    assert "scan" in jaxpr or "while" in jaxpr  # really a loop over chunks, not one vmap
    small = str(jax.make_jaxpr(devices.over_tasks(f, axes))(x[:8], Pair(pair.per_task[:8], pair.shared), None, 2.0))
    assert "scan" not in small and "while" not in small  # 4 chunks or fewer: one vmap
    monkeypatch.setenv(devices.ENV_TASK_CHUNK, "few")
    with pytest.raises(ValueError, match="CIO_JAX_TASK_CHUNK: must be an integer >= 0"):
        devices.task_chunk()


def test_task_chunk_from_the_working_set(monkeypatch):
    """Unset, the chunk is `DEFAULT_TASK_CHUNK` tasks, and one task when one task's working
    set is above `ONE_TASK_ABOVE_BYTES`; $CIO_JAX_TASK_CHUNK wins over both."""
    monkeypatch.delenv(devices.ENV_TASK_CHUNK, raising=False)
    limit = devices.ONE_TASK_ABOVE_BYTES
    assert devices.task_chunk() == devices.DEFAULT_TASK_CHUNK
    assert devices.task_chunk(limit) == devices.DEFAULT_TASK_CHUNK
    assert devices.task_chunk(limit + 1) == 1
    monkeypatch.setenv(devices.ENV_TASK_CHUNK, "3")
    assert devices.task_chunk(limit + 1) == 3 and devices.task_chunk(0) == 3


def test_task_working_set_is_the_assemblys_window_products():
    """`solver.task_working_set` counts the bytes of the [K, a, a] window products that
    `assemble` forms per term: equal, byte for byte, to the products of the shapes that
    `term_jacobian` returns (traced with `jax.eval_shape`, nothing computed)."""
    import jax
    import jax.numpy as jnp

    from cio_jax import solver
    from cio_jax.cio import problem, tasks
    from cio_jax.cio.costs import CostParams, CostWeights
    from cio_jax.model.character import load_character
    from cio_jax.model.characters import spec_by_name

    ch = load_character(spec_by_name("biped"))
    prob = problem.make_problem(ch, 6)
    task = jax.tree.map(lambda a: a[0], tasks.sample_tasks(ch, jax.random.PRNGKey(0), 1))
    x = jax.tree.map(lambda a: a[0], problem.initial_trajectories(ch, jax.tree.map(lambda a: a[None], task), 6))
    params = CostParams(task, CostWeights(), jnp.asarray(1.0, x.q.dtype))
    expected = 0
    for term in prob.terms:
        _, jac = jax.eval_shape(lambda xi, t=term: solver.term_jacobian(prob, t, xi, params), x)
        k, _, a = jac.shape
        expected += k * a * a * jac.dtype.itemsize
    assert x.q.dtype == jnp.float64 and solver.task_working_set(prob) == expected
    # the biped's is above the one-task limit at the horizons it trains on (T = 40)
    assert solver.task_working_set(problem.make_problem(ch, 40)) > devices.ONE_TASK_ABOVE_BYTES
