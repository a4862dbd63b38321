"""cio_jax: contact-invariant trajectory optimisation and policy learning on MJX.

    import cio_jax as cio

    ch = cio.load_character(cio.BIPED)                       # or any MJCF: cio.CharacterSpec(...)
    tasks = cio.sample_tasks(ch, jax.random.PRNGKey(0), 2)   # N tasks: starts and goals
    problem = cio.make_problem(ch, horizon=40)
    state = cio.optimize_tasks(problem, ch, tasks, cio.CostWeights(), iterations=5)
    cio.batch_metrics(ch, state.x, tasks)

The packages inside, one room per stage of the method (docs/design.md): `model`
(characters, configuration manifold, trajectories, MJX physics), `linalg` (banded
Cholesky), `solver` (window least squares, Levenberg–Marquardt), `cio` (costs, problems,
tasks, metrics), `joint` (observation, policy, coupling, gains, regression, segments, the
outer step, training, checkpoints), `execution`, `evaluation`, `config`, `cli`, and
`experimental` for what is not the paper's.
"""

import os as _os

# Offscreen rendering on headless machines: MuJoCo picks its GL backend at import time.
_os.environ.setdefault("MUJOCO_GL", "egl")

# XLA's Eigen pool single-threaded (set while chasing a hang of the outer step whose real
# cause was concurrent batched LAPACK calls, see banded.spd_solve; kept so compiled
# programs and the persistent cache stay the same). Must be set before JAX creates its
# CPU backend.
_FLAG = "--xla_cpu_multi_thread_eigen=false"
if _FLAG.split("=")[0] not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

# One host device per core, so that the task batch is split over the cores
# (`cio_jax/devices.py`; CIO_JAX_HOST_DEVICES=1 keeps one device).
from cio_jax import devices as _devices  # noqa: E402

_os.environ["XLA_FLAGS"] = _devices.xla_flags_with_host_devices(_os.environ.get("XLA_FLAGS", ""))

__version__ = "0.2.0"

# The public API, loaded on first use (module `__getattr__`, PEP 562): `import cio_jax` and
# `import cio_jax.linalg.banded` load only what they need, not every stage of the method.
# (MJX's optional-backend notices, printed when it is imported, are caught where it is:
# `model/character.py`.)
_PUBLIC = {
    "CostWeights": "cio_jax.cio.costs", "TaskData": "cio_jax.cio.costs",
    "batch_metrics": "cio_jax.cio.metrics", "passes": "cio_jax.cio.metrics", "summarize": "cio_jax.cio.metrics",
    "initial_trajectories": "cio_jax.cio.problem", "make_problem": "cio_jax.cio.problem",
    "optimize_tasks": "cio_jax.cio.problem",
    "restart_rounds": "cio_jax.cio.restarts", "restart_stuck": "cio_jax.cio.restarts",
    "sample_tasks": "cio_jax.cio.tasks",
    "build_setup": "cio_jax.config.build", "load_run": "cio_jax.config.build",
    "enable_compilation_cache": "cio_jax.config.runtime",
    "make_test_cases": "cio_jax.evaluation.evaluate", "rollout_function": "cio_jax.evaluation.evaluate",
    "rollout_metrics": "cio_jax.evaluation.evaluate",
    "load_checkpoint": ("cio_jax.joint.checkpoint", "load"), "save_checkpoint": ("cio_jax.joint.checkpoint", "save"),
    "compiled_outer_step": "cio_jax.joint.outer", "iteration_key": "cio_jax.joint.outer",
    "outer_step": "cio_jax.joint.outer",
    "PolicyConfig": "cio_jax.joint.policy",
    "RegressionConfig": "cio_jax.joint.regression",
    "make_segments": "cio_jax.joint.segments",
    "OuterConfig": "cio_jax.joint.state", "Setup": "cio_jax.joint.state", "TrainState": "cio_jax.joint.state",
    "init_state": "cio_jax.joint.state", "make_setup": "cio_jax.joint.state",
    "train": "cio_jax.joint.training",
    "CharacterSpec": "cio_jax.model.character", "ContactPoint": "cio_jax.model.character",
    "SpecError": "cio_jax.model.character", "load_character": "cio_jax.model.character",
    "BIPED": "cio_jax.model.characters", "SPECS": "cio_jax.model.characters", "SWIMMER": "cio_jax.model.characters",
    "spec_by_name": "cio_jax.model.characters",
}

__all__ = sorted(_PUBLIC, key=lambda name: (not name[0].isupper(), name))


def __getattr__(name: str):
    """`cio_jax.<public name>`: imports its module on first use, then keeps the value."""
    where = _PUBLIC.get(name)
    if where is None:
        raise AttributeError(f"module 'cio_jax' has no attribute {name!r}")
    import importlib

    module, attr = where if isinstance(where, tuple) else (where, name)
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
