"""`pip install .` (not editable) works: the package, its characters and its experiment
configs install, and the CLIs run from another folder.

The new virtual environment reuses this environment's third-party packages through a
`.pth` file (no downloads, seconds), but holds its own non-editable copy of cio_jax; the
checks run from a temporary folder so the source tree is not on the path."""

import json
import pathlib
import shutil
import subprocess
import sys
import sysconfig

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    venv = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = next(venv.glob("lib/python*/site-packages"))
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    python = venv / "bin" / "python"
    # build from a copy: setuptools writes build/ and *.egg-info next to the sources
    source = tmp_path_factory.mktemp("source") / "cio_jax"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".venv", ".git", "runs", "build", "*.egg-info",
                                                                "__pycache__", "outputs", "multirun"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(site), str(source)], check=True, cwd=source,
                   env={"PIP_NO_WARN_SCRIPT_LOCATION": "1", "PATH": "/usr/bin:/bin"})
    return python, site, tmp_path_factory.mktemp("elsewhere")


def test_installed_copy_finds_its_configs_and_characters(installed):
    python, site, elsewhere = installed
    code = ("import json, cio_jax, cio_jax.experiments as e\n"
            "from cio_jax.config.build import compose\n"
            "cfg = compose('train', ['experiment=swimmer'])\n"
            "print(json.dumps({'package': cio_jax.__file__, 'configs': e.__file__, 'character': cfg.character,\n"
            "                  'xml': cio_jax.SWIMMER.xml}))\n")
    run = subprocess.run([str(python), "-c", code], capture_output=True, text=True, cwd=elsewhere, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.strip().splitlines()[-1])
    for key in ("package", "configs", "xml"):
        assert out[key].startswith(str(site)), (key, out[key])  # the installed copy, not the source tree
    assert pathlib.Path(out["xml"]).is_file() and out["character"] == "swimmer"


@pytest.mark.slow  # compiles the swimmer's optimiser (a minute or two on a cold cache)
def test_installed_cli_runs_from_another_folder(installed):
    python, site, elsewhere = installed
    run = subprocess.run([str(python), "-m", "cio_jax.cli.optimize", "experiment=swimmer", "n_tasks=2", "iterations=5",
                          "render.n_tasks=0", "hydra.run.dir=run"], capture_output=True, text=True, cwd=elsewhere,
                         timeout=1200)
    assert run.returncode == 0, run.stderr[-3000:]
    metrics = json.loads((elsewhere / "run" / "metrics.json").read_text())
    assert metrics["n_tasks"] == 2 and len(metrics["tasks"]) == 2
