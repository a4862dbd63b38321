"""The public API (`import cio_jax as cio`) and the README's library examples.

The fast test checks that every `cio.<name>` the README's Python blocks use exists and
that the blocks parse; the slow one runs them (each compiles a trajectory optimiser or an
outer step: minutes on a cold cache)."""

import ast
import pathlib
import re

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


@pytest.mark.slow  # compiles the biped's optimiser and a swimmer outer step
@pytest.mark.parametrize("index", [0, 1])
def test_readme_examples_run(index):
    exec(compile(_examples()[index], f"README example {index}", "exec"), {})
