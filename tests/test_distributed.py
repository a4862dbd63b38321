"""The task batch over two processes (`jax.distributed`, a local coordinator, one CPU device
each) equals the single-process result.

Two worker processes (tests/distributed_worker.py, CIO_JAX_DISTRIBUTED=127.0.0.1:<port>,2,<i>)
form one mesh "tasks" of 2 devices, one per process, and split every batched stage over
it (JAX's CPU collectives: gloo, the default of jax 0.10). A third process, without the
variable, computes the same on one device. Each worker writes the whole batch (`on_mesh`
replicates split outputs across processes), so both files are compared with the reference.

Wall time: JAX's CPU cache key includes the process's own topology, and only process 0
writes the persistent cache, so process 1 compiles its programs afresh on every run (and
the three processes share the machine's cores). Measured on 2 shared cores, cache warm:
the default test (no physics) 17 s, `optimize_tasks` 68–119 s and the outer step 436 s
(both in `make test-slow`).
"""

import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from cio_jax import devices

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WORKER = os.path.join(ROOT, "tests", "distributed_worker.py")
TIMEOUT_S = 900


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(part: str, folder) -> list[dict]:
    """[process 0's, process 1's, the single process's] results of `part`."""
    env = dict(os.environ)
    for name in (devices.ENV_HOST_DEVICES, devices.ENV_DISTRIBUTED):
        env.pop(name, None)
    # one CPU device per process; the suite's other flags (its compile level, conftest.py) stay
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                                if "xla_force_host_platform_device_count" not in f)
    port = _free_port()
    names = ["process0", "process1", "single"]
    jobs = []
    for i, name in enumerate(names):
        job_env = dict(env, **{devices.ENV_DISTRIBUTED: f"127.0.0.1:{port},2,{i}"}) if i < 2 else env
        log = open(folder / f"{name}.log", "w+")
        jobs.append((subprocess.Popen([sys.executable, WORKER, part, str(folder / f"{name}.npz")], cwd=ROOT,
                                      env=job_env, stdout=log, stderr=subprocess.STDOUT), log))
    failed = []
    for name, (job, log) in zip(names, jobs):
        try:
            job.wait(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            job.kill()
            job.wait()
        log.seek(0)
        if job.returncode != 0:
            failed.append(f"--- {name}: exit status {job.returncode}\n{log.read()[-3000:]}")
        log.close()
    if failed:
        for job, _ in jobs:  # one worker gone: the other waits on it
            if job.poll() is None:
                job.kill()
                job.wait()
        pytest.fail("distributed workers failed:\n" + "\n".join(failed))
    return [dict(np.load(folder / f"{name}.npz")) for name in names]


# The policy network is float32, and what is computed from it (the regression's metrics).
FLOAT32 = ("outer/state/.policy", "outer/state/.opt_state", "outer/metrics/.train_error",
           "outer/metrics/.regression_loss")


def _compare(split: dict, single: dict, prefix: str) -> None:
    """Every array of `single` under `prefix` against `split`'s. Each device runs the
    per-task program on its share of the batch (N / 2 tasks, against N in one vmap): the
    same float64 arithmetic up to XLA's batching of reductions (~1e-15 relative), and the
    LM's accept/reject decisions are far from ties, so float64 results agree to 1e-9
    relative to each array's scale, as in tests/test_devices.py (measured: 2e-14, the
    trajectories after 3 LM iterations). The regression sums over samples from both
    devices in float32, in another order: its network and metrics to 1e-6, about 8 float32
    roundings (measured: 3e-9). Integer and boolean leaves (iteration, accepted, fitted)
    exactly."""
    keys = [k for k in single if k.startswith(prefix)]
    assert keys, prefix
    for k in keys:
        a, b = split[k], single[k]
        assert a.shape == b.shape and a.dtype == b.dtype, k
        if b.dtype.kind in "biu":
            np.testing.assert_array_equal(a, b, err_msg=k)
        elif b.size:
            error = float(np.max(np.abs(a.astype(np.float64) - b))) / (1.0 + float(np.max(np.abs(b))))
            assert error < (1e-6 if k.startswith(FLOAT32) else 1e-9), (k, error)


def _check_layout(results) -> None:
    p0, p1, single = results
    for p in (p0, p1):
        assert int(p["processes"]) == 2 and int(p["devices"]) == 2 and int(p["mesh"]) == 2
    assert int(single["processes"]) == 1 and int(single["mesh"]) == 0  # one device: no mesh
    for p in (p0, p1):  # 3 tasks padded to 4 over 2 devices; elementwise: exact
        np.testing.assert_array_equal(p["toy"], single["toy"])


def test_split_over_two_processes(tmp_path):
    """The default suite's check (no physics: seconds): two processes join, the mesh spans
    their devices, and a padded `over_tasks` through `on_mesh` comes back whole in both."""
    _check_layout(_run("toy", tmp_path))


@pytest.mark.slow  # 68–119 s on 2 shared cores: the hopper's LM step compiled afresh in process 1
def test_optimize_tasks_over_two_processes(tmp_path):
    results = _run("solve", tmp_path)
    _check_layout(results)
    single = results[2]
    assert len({round(float(c), 6) for c in single["cost"]}) == 2  # two different tasks
    for p in results[:2]:
        _compare(p, single, "cost")
        _compare(p, single, "x/")


@pytest.mark.slow  # 436 s: the hopper's outer step compiled in process 1 (and cold in all three: 690 s)
def test_outer_step_over_two_processes(tmp_path):
    results = _run("outer", tmp_path)
    _check_layout(results)
    single = results[2]
    assert bool(single["outer/metrics/.fitted"]) and float(single["outer/metrics/.alpha"]) > 0
    for p in results[:2]:
        _compare(p, single, "cost")
        _compare(p, single, "outer/")


def test_distributed_arguments_from_the_environment():
    assert devices.distributed_arguments("") is None
    assert devices.distributed_arguments("auto") == {}
    assert devices.distributed_arguments("10.0.0.1:1234,4,3") == {
        "coordinator_address": "10.0.0.1:1234", "num_processes": 4, "process_id": 3}
    for bad in ("10.0.0.1:1234,4", "10.0.0.1,4,0", "10.0.0.1:1234,2,2", "host:1,two,0"):
        with pytest.raises(ValueError, match="CIO_JAX_DISTRIBUTED: must be 'auto' or"):
            devices.distributed_arguments(bad)
