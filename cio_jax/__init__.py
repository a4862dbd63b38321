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

# MJX prints optional-backend notices ("Failed to import warp") when imported: keep them off
# the terminal, in the `mujoco` logger (the CLI writes it to <run dir>/libraries.log).
import contextlib as _contextlib  # noqa: E402
import io as _io  # noqa: E402
import logging as _logging  # noqa: E402

with _contextlib.redirect_stdout(_io.StringIO()) as _notices:
    from mujoco import mjx as _mjx  # noqa: E402, F401
if _notices.getvalue().strip():
    _logging.getLogger("mujoco").info(_notices.getvalue().strip())

from cio_jax.cio.costs import CostWeights, TaskData  # noqa: E402
from cio_jax.cio.metrics import batch_metrics, passes, summarize  # noqa: E402
from cio_jax.cio.problem import initial_trajectories, make_problem, optimize_tasks  # noqa: E402
from cio_jax.cio.restarts import restart_stuck  # noqa: E402
from cio_jax.cio.tasks import sample_tasks  # noqa: E402
from cio_jax.config.build import build_setup, load_run  # noqa: E402
from cio_jax.config.runtime import enable_compilation_cache  # noqa: E402
from cio_jax.evaluation.evaluate import make_test_cases, rollout_function, rollout_metrics  # noqa: E402
from cio_jax.joint.checkpoint import load as load_checkpoint  # noqa: E402
from cio_jax.joint.checkpoint import save as save_checkpoint  # noqa: E402
from cio_jax.joint.outer import compiled_outer_step, iteration_key, outer_step  # noqa: E402
from cio_jax.joint.policy import PolicyConfig  # noqa: E402
from cio_jax.joint.regression import RegressionConfig  # noqa: E402
from cio_jax.joint.segments import make_segments  # noqa: E402
from cio_jax.joint.state import OuterConfig, Setup, TrainState, init_state, make_setup  # noqa: E402
from cio_jax.joint.training import train  # noqa: E402
from cio_jax.model.character import CharacterSpec, ContactPoint, SpecError, load_character  # noqa: E402
from cio_jax.model.characters import BIPED, SPECS, SWIMMER, spec_by_name  # noqa: E402

__all__ = [
    "BIPED", "SPECS", "SWIMMER", "CharacterSpec", "ContactPoint", "CostWeights", "OuterConfig", "PolicyConfig",
    "RegressionConfig", "Setup", "SpecError", "TaskData", "TrainState", "batch_metrics", "build_setup",
    "compiled_outer_step", "enable_compilation_cache", "init_state", "initial_trajectories", "iteration_key",
    "load_character", "load_checkpoint", "load_run", "make_problem", "make_segments", "make_setup",
    "make_test_cases", "optimize_tasks", "outer_step", "passes", "restart_stuck", "rollout_function", "rollout_metrics",
    "sample_tasks", "save_checkpoint", "spec_by_name", "summarize", "train",
]
