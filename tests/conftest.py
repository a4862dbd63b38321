"""Shared test setup: float64, a persistent compilation cache, and the test characters.

JAX compile time dominates this suite (jacfwd through the physics costs seconds to a
minute per function on a small CPU), so characters are loaded once per session and compiled functions are
shared through module-scoped fixtures; the persistent cache makes re-runs cheap. Set
CIO_JAX_JIT_CACHE to point the cache elsewhere (e.g. an empty folder, to time a cold run).

The suite compiles with LLVM's optimisation level 0 (`--xla_backend_optimization_level=0`):
its programs run a few iterations each, so compiling is most of their time, and level 0
compiles about 1.5x faster (test_outer + test_gains, cold: 449 s -> 297 s; docs/experiments.md
§13). It changes the code generated, not the HLO: results differ by rounding at most; XLA_FLAGS naming
a level already wins.
"""

import os
import pathlib

if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update(
    "jax_compilation_cache_dir",
    os.environ.get("CIO_JAX_JIT_CACHE", os.path.expanduser("~/.cache/cio_jax/jit")),
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

import pytest  # noqa: E402

from cio_jax.model.character import CharacterSpec, ContactPoint, load_character  # noqa: E402
from cio_jax.model.characters import BIPED, SWIMMER  # noqa: E402

MODELS = pathlib.Path(__file__).parent / "models"

# The tiny solver-test character: free root, two hinged legs, one contact site per foot.
HOPPER = CharacterSpec(
    xml=str(MODELS / "hopper3d.xml"),
    root_joints=("root",),
    contact_points=(ContactPoint("foot_l", site="foot_l"), ContactPoint("foot_r", site="foot_r")),
    friction=1.0,
    goal_space="horizontal",
)


@pytest.fixture(scope="session")
def biped():
    return load_character(BIPED)


@pytest.fixture(scope="session")
def swimmer():
    return load_character(SWIMMER)


@pytest.fixture(scope="session")
def hopper():
    return load_character(HOPPER)


# Cold seconds per file (pytest --durations, empty compilation cache, two workers; docs/experiments.md
# §34's runs). `make test` hands files to its two workers in this order, the longest first
# (--no-loadscope-reorder), so that neither finishes with a long file still to run.
COLD_SECONDS = {
    "test_gains.py": 121, "test_replanning.py": 105, "test_outer.py": 102, "test_solver.py": 58,
    "test_execute.py": 36, "test_banded.py": 36, "test_rnea_derivatives.py": 33, "test_physics.py": 32,
    "test_play.py": 28, "test_mjx_execution.py": 25, "test_hard_physics.py": 25, "test_policy.py": 22,
    "test_cast.py": 17, "test_rigid_body.py": 14, "test_regression.py": 14, "test_third_party.py": 11,
    "test_standing.py": 10,
}


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: -COLD_SECONDS.get(item.path.name, 0))  # stable: a file keeps its order
