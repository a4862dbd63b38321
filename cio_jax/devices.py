"""The task batch over devices: N independent tasks split over D devices.

Every batched stage of the method (the Levenberg–Marquardt iterations, the linearisations,
the feedback gains) is a `vmap` over tasks that never mixes them. `over_tasks(fn, in_axes)`
is that vmap, wrapped — when the machine has more than one device — in `jax.shard_map` over
a one-axis mesh named "tasks": every device runs the same compiled program on its N / D
tasks, and nothing is communicated inside the stage. Arguments with axis `None` (the
shared policy, weights, scalars) are replicated. When D does not divide N the batch is
padded with copies of task 0 and the padding dropped from the result.

The same code path splits the batch over several GPUs, and over processes (hosts, or
one process per GPU) once `jax.distributed.initialize()` has made their devices one list
(`initialize_distributed`: from $CIO_JAX_DISTRIBUTED). Every process runs the same
program on the same inputs; across processes `on_mesh` hands each process the whole
batch of every output (an all-gather), so the host code (convergence checks, logging,
checkpoints) reads results as on one machine.

CPU cores as devices: XLA's CPU backend is one device by default, and with its Eigen pool
off (`cio_jax/__init__.py`) a program runs on one core. With CIO_JAX_HOST_DEVICES=<k> (or
`cores`: one per core) `cio_jax` asks XLA for k host devices
(`--xla_force_host_platform_device_count`) before JAX starts its CPU backend; unset, one
device and the batch unsplit. It has no
effect when JAX's backend was started before `cio_jax` was imported, or when XLA_FLAGS
already names a device count.

Chunks: on each device the vmap runs `task_chunk(working_set)` tasks at a time (a
`lax.map` over chunks, the batch padded to a multiple of the chunk). A vmap over all N
tasks makes every intermediate of a stage N times one task's (a dynamics Jacobian's
per-window temporaries: tens of MB at N = 32), far beyond the CPU's caches; a few tasks at
a time keep them in cache. The chunk is `DEFAULT_TASK_CHUNK` tasks, and one task when one
task's working set (its linearisation's window products, `solver.task_working_set`) is
above `ONE_TASK_ABOVE_BYTES`: the biped's are 2.5–9.4 MB, the swimmer's 0.6–1.7 MB, and
chunks of one run the biped's LM iteration 1.2–1.4× and its outer step 1.29× faster than
chunks of four, the swimmer's outer step 1.08–1.19× slower (experiments §40). One task per
chunk also runs each task's damping trials alone (the batched trial loop runs while any
task of its chunk is rejected). CIO_JAX_TASK_CHUNK=<k> sets the chunk for every stage, 0
one vmap over the whole batch. A batch of at most `MIN_CHUNKS` chunks stays one vmap:
there the loop cost more compile time than it saved (the demo's 8 swimmer tasks: 142 s
against 111 s, for 3 s less training).

A jitted function whose body uses `over_tasks` runs on all devices, so its array
arguments must be on all of them; `on_mesh(jitted)` moves arguments that live on one
device (outputs of other computations, loaded checkpoints) onto the mesh before each call,
and across processes replicates its split outputs (`whole`).

Shapes: leading axis N (tasks) on every argument with in_axis 0 and on every output.
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "tasks"
ENV_HOST_DEVICES = "CIO_JAX_HOST_DEVICES"
ENV_TASK_CHUNK = "CIO_JAX_TASK_CHUNK"
ENV_DISTRIBUTED = "CIO_JAX_DISTRIBUTED"
DEFAULT_TASK_CHUNK = 4  # measured: swimmer outer step 1.35 → 1.25 s at N = 32, 8.1 → 6.3 s at N = 128
ONE_TASK_ABOVE_BYTES = 2 * 2**20  # a task whose working set is larger runs alone (experiments §40)
MIN_CHUNKS = 4  # smaller batches stay one vmap: the demo's 8 tasks compiled in 142 s in chunks, 111 s without


def host_device_count() -> int:
    """The number of host devices `cio_jax` asks XLA for: $CIO_JAX_HOST_DEVICES (`cores`:
    the cores this process may run on), else 1. Opt-in for now: with several devices a
    plain `jax.jit` of a split stage retraces when its inputs' placement changes between
    calls (use `on_mesh`), and the default suite has not yet passed split end to end."""
    chosen = os.environ.get(ENV_HOST_DEVICES, "").strip().lower()
    if chosen == "cores":
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # not Linux
            return max(1, os.cpu_count() or 1)
    if chosen:
        if not chosen.isdigit() or int(chosen) < 1:
            raise ValueError(f"{ENV_HOST_DEVICES}: must be an integer >= 1 or 'cores', got {chosen!r}")
        return int(chosen)
    return 1


def xla_flags_with_host_devices(flags: str) -> str:
    """XLA_FLAGS with the host device count added (unchanged if it names one already)."""
    if "xla_force_host_platform_device_count" in flags:
        return flags
    return f"{flags} --xla_force_host_platform_device_count={host_device_count()}".strip()


def distributed_arguments(chosen: str) -> dict | None:
    """The `jax.distributed.initialize` arguments of a $CIO_JAX_DISTRIBUTED value: `auto`
    (none: JAX detects Slurm, Open MPI, Kubernetes and TPU pods, or reads
    JAX_COORDINATOR_ADDRESS), or `<host>:<port>,<num_processes>,<process_id>`; None when
    empty (one process)."""
    chosen = chosen.strip()
    if not chosen:
        return None
    if chosen.lower() == "auto":
        return {}
    parts = [p.strip() for p in chosen.split(",")]
    if len(parts) != 3 or ":" not in parts[0] or not (parts[1].isdigit() and parts[2].isdigit()) \
            or not int(parts[2]) < int(parts[1]):
        raise ValueError(f"{ENV_DISTRIBUTED}: must be 'auto' or '<host>:<port>,<num_processes>,<process_id>' "
                         f"(0 <= process_id < num_processes), got {chosen!r}")
    return {"coordinator_address": parts[0], "num_processes": int(parts[1]), "process_id": int(parts[2])}


def initialize_distributed() -> bool:
    """`jax.distributed.initialize(...)` from $CIO_JAX_DISTRIBUTED (`distributed_arguments`),
    once: every process of the run then sees all processes' devices in `jax.devices()`, and
    `task_mesh` spans them. Must run before JAX computes anything (the CLIs call it from
    `configure_jax`). Returns whether this process is part of a multi-process run."""
    arguments = distributed_arguments(os.environ.get(ENV_DISTRIBUTED, ""))
    if arguments is None:
        return False
    if not jax.distributed.is_initialized():
        jax.distributed.initialize(**arguments)
    return True


@functools.cache
def task_mesh() -> Mesh | None:
    """The one-axis mesh over all devices of the default backend; None for one device."""
    devices = jax.devices()
    return None if len(devices) == 1 else Mesh(np.asarray(devices), (AXIS,))


def _is_none(a) -> bool:
    return a is None


def _leaf_axes(axis, arg):
    """The in_axes prefix `axis` broadcast to every leaf of `arg` (0 or None per leaf)."""
    if axis is None or isinstance(axis, int):
        return jax.tree.map(lambda _: axis, arg)
    return jax.tree.map(lambda ax, sub: jax.tree.map(lambda _: ax, sub), axis, arg, is_leaf=_is_none)


def _per_task(fn, axes, arg):
    """fn(leaf) on the leaves of `arg` with axis 0, the others unchanged."""
    return jax.tree.map(lambda ax, a: a if ax is None else fn(a), axes, arg, is_leaf=_is_none)


def task_chunk(working_set: int | None = None) -> int:
    """Tasks per vmapped chunk in `over_tasks`: $CIO_JAX_TASK_CHUNK when set (0 vmaps the
    whole batch at once); else 1 when one task's `working_set` (bytes) is above
    `ONE_TASK_ABOVE_BYTES`, `DEFAULT_TASK_CHUNK` otherwise."""
    chosen = os.environ.get(ENV_TASK_CHUNK, "").strip()
    if not chosen:
        return 1 if working_set is not None and working_set > ONE_TASK_ABOVE_BYTES else DEFAULT_TASK_CHUNK
    if not chosen.isdigit():
        raise ValueError(f"{ENV_TASK_CHUNK}: must be an integer >= 0 (0: no chunks), got {chosen!r}")
    return int(chosen)


def _axes_and_size(in_axes, args):
    """(the in_axes of each argument broadcast to its leaves, the number of tasks N)."""
    axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
    flat = _flat_axes(in_axes, args)
    if any(ax not in (0, None) for ax in flat) or 0 not in flat:
        raise ValueError(f"over_tasks: in_axes must be 0 or None per leaf, one 0 at least; got {in_axes!r}")
    n = next(a.shape[0] for ax, a in zip(flat, jax.tree.leaves(args)) if ax == 0)
    return [_leaf_axes(ax, arg) for ax, arg in zip(axes, args)], n


def _flat_axes(in_axes, args) -> list:
    """The in_axes entry (0 or None) of every leaf of `jax.tree.leaves(args)`, in order."""
    axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
    out = []
    for ax, arg in zip(axes, args):
        if ax is None or isinstance(ax, int):
            out += [ax] * len(jax.tree.leaves(arg))
        else:  # a prefix tree of 0 / None entries, as vmap takes it
            per_prefix = jax.tree.map(lambda a, sub: [a] * len(jax.tree.leaves(sub)), ax, arg, is_leaf=_is_none)
            out += [a for group in jax.tree.leaves(per_prefix, is_leaf=lambda v: isinstance(v, list)) for a in group]
    return out


def _padded(leaf_axes, args, pad):
    """The per-task leaves of `args` padded with `pad` copies of task 0."""
    return tuple(_per_task(lambda a: jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)]), ax, arg)
                 for ax, arg in zip(leaf_axes, args))


def _in_chunks(batched, in_axes, chunk):
    """`batched` (a vmap over tasks) run on `chunk` tasks at a time by `lax.map` when the
    batch has more than `MIN_CHUNKS` chunks: the same program per chunk, a loop over
    chunks. The batch is padded to a multiple of `chunk` (copies of task 0, dropped from
    the result), so the chunk's program is compiled once."""

    def run(*args):
        flat_axes = _flat_axes(in_axes, args)
        leaves, treedef = jax.tree.flatten(args)
        n = next((a.shape[0] for ax, a in zip(flat_axes, leaves) if ax == 0), 0)
        if chunk <= 0 or n <= MIN_CHUNKS * chunk:
            return batched(*args)  # (and bad in_axes: vmap's own error)
        m = -(-n // chunk)
        pad = m * chunk - n

        def split(a):  # explicit sizes: a leaf may have a zero-size axis (no contacts)
            a = jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)]) if pad else a
            return a.reshape(m, chunk, *a.shape[1:])

        def one_chunk(chunk_leaves):
            it = iter(chunk_leaves)
            return batched(*treedef.unflatten([next(it) if ax == 0 else a for ax, a in zip(flat_axes, leaves)]))

        out = jax.lax.map(one_chunk, [split(a) for ax, a in zip(flat_axes, leaves) if ax == 0])
        return jax.tree.map(lambda a: a.reshape(m * chunk, *a.shape[2:])[:n], out)

    return run


def over_tasks(fn, in_axes=0, working_set: int | None = None):
    """`jax.vmap(fn, in_axes)` (outputs on axis 0), evaluated `task_chunk(working_set)` tasks
    at a time and split over `task_mesh()` when there is one. `in_axes`: as for vmap, with
    0 or None per leaf (0: per task, None: shared); `working_set`: one task's bytes
    (`solver.task_working_set` of the trajectory problem), None when unknown."""
    batched = _in_chunks(jax.vmap(fn, in_axes=in_axes), in_axes, task_chunk(working_set))

    def run(*args):
        mesh = task_mesh()
        if mesh is None:
            return batched(*args)
        leaf_axes, n = _axes_and_size(in_axes, args)
        pad = (-n) % mesh.size
        if pad:
            args = _padded(leaf_axes, args, pad)
        specs = tuple(jax.tree.map(lambda ax: P() if ax is None else P(AXIS), tree, is_leaf=_is_none)
                      for tree in leaf_axes)
        out = jax.shard_map(batched, mesh=mesh, in_specs=specs, out_specs=P(AXIS), check_vma=False)(*args)
        return jax.tree.map(lambda a: a[:n], out) if pad else out

    return run


def place(tree):
    """Every JAX array of `tree` not already on all the mesh's devices, replicated onto
    them (NumPy arrays and Python numbers are left as they are: JAX places them)."""
    mesh = task_mesh()
    if mesh is None:
        return tree
    everywhere = set(mesh.devices.flat)
    replicated = NamedSharding(mesh, P())

    def one(a):  # one placement for every call, so a jit's cache key stays the same
        if isinstance(a, jax.core.Tracer):  # called inside an outer trace: nothing to place
            return a
        if isinstance(a, np.ndarray) or (isinstance(a, jax.Array) and not (
                set(a.sharding.device_set) == everywhere and a.sharding.is_equivalent_to(replicated, a.ndim))):
            return jax.device_put(a, replicated)
        return a

    return jax.tree.map(one, tree)


@functools.cache
def _replicated_copy(mesh: Mesh):
    return jax.jit(lambda tree: tree, out_shardings=NamedSharding(mesh, P()))


def whole(tree):
    """`tree` with every array that is split over several processes' devices replicated
    onto all devices (an all-gather), so that each process can read it whole (`np.asarray`);
    unchanged within one process, where a split array is readable as it is."""
    if jax.process_count() == 1:
        return tree
    if not any(isinstance(a, jax.Array) and not a.is_fully_replicated for a in jax.tree.leaves(tree)):
        return tree
    return _replicated_copy(task_mesh())(tree)


class on_mesh:  # noqa: N801  (used like a function: on_mesh(jax.jit(f)))
    """A jitted function (or its `.lower(...)`, `.compile()` forms) that `place`s its
    arguments first and, across processes, hands back its outputs `whole`; other
    attributes are the wrapped function's."""

    def __init__(self, inner):
        self._inner = inner

    def __call__(self, *args):
        return whole(self._inner(*place(args)))

    def lower(self, *args):
        return on_mesh(self._inner.lower(*place(args)))

    def compile(self):
        return on_mesh(self._inner.compile())

    def __getattr__(self, name):
        return getattr(self._inner, name)
