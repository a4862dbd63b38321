"""Ahead-of-time export (cio_jax/exported.py): a second run reads the traced program back.

Oracle: `jax.jit(fn)` on the same arguments, bit for bit (the same program; the export
changes how it reaches XLA, not what it computes). A "run" is a fresh `cached` object
(its in-process table empty), so only the file can spare the trace.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax import exported


class Carry(NamedTuple):
    x: jax.Array
    n: jax.Array


def _counted():
    traces = []

    def fn(c: Carry, w):
        traces.append(1)
        out, ys = jax.lax.scan(lambda x, _: (jnp.sin(x) * w + x, jnp.sum(x)), c.x, None, length=4)
        return Carry(out, c.n + 1), {"history": ys}

    return fn, traces


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(exported, "folder", lambda: tmp_path / "export")
    return tmp_path / "export"


def test_a_second_run_reads_the_program_and_does_not_trace(folder):
    fn, traces = _counted()
    args = (Carry(jnp.linspace(0.0, 1.0, 5), jnp.asarray(0)), jnp.asarray(0.5))
    expected = jax.jit(fn)(*args)
    first = exported.cached(fn, "toy", "k")(*args)
    assert len(list(folder.glob("toy-*.exported"))) == 1
    n_traces = len(traces)
    second = exported.cached(fn, "toy", "k")(*args)  # a new run: the file, no trace
    assert len(traces) == n_traces
    compiled = exported.cached(fn, "toy", "k").lower(*args).compile()(*args)  # the CLI's form
    assert len(traces) == n_traces
    for out in (first, second, compiled):
        assert isinstance(out[0], Carry)
        for a, b in zip(jax.tree.leaves(expected), jax.tree.leaves(out)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_another_key_or_shape_is_another_program(folder):
    fn, _ = _counted()
    c = Carry(jnp.zeros(3), jnp.asarray(0))
    exported.cached(fn, "toy", "k")(c, jnp.asarray(1.0))
    exported.cached(fn, "toy", "other")(c, jnp.asarray(1.0))
    exported.cached(fn, "toy", "k")(Carry(jnp.zeros(4), jnp.asarray(0)), jnp.asarray(1.0))
    assert len(list(folder.glob("toy-*.exported"))) == 3


def test_a_set_task_chunk_is_another_program(folder, monkeypatch):
    """$CIO_JAX_TASK_CHUNK changes the batched programs (devices.over_tasks), so it is in
    the key: a run with it set does not read the export of a run without."""
    from cio_jax import devices

    fn, _ = _counted()
    c = Carry(jnp.zeros(3), jnp.asarray(0))
    monkeypatch.delenv(devices.ENV_TASK_CHUNK, raising=False)
    exported.cached(fn, "toy", "k")(c, jnp.asarray(1.0))
    monkeypatch.setenv(devices.ENV_TASK_CHUNK, "2")
    exported.cached(fn, "toy", "k")(c, jnp.asarray(1.0))
    assert len(list(folder.glob("toy-*.exported"))) == 2


def test_a_damaged_file_is_exported_again(folder):
    fn, traces = _counted()
    args = (Carry(jnp.ones(2), jnp.asarray(0)), jnp.asarray(2.0))
    exported.cached(fn, "toy", "k")(*args)
    (path,) = folder.glob("toy-*.exported")
    path.write_bytes(b"not a program")
    n_traces = len(traces)
    out = exported.cached(fn, "toy", "k")(*args)
    assert len(traces) > n_traces  # traced again, and the file rewritten
    np.testing.assert_array_equal(np.asarray(out[0].x), np.asarray(jax.jit(fn)(*args)[0].x))
    assert path.read_bytes() != b"not a program"


def test_without_a_cache_folder_it_is_plain_jit(monkeypatch):
    monkeypatch.setattr(exported, "folder", lambda: None)
    fn, _ = _counted()
    args = (Carry(jnp.ones(2), jnp.asarray(0)), jnp.asarray(2.0))
    np.testing.assert_array_equal(np.asarray(exported.cached(fn, "toy", "k")(*args)[0].x),
                                  np.asarray(jax.jit(fn)(*args)[0].x))


@pytest.mark.filterwarnings("ignore:.*timestep.*is replaced")
def test_character_key_names_the_loaded_model(hopper, swimmer):
    from conftest import HOPPER

    from cio_jax.model.character import load_character

    key = exported.character_key(hopper)
    assert key == exported.character_key(load_character(HOPPER))  # a second load: the same program
    assert key != exported.character_key(swimmer)
    assert key != exported.character_key(load_character(HOPPER, 0.04))  # another timestep
