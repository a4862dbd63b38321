"""`cio-train` killed with SIGKILL in the middle of a run and continued with `resume=true`
ends with the same checkpoint arrays and the same metrics as an uninterrupted run.

A tiny swimmer run (2 segments, T = 6, a 2 × 16 network, 24 outer steps, a checkpoint every
4): the uninterrupted run first, then the same command killed once its metrics show step 6,
then resumed. Both runs execute the same compiled step (the second and third processes load
it from the persistent cache), so the arrays must agree bit for bit; the metrics agree in
everything but their wall-clock fields. The kill lands between steps 6 and 24, so the
resume restarts from the checkpoint of step 4 or a later one and recomputes the steps after it.
"""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from flax import serialization

TIMING = {"step_s", "elapsed_s"}


def _command(run_dir, *extra):
    exe = pathlib.Path(sys.executable).parent / "cio-train"
    return [str(exe), "experiment=swimmer", "n_trials=1", "n_branches=1", "horizon=6", "outer_iterations=24",
            "outer.warmup=8", "outer.fit_warmup=4", "policy.hidden=16", "policy.layers=2", "regression.epochs=2",
            "regression.batch_size=4", "imitation.epochs=0", "checkpoint_every=4", f"hydra.run.dir={run_dir}", *extra]


def _env():
    env = dict(os.environ)
    env.setdefault("CIO_JAX_JIT_CACHE", os.path.expanduser("~/.cache/cio_jax/jit"))
    return env


def _arrays(path):
    return serialization.msgpack_restore(pathlib.Path(path).read_bytes())["arrays"]


def _metrics(run_dir):
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.mark.slow  # three cio-train processes; the first compiles a small outer step (1-2 min cold)
def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    done = subprocess.run(_command(whole), env=_env(), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]

    proc = subprocess.Popen(_command(killed), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics, deadline = killed / "metrics.jsonl", time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.is_file() and len(metrics.read_text().splitlines()) >= 6:
            break
        time.sleep(0.005)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_before = len(metrics.read_text().splitlines())
    assert 6 <= n_before < 24 and not (killed / "train_summary.json").exists()

    resumed = subprocess.run(_command(killed, "resume=true"), env=_env(), capture_output=True, text=True, timeout=900)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resuming" in resumed.stdout

    a, b = _arrays(whole / "checkpoint.msgpack"), _arrays(killed / "checkpoint.msgpack")
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)  # the same compiled step: bit for bit
    assert _metrics(whole) == _metrics(killed)
    assert [r["iteration"] for r in _metrics(killed)] == list(range(1, 25))
