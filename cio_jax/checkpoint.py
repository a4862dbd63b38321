"""Checkpoints: a pytree of arrays (e.g. `outer.TrainState`) plus JSON-able metadata.

Saved as one pickle of NumPy arrays (the tree's structure is made of NamedTuples, dicts
and optax states, all picklable), written to a temporary file and renamed, so an
interrupted write never leaves a broken checkpoint.
"""

from __future__ import annotations

import os
import pathlib
import pickle
from typing import Any

import jax
import numpy as np


def save(path, tree, meta: dict[str, Any] | None = None) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {"tree": jax.tree.map(np.asarray, tree), "meta": dict(meta or {})}
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(payload, fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)
    return path


def load(path):
    """(tree with jax arrays, meta)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint: no file {str(path)!r}")
    with open(path, "rb") as fh:
        payload = pickle.load(fh)
    return jax.tree.map(jax.numpy.asarray, payload["tree"]), payload["meta"]


def load_like(path, template):
    """(tree with the structure of `template` — NamedTuples, optax states — and the
    checkpoint's arrays, meta). Pickled NamedTuple classes are rebuilt from `template`, so
    a restored state feeds a compiled function made for `template` without retracing."""
    tree, meta = load(path)
    return jax.tree.unflatten(jax.tree.structure(template), jax.tree.leaves(tree)), meta
