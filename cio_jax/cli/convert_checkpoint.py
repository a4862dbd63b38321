"""`python -m cio_jax.cli.convert_checkpoint OLD.pkl [NEW.msgpack]`: convert a pickled
checkpoint of cio_jax < 0.2 into the msgpack format, once, for a file you trust.

The pickle is read with a restricted unpickler: only NumPy's array reconstruction and
plain containers are built; every class of cio_jax, optax or flax becomes a plain tuple
of its fields (nothing of the file is imported or called). The arrays are then put, in
their order, into the state of the configuration the checkpoint stores, rebuilt with
today's code; settings that have left the training step are dropped when they were off,
and refused (with their name) when the run used them.
"""

from __future__ import annotations

import argparse
import pathlib
import pickle

_ALLOWED = {
    ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"), ("collections", "OrderedDict"),
}
# (key, value when off) of the options removed in 0.2
_REMOVED_OFF = {"mirror": [], "alpha_ramp": 0, "alpha_ramp_start": None, "policy_branch_steps": 0, "goal_sweep": 0.0,
                "goal_sweep_start": None, "replay": 0, "causal_gains": False, "goal_tangent_draws": 1,
                "goal_tangent_derivative": "exact"}


class _Record(tuple):
    """A stand-in for any pickled NamedTuple or container class: its fields, in order."""

    def __new__(cls, *args):
        return tuple.__new__(cls, args)

    def __setstate__(self, state):  # classes pickled with a state dict: keep nothing callable
        pass


class _Unpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        if module.split(".")[0] in ("cio_jax", "optax", "flax"):
            return _Record
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a checkpoint")


def _plain(tree):
    if isinstance(tree, (tuple, list)):
        return [_plain(t) for t in tree]
    if isinstance(tree, dict):
        return {k: _plain(v) for k, v in tree.items()}
    return tree


def _config(old: dict) -> dict:
    cfg = dict(old)
    outer = dict(cfg.get("outer", {}))
    for key, off in _REMOVED_OFF.items():
        if key in outer:
            value = outer.pop(key)
            if off is not None and value != off and not (key == "mirror" and not value):
                raise SystemExit(f"convert_checkpoint: the run used outer.{key}={value!r}, which left cio_jax in 0.2 "
                                 f"(docs/experiments.md); it cannot be converted")
    sigma = outer.pop("goal_tangents", 0.0)
    if sigma:
        cfg["experimental"] = {"goal_tangents": sigma}
    cfg["outer"] = outer
    return cfg


def convert(old_path, new_path=None) -> pathlib.Path:
    import jax

    from cio_jax.config.build import build_setup
    from cio_jax.joint import checkpoint, outer

    old_path = pathlib.Path(old_path)
    with open(old_path, "rb") as fh:
        payload = _Unpickler(fh).load()
    meta = dict(payload["meta"])
    meta["config"] = _config(meta["config"])
    setup, _ = build_setup(meta["config"])
    template = outer.init_state(setup, jax.random.PRNGKey(0))
    leaves = jax.tree.leaves(_plain(payload["tree"]))
    expected = jax.tree.leaves(template)
    if len(leaves) != len(expected):
        raise SystemExit(f"convert_checkpoint: {len(leaves)} arrays in {old_path}, the configuration's state has "
                         f"{len(expected)}")
    state = jax.tree.unflatten(jax.tree.structure(template), leaves)
    new_path = pathlib.Path(new_path) if new_path else old_path.with_suffix(checkpoint.SUFFIX)
    checkpoint.save(new_path, state, meta)
    checkpoint.load(new_path, template)  # shapes and dtypes as the configuration's
    return new_path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=pathlib.Path)
    ap.add_argument("new", type=pathlib.Path, nargs="?")
    args = ap.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    print(f"wrote {convert(args.old, args.new)}")


if __name__ == "__main__":
    main()
