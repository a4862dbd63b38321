"""Checkpoints (joint/checkpoint.py): msgpack arrays + JSON metadata, never a pickle.

A state saved here and loaded into a *fresh process* (its template rebuilt from the same
config) gives bit-identical policy outputs; a pickle is refused with the conversion
command; a state of another configuration is refused naming the leaf."""

import json
import pathlib
import pickle
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.joint import checkpoint, outer, policy

_BUILD = """
import jax
jax.config.update("jax_enable_x64", True)
from cio_jax.joint import outer, policy, regression, segments
from conftest import HOPPER
from cio_jax.model.character import load_character

def build(hidden):
    ch = load_character(HOPPER)
    cfg = outer.OuterConfig(horizon=4, n_memory=1, policy=policy.PolicyConfig(hidden=hidden, layers=2),
                            regression=regression.RegressionConfig(batch_size=8, epochs=1))
    setup = outer.make_setup(ch, cfg, segments.make_segments(ch, jax.random.PRNGKey(0), 1, 1, 4, distance=0.3))
    return setup, outer.init_state(setup, jax.random.PRNGKey(5))
"""


def _build(hidden=8):
    namespace = {}
    exec(_BUILD, namespace)
    return namespace["build"](hidden)


def _outputs(setup, state):
    ds, _ = setup.sizes
    s = jnp.linspace(-1.0, 1.0, 3 * ds).reshape(3, ds)
    return np.asarray(jax.vmap(lambda x: policy.apply(setup.config.policy, state.policy, x))(s))


@pytest.mark.slow  # 38 s cold: a second process compiling the policy (make test-slow)
def test_fresh_process_gets_the_same_policy(tmp_path):
    setup, state = _build()
    # a state that is not the template's: trained weights would differ from init, so move them
    state = state._replace(policy=jax.tree.map(lambda a: a + 0.01, state.policy), iteration=jnp.asarray(7, jnp.int32))
    path = checkpoint.save(tmp_path / "checkpoint.msgpack", state, {"iteration": 7, "note": "α"})
    assert path.read_bytes()[:1] != b"\x80"  # not a pickle
    expected = _outputs(setup, state)
    script = _BUILD + f"""
import json, numpy as np, jax.numpy as jnp
from cio_jax.joint import checkpoint, outer, policy
setup, template = build(8)
state, meta = checkpoint.load({str(path)!r}, template)
ds, _ = setup.sizes
s = jnp.linspace(-1.0, 1.0, 3 * ds).reshape(3, ds)
out = np.asarray(jax.vmap(lambda x: policy.apply(setup.config.policy, state.policy, x))(s))
print(json.dumps({{"out": out.tolist(), "meta": meta, "iteration": int(state.iteration)}}))
"""
    tests_dir = str(pathlib.Path(__file__).parent)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tests_dir, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    got = json.loads(run.stdout.strip().splitlines()[-1])
    np.testing.assert_array_equal(np.asarray(got["out"]), expected)  # the same arrays: bit for bit
    assert got["meta"] == {"iteration": 7, "note": "α"} and got["iteration"] == 7


def test_pickles_are_refused_with_the_conversion_command(tmp_path):
    old = tmp_path / "checkpoint.pkl"
    old.write_bytes(pickle.dumps({"tree": {}, "meta": {}}))
    with pytest.raises(checkpoint.CheckpointError, match="convert_checkpoint"):
        checkpoint.load_metadata(old)
    renamed = tmp_path / "renamed.msgpack"  # a pickle by content, whatever its name
    renamed.write_bytes(old.read_bytes())
    with pytest.raises(checkpoint.CheckpointError, match="is a pickle"):
        checkpoint.load_metadata(renamed)
    garbage = tmp_path / "garbage.msgpack"
    garbage.write_bytes(b"\x01\x02not msgpack")
    with pytest.raises(checkpoint.CheckpointError):
        checkpoint.load_metadata(garbage)


def test_another_configuration_is_refused_naming_the_leaf(tmp_path):
    setup, state = _build(hidden=8)
    ds, da = setup.sizes  # the template of a 9-wide policy: only the network differs (no second setup to build)
    other = state._replace(policy=policy.init(policy.PolicyConfig(hidden=9, layers=2), jax.random.PRNGKey(5), ds, da))
    path = checkpoint.save(tmp_path / "c.msgpack", state, {})
    with pytest.raises(checkpoint.CheckpointError, match="leaf .*policy"):
        checkpoint.load(path, other)


def test_write_is_atomic(tmp_path):
    _, state = _build()
    path = checkpoint.save(tmp_path / "c.msgpack", state, {"a": 1})
    assert not list(tmp_path.glob("*.tmp"))
    restored, meta = checkpoint.load(path, state)
    assert meta == {"a": 1}
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_old_pickles_convert_with_the_restricted_unpickler(tmp_path, monkeypatch):
    """A pickle laid out as cio_jax 0.1 wrote it (TrainState from `cio_jax.outer` with a
    trailing `replay` field, the config with the removed options off) converts into a
    msgpack checkpoint with the same arrays; a run that used a removed option is refused."""
    import collections
    import types

    from omegaconf import OmegaConf

    from cio_jax.cli import convert_checkpoint
    from cio_jax.config.build import build_setup, compose

    cfg = compose("train", ["experiment=swimmer", "n_trials=1", "n_branches=0", "horizon=4", "policy.hidden=8",
                            "policy.layers=2"])
    setup, _ = build_setup(cfg)
    state = outer.init_state(setup, jax.random.PRNGKey(3))
    old_module = types.ModuleType("cio_jax.outer")
    OldTrainState = collections.namedtuple("TrainState", [*state._fields, "replay"])
    OldTrainState.__module__ = "cio_jax.outer"
    old_module.TrainState = OldTrainState
    monkeypatch.setitem(sys.modules, "cio_jax.outer", old_module)
    config = OmegaConf.to_container(cfg, resolve=True)
    config["outer"].update(mirror=[], alpha_ramp=0, replay=0, causal_gains=False, goal_tangents=0.0)
    tree = jax.tree.map(np.asarray, OldTrainState(*state, None))
    old = tmp_path / "checkpoint.pkl"
    old.write_bytes(pickle.dumps({"tree": tree, "meta": {"config": config, "iteration": 0}}))
    new = convert_checkpoint.convert(old)
    restored, meta = checkpoint.load(new, state)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(restored)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert "mirror" not in meta["config"]["outer"]

    config["outer"]["mirror"] = ["y"]
    old.write_bytes(pickle.dumps({"tree": tree, "meta": {"config": config, "iteration": 0}}))
    with pytest.raises(SystemExit, match="outer.mirror"):
        convert_checkpoint.convert(old)


def test_the_phase_reuses_cached_rollouts_only_of_the_same_settings(tmp_path, capsys):
    """cio-train's imitation caches (`imitation_expert.npz`, `imitation_kicked.npz`) are
    read back on resume only when the settings saved beside them (LM iterations, the
    executions' starts, the kicks) equal the run's; otherwise the rollouts are recomputed
    and the file rewritten."""
    from cio_jax.cli import train
    from cio_jax.execution import imitation

    calls = []

    def compute(value):
        def run():
            calls.append(value)
            z = np.full((2, 3), float(value))
            return imitation.Rollouts(q=z, states=z, labels=z, kept=np.ones((2, 3), bool))
        return run

    path = tmp_path / "cache.npz"
    kicks = np.arange(4.0).reshape(2, 2)
    first = train._cached_rollouts(path, "cached", "computing", compute(1), {"kicks": kicks})
    again = train._cached_rollouts(path, "cached", "computing", compute(2), {"kicks": kicks.copy()})
    assert calls == [1] and np.array_equal(again.q, first.q)  # read back, not recomputed
    other = train._cached_rollouts(path, "cached", "computing", compute(3), {"kicks": kicks + 1})
    assert calls == [1, 3] and other.q[0, 0] == 3.0 and "written with other settings" in capsys.readouterr().out
    np.savez(path, **first._asdict())  # a cache from before the settings were saved
    train._cached_rollouts(path, "cached", "computing", compute(4), {"kicks": kicks})
    assert calls == [1, 3, 4]
