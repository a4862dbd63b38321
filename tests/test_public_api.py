"""The public API (`import cio_jax as cio`) and the README's library examples.

The fast test checks that every `cio.<name>` the README's Python blocks use exists and
that the blocks parse; the slow one runs them (each compiles a trajectory optimiser or an
outer step: minutes on a cold cache)."""

import ast
import json
import pathlib
import re
import subprocess
import sys

import pytest

import cio_jax as cio

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def _examples() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_public_names():
    for name in ("CharacterSpec", "ContactPoint", "load_character", "CostWeights", "make_problem", "sample_tasks",
                 "optimize_tasks", "batch_metrics", "OuterConfig", "make_setup", "init_state", "compiled_outer_step",
                 "train", "load_run", "save_checkpoint", "load_checkpoint", "enable_compilation_cache"):
        assert hasattr(cio, name), name
    assert set(cio.__all__) <= set(dir(cio))


def test_readme_examples_use_only_the_public_api():
    blocks = _examples()
    assert len(blocks) >= 2
    for block in blocks:
        tree = ast.parse(block)
        used = {n.attr for n in ast.walk(tree)
                if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "cio"}
        assert used and used <= set(cio.__all__), sorted(used - set(cio.__all__))


def test_a_submodule_loads_only_what_it_needs():
    # `cio_jax`'s public names load on first use: importing the banded Cholesky loads
    # neither the other stages nor MuJoCo; `cio.<name>` still works, and loads its module
    script = (
        "import json, sys\n"
        "import cio_jax.linalg.banded\n"
        "before = sorted(m for m in sys.modules if m.startswith('cio_jax')), 'mujoco' in sys.modules\n"
        "import cio_jax as cio\n"
        "weights = cio.CostWeights()\n"
        "print(json.dumps({'before': before, 'after': 'cio_jax.cio.costs' in sys.modules,"
        " 'config': 'cio_jax.config.build' in sys.modules, 'same': cio.CostWeights is cio.cio.costs.CostWeights}))\n"
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["before"] == [["cio_jax", "cio_jax.devices", "cio_jax.linalg", "cio_jax.linalg.banded"], False]
    assert out["after"] and out["same"] and not out["config"]
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        cio.not_a_name  # noqa: B018


@pytest.mark.slow  # compiles the biped's optimiser and a swimmer outer step
@pytest.mark.parametrize("index", [0, 1])
def test_readme_examples_run(index):
    exec(compile(_examples()[index], f"README example {index}", "exec"), {})
