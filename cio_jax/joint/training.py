"""The training loop around the compiled outer step: logging, checkpoints, NaN stop.

Only Python bookkeeping happens here; all numerics are in `outer.outer_step`. The key of
step k is `outer.iteration_key(seed, k)`, so a run resumed from a checkpoint of step k
continues exactly as the uninterrupted run would have.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import jax
import numpy as np

from cio_jax.joint import outer


def metrics_row(m: outer.OuterMetrics) -> dict:
    """One JSON-able line of the metrics of an outer step."""
    cost = np.asarray(m.cost)
    return {
        "iteration": int(m.iteration) + 1,
        "alpha": float(m.alpha),
        "cost_mean": float(cost.mean()),
        "cost_max": float(cost.max()),
        "cio_cost_mean": float(np.mean(np.asarray(m.cio_cost))),
        "coupling_cost_mean": float(np.mean(np.asarray(m.coupling_cost))),
        "train_error": float(m.train_error),
        "regression_loss": float(m.regression_loss) if bool(m.fitted) else None,  # None: no pass (fit_warmup)
        "gain_rms": float(m.gain_norm),
        "fitted": bool(m.fitted),
    }


def train(step: Callable, state: outer.TrainState, seed: int, iterations: int,
          on_step: Callable[[outer.TrainState, dict], None] | None = None) -> outer.TrainState:
    """Run outer steps from `state.iteration` up to `iterations`.

    `step` is `outer.compiled_outer_step(setup)`; `on_step(state, row)` is called after
    every step (logging, checkpoints). A non-finite cost or error stops the run with an
    error naming the iteration and the tasks."""
    start = int(state.iteration)
    for k in range(start, iterations):
        t0 = time.perf_counter()
        state, m = step(state, outer.iteration_key(seed, k))
        jax.block_until_ready(state)
        row = metrics_row(m)
        row["step_s"] = time.perf_counter() - t0
        bad = ~np.isfinite(np.asarray(m.cost))
        if bad.any() or not np.isfinite(row["train_error"]):
            raise FloatingPointError(
                f"non-finite values at outer iteration {k}: cost of tasks {np.flatnonzero(bad).tolist()}, "
                f"train error {row['train_error']}")
        if on_step is not None:
            on_step(state, row)
    return state
