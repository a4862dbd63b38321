"""Checkpoints that cannot run code: the arrays of a state pytree in msgpack, the metadata as JSON.

    save(path, tree, meta)       write atomically (a temporary file, then a rename)
    load(path, template)         (tree with `template`'s structure, meta)
    load_metadata(path)          meta alone (the run's config, to rebuild the template)

The file is one msgpack map (flax.serialization's encoding of NumPy arrays):
{"format": FORMAT, "metadata": <JSON text>, "arrays": {<leaf path>: array}}, the leaf
paths those of `jax.tree_util.keystr` (e.g. ".x.q"). Nothing in it is executable, so a
checkpoint someone sent is safe to open. The structure comes from the template (a fresh
`init_state` of the same config), so a restored state feeds a compiled step made for the
template without retracing; a missing leaf or a shape or dtype that differs is an error
naming the leaf. Pickled checkpoints of earlier versions (`.pkl`) are refused:
`python -m cio_jax.cli.convert_checkpoint OLD.pkl` converts one you trust.
"""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any

import jax
import numpy as np
from flax import serialization

FORMAT = "cio_jax.checkpoint/1"
SUFFIX = ".msgpack"
_PICKLE_MAGIC = b"\x80"


class CheckpointError(ValueError):
    pass


def _leaves_by_path(tree) -> dict[str, Any]:
    return {jax.tree_util.keystr(path): leaf for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]}


def save(path, tree, meta: dict[str, Any] | None = None) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in _leaves_by_path(tree).items()}
    payload = {"format": FORMAT, "metadata": json.dumps(dict(meta or {}), allow_nan=True), "arrays": arrays}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(serialization.msgpack_serialize(payload))
    os.replace(tmp, path)
    return path


def _read(path) -> dict:
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint: no file {str(path)!r}")
    data = path.read_bytes()
    if path.suffix == ".pkl" or data[:1] == _PICKLE_MAGIC:
        raise CheckpointError(
            f"checkpoint {str(path)!r} is a pickle (written by cio_jax before 0.2). Pickles are not opened: "
            f"unpickling runs whatever code the file contains. If you trust the file, convert it once with "
            f"`python -m cio_jax.cli.convert_checkpoint {path}` (writes {path.with_suffix(SUFFIX).name} beside it).")
    try:
        payload = serialization.msgpack_restore(data)
    except Exception as e:  # noqa: BLE001 - any decoding failure means: not a checkpoint
        raise CheckpointError(f"checkpoint {str(path)!r}: not a cio_jax checkpoint ({type(e).__name__}: {e})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"checkpoint {str(path)!r}: format {found!r}, expected {FORMAT!r}")
    return payload


def load_metadata(path) -> dict[str, Any]:
    return json.loads(_read(path)["metadata"])


def load(path, template):
    """(tree with the structure of `template` and the checkpoint's arrays as jax arrays, meta)."""
    payload = _read(path)
    arrays = payload["arrays"]
    expected = _leaves_by_path(template)
    missing = sorted(set(expected) - set(arrays))
    extra = sorted(set(arrays) - set(expected))
    if missing or extra:
        raise CheckpointError(f"checkpoint {str(path)!r} does not match this configuration's state: "
                              f"missing leaves {missing[:5]}, unexpected leaves {extra[:5]}")
    leaves = []
    for key, want in expected.items():
        got = arrays[key]
        want_shape, want_dtype = np.shape(want), np.asarray(want).dtype
        if got.shape != want_shape or got.dtype != want_dtype:
            raise CheckpointError(f"checkpoint {str(path)!r}: leaf {key} has shape {got.shape} {got.dtype}, "
                                  f"this configuration's state {want_shape} {want_dtype}")
        leaves.append(jax.numpy.asarray(got))
    return jax.tree.unflatten(jax.tree.structure(template), leaves), json.loads(payload["metadata"])
