"""One process of tests/test_distributed.py: `python tests/distributed_worker.py <part> <out.npz>`.

With CIO_JAX_DISTRIBUTED=<host>:<port>,2,<i> it joins a two-process run
(`devices.initialize_distributed`; one CPU device per process, so the mesh "tasks" has 2
devices, one per process); without it, it is the single-process reference. Parts:

- `toy`: an elementwise `over_tasks` of 3 tasks (padded to 4 over the 2 devices);
- `solve`: `toy`, and `optimize_tasks` on N = 2 hopper tasks, T = 4, 3 LM iterations;
- `outer`: `solve`, then one compiled outer step on the hopper (2 trials × 2 segments,
  N = 4, T = 5, a 2 × 8 policy), started at outer step 2 so that the coupling is on and
  the gains and the regression run.

Writes (every process its own file) the results as arrays: `toy` [3, 2], `cost` [N],
`x/<leaf>` [N, ...] of the solve, `outer/<leaf>` of the new TrainState and the metrics,
and `processes`, `devices`, `mesh` (counts).
"""

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

import cio_jax
from cio_jax import devices

distributed = devices.initialize_distributed()  # before anything computes
jax.config.update("jax_enable_x64", True)
cio_jax.enable_compilation_cache()  # $CIO_JAX_JIT_CACHE, as the suite's (conftest.py)
sys.path.insert(0, os.path.dirname(__file__))

from conftest import HOPPER  # noqa: E402

from cio_jax.cio import problem, tasks  # noqa: E402
from cio_jax.cio.costs import CostWeights  # noqa: E402
from cio_jax.joint import outer, policy, regression, segments  # noqa: E402


def flat(prefix: str, tree) -> dict:
    """{prefix/<path>: np.ndarray} of the array leaves of `tree`."""
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {f"{prefix}/{jax.tree_util.keystr(path)}": np.asarray(leaf) for path, leaf in leaves}


def main(part: str, out_path: str) -> None:
    mesh = devices.task_mesh()
    out = {"processes": np.asarray(jax.process_count()), "devices": np.asarray(len(jax.devices())),
           "mesh": np.asarray(0 if mesh is None else mesh.size)}

    toy = devices.on_mesh(jax.jit(devices.over_tasks(lambda x, s: x * s + x.sum(), in_axes=(0, None))))
    out["toy"] = np.asarray(toy(jnp.arange(6.0).reshape(3, 2), jnp.asarray(2.0)))

    if part != "toy":
        ch = cio_jax.load_character(HOPPER)
        task = tasks.sample_tasks(ch, jax.random.PRNGKey(0), 2, distance=0.3)
        state = problem.optimize_tasks(problem.make_problem(ch, 4), ch, task, CostWeights(), iterations=3)
        out["cost"] = np.asarray(state.cost)
        out.update(flat("x", state.x))

    if part == "outer":  # the setup of tests/test_outer.py
        cfg = outer.OuterConfig(horizon=5, n_memory=1, to_iterations=1, warmup=2, fit_warmup=1,
                                policy=policy.PolicyConfig(hidden=8, layers=2),
                                regression=regression.RegressionConfig(learning_rate=1e-3, batch_size=8, epochs=1))
        setup = outer.make_setup(ch, cfg, segments.make_segments(ch, jax.random.PRNGKey(0), 2, 1, 5, distance=0.3))
        state0 = outer.init_state(setup, jax.random.PRNGKey(1))
        state0 = state0._replace(iteration=jnp.asarray(2, state0.iteration.dtype))  # coupling on, fitted
        new_state, metrics = outer.compiled_outer_step(setup)(state0, outer.iteration_key(3, 2))
        out.update(flat("outer/state", new_state))
        out.update(flat("outer/metrics", metrics))

    np.savez(out_path, **out)
    if distributed:
        jax.distributed.shutdown()  # both processes leave together


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
