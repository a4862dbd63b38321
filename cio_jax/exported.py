"""Ahead-of-time export of a jitted function (`jax.export`): a warm start without tracing.

The persistent compilation cache (`config/runtime.py`) saves XLA's compile, but every run
still traces and lowers the program first: seconds to tens of seconds for the trajectory
optimiser (Python through the rigid-body pass and its Jacobians). `cached(fn, name, key)`,
used like `jax.jit(fn)`, writes the lowered program (StableHLO, `jax.export.Exported.serialize`) on the first call,
keyed by everything the program depends on:

    name, key (the caller's static description: character, horizon, …), the arguments'
    pytree structure, shapes and dtypes, the source of every cio_jax module, the
    versions of jax and jaxlib, and $CIO_JAX_TASK_CHUNK (the task chunks are in the program),

and on the next run reads it back and calls it (`Exported.call`), whose compile then hits
the persistent cache. A key the caller forgot would reuse a wrong program: `key` must name
every static input (`cio-optimize` passes `character_key(ch)`, a digest of the loaded
character, and the horizon). The folder: `export/` inside the compilation cache's; nothing is written
without one. Single-device runs only: with a device mesh (`devices.task_mesh()`) the
function is called as it is.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pathlib
import pickle

import jax

from cio_jax import devices

FORMAT = 1  # bump when the file layout changes


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """sha256 of every cio_jax module's source (any edit makes a new key)."""
    root = pathlib.Path(__file__).parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def folder() -> pathlib.Path | None:
    """`export/` in the persistent compilation cache's folder; None when that is off."""
    cache = jax.config.jax_compilation_cache_dir
    return pathlib.Path(cache) / "export" if cache else None


def _spec(leaf) -> jax.ShapeDtypeStruct:
    aval = jax.typeof(leaf)
    return jax.ShapeDtypeStruct(aval.shape, aval.dtype, weak_type=getattr(aval, "weak_type", False))


def _digest(name: str, key: str, in_tree, specs) -> str:
    h = hashlib.sha256()
    import jaxlib

    for part in (FORMAT, name, key, in_tree, [(s.shape, str(s.dtype), s.weak_type) for s in specs],
                 source_digest(), jax.__version__, jaxlib.__version__, jax.default_backend(), jax.config.jax_enable_x64,
                 os.environ.get(devices.ENV_TASK_CHUNK, "")):  # a set chunk is another program
        h.update(repr(part).encode())
        h.update(b"\0")
    return h.hexdigest()[:24]


class _Compiled:
    def __init__(self, compiled, in_tree, out_tree):
        self._compiled, self._in_tree, self._out_tree = compiled, in_tree, out_tree

    def __call__(self, *args):
        leaves, in_tree = jax.tree.flatten(args)
        if in_tree != self._in_tree:
            raise TypeError(f"compiled for arguments {self._in_tree}, called with {in_tree}")
        return jax.tree.unflatten(self._out_tree, self._compiled(*leaves))


class _Lowered:
    def __init__(self, lowered, in_tree, out_tree):
        self._lowered, self._in_tree, self._out_tree = lowered, in_tree, out_tree

    def compile(self):
        return _Compiled(self._lowered.compile(), self._in_tree, self._out_tree)


class cached:  # noqa: N801  (used like a function: cached(fn, name, key), as jax.jit(fn))
    """`fn` (a pure function of pytrees of arrays) as a jitted callable that is traced and
    lowered once per input signature and `key`, across runs (module docstring); its
    results are `jax.jit(fn)`'s (the same program). `.lower(*args).compile()` as for jit."""

    def __init__(self, fn, name: str, key: str):
        self._fn, self._name, self._key = fn, name, key
        self._jit = jax.jit(fn)
        self._programs = {}  # digest -> (jit of the exported call, out tree), this process

    def _active(self) -> bool:
        from cio_jax import devices

        return folder() is not None and devices.task_mesh() is None

    def _program(self, specs, in_tree):
        digest = _digest(self._name, self._key, in_tree, specs)
        if digest in self._programs:
            return self._programs[digest]
        path = folder() / f"{self._name}-{digest}.exported"
        exported, out_tree = None, None
        if path.is_file():
            try:
                blob, out_tree = pickle.loads(path.read_bytes())
                exported = jax.export.deserialize(bytearray(blob))
            except Exception:  # a truncated or foreign file: export again
                exported = None
        if exported is None:
            trees = []

            def flat(*leaves):
                out_leaves, tree = jax.tree.flatten(self._fn(*jax.tree.unflatten(in_tree, leaves)))
                trees.append(tree)
                return out_leaves

            exported = jax.export.export(jax.jit(flat))(*specs)
            out_tree = trees[0]
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
            tmp.write_bytes(pickle.dumps((bytes(exported.serialize()), out_tree)))
            tmp.replace(path)  # atomic: a concurrent reader sees no file or the whole one
        self._programs[digest] = (jax.jit(exported.call), out_tree)
        return self._programs[digest]

    def _prepared(self, args):
        leaves, in_tree = jax.tree.flatten(args)
        run, out_tree = self._program([_spec(leaf) for leaf in leaves], in_tree)
        return leaves, in_tree, run, out_tree

    def __call__(self, *args):
        if not self._active():
            return self._jit(*args)
        leaves, _, run, out_tree = self._prepared(args)
        return jax.tree.unflatten(out_tree, run(*leaves))

    def lower(self, *args):
        if not self._active():
            return self._jit.lower(*args)
        leaves, in_tree, run, out_tree = self._prepared(args)
        return _Lowered(run.lower(*leaves), in_tree, out_tree)


def character_key(ch) -> str:
    """A digest of everything a program reads of a loaded character: its spec, MuJoCo's
    compiled model (`mj_saveModel`'s bytes, the loader's overrides included) and the
    loader's own tables."""
    import dataclasses

    import mujoco
    import numpy as np

    h = hashlib.sha256(repr(ch.spec).encode())
    buffer = np.zeros(mujoco.mj_sizeModel(ch.mj_model), np.uint8)
    mujoco.mj_saveModel(ch.mj_model, None, buffer)
    h.update(buffer.tobytes())
    for field in dataclasses.fields(ch):
        if field.name not in ("spec", "mj_model", "mjx_model"):
            value = getattr(ch, field.name)
            h.update(field.name.encode())
            h.update(np.asarray(value).tobytes() if isinstance(value, np.ndarray) else repr(value).encode())
    return h.hexdigest()[:24]


__all__ = ["cached", "character_key", "folder", "source_digest"]
