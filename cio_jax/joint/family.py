"""The training segments' first trajectories X̄ as one family (`outer.family_stages` > 0; ours).

The paper starts every segment from the trivial initialisation; for the swimmer that gives
isolated optima that a network does not interpolate (docs/experiments.md §31–32). With
`family_stages` = S the trajectories that enter the first outer step are instead:

    trials (depth 0)     `cio.goal_family.solve_family`: the forward direction from rest,
                         then every trial's goal reached from it in S turns
    branches (depth j)   their parent's trajectory from the branch step on (the tail held),
                         its goal turned in S steps from the parent's goal to the branch's own
                         (`solve_toward`), depth by depth

each stage `family_iterations` LM iterations of plain CIO at full physics. The outer steps
then run at full physics from step 0 (`outer.task_params`): the family already did the
physics continuation at its root.

Shapes: N segments, S = T + 1 steps.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.cio import goal_family
from cio_jax.cio import problem as problem_lib
from cio_jax.joint import segments as segments_lib
from cio_jax.joint.state import Setup
from cio_jax.model.trajectory import Trajectory

ROOT_ITERATIONS = 500  # the root direction from rest (one task): cio-optimize's swimmer solves with 500


def shifted(x: Trajectory, steps) -> Trajectory:
    """Each trajectory [K] advanced by steps [K]: entry t is the old t + steps, the last held."""
    def one(a, b):
        idx = jnp.minimum(jnp.arange(a.shape[0]) + b, a.shape[0] - 1)
        return a[idx]

    return jax.tree.map(lambda a: jax.vmap(one)(a, jnp.asarray(steps)), x)


def family_trajectories(setup: Setup, x: Trajectory, log=print) -> Trajectory:
    """X̄ [N] of every segment solved as one family (see the module docstring); `x` [N]
    gives the dtype and shapes (the trivial initialisation)."""
    cfg, ch, segs = setup.config, setup.ch, setup.segments
    iterations = cfg.family_iterations
    problem = problem_lib.make_problem(ch, cfg.horizon, cfg.n_memory)
    parent = np.asarray(segs.parent)
    depth = np.zeros(parent.shape[0], int)
    for k in np.flatnonzero(parent >= 0):  # parents precede their children
        depth[k] = depth[parent[k]] + 1
    t0 = time.perf_counter()
    for j in range(depth.max() + 1):
        idx = np.flatnonzero(depth == j)
        tasks, _ = segments_lib.initial_states(ch, segs, x, cfg.n_memory, x.q.dtype)
        mine = jax.tree.map(lambda a: a[idx], tasks)

        def progress(s, st, j=j, n=len(idx)):
            log(f"[cio-train] family, depth {j} ({n} segments): stage {s}/{cfg.family_stages}, cost median "
                f"{float(np.median(np.asarray(st.cost))):.3f}  {time.perf_counter() - t0:.0f} s")

        if j == 0:
            st = goal_family.solve_family(problem, ch, mine, setup.weights, cfg.family_stages, iterations,
                                          max(ROOT_ITERATIONS, cfg.continuation_ramp), cfg.continuation_start,
                                          cfg.continuation_ramp, on_stage=progress)
        else:
            p = parent[idx]
            x0 = shifted(jax.tree.map(lambda a: a[p], x), np.asarray(segs.branch_step)[idx])
            st = goal_family.solve_toward(problem, ch, mine, setup.weights, x0, np.asarray(tasks.goal)[p],
                                          np.asarray(tasks.heading)[p], cfg.family_stages, iterations,
                                          2 * iterations, on_stage=progress)
        x = jax.tree.map(lambda a, b: a.at[jnp.asarray(idx)].set(b.astype(a.dtype)), x, st.x)
    return x
