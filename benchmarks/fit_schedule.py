"""The imitation phase's fit against its length and its step schedule (issue 27 item 6).

Refits a run's re-planning executions (its `imitation_expert.npz`) with a new network of
the run's size for each `--epochs` and each schedule (Adam's constant step, or the step
decayed to 0 over the fit by a cosine), then runs the policy alone on the training
segments: train error, own goals within 0.2 m, median final distance, fit time.

    python benchmarks/fit_schedule.py runs/imit_swimmer_t32_e10k/checkpoint.msgpack --epochs 3000 10000
"""
import dataclasses
import pathlib
import time

import numpy as np
import run_analysis

ap = run_analysis.parser(__doc__)
ap.add_argument("--epochs", type=int, nargs="+", default=[3000])
ap.add_argument("--schedules", nargs="+", default=["constant", "cosine"], choices=["constant", "cosine"])
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()
cfg, setup, ecfg, state, meta = run_analysis.load(args)
import jax  # noqa: E402

from cio_jax.config.build import imitation_config  # noqa: E402
from cio_jax.evaluation import evaluate  # noqa: E402
from cio_jax.execution import imitation  # noqa: E402

expert_path = pathlib.Path(args.checkpoint).parent / "imitation_expert.npz"
expert = imitation.Rollouts(**dict(np.load(expert_path)))
base = imitation_config(cfg)
segments = imitation.Segments(setup, state, ecfg, base)
data = imitation.samples(expert)
pconfig, dtype = setup.config.policy, state.policy.norm.a_mean.dtype
axes = 2 if setup.ch.spec.goal_space == "horizontal" else 3
goal = np.asarray(segments.params.cost.task.goal)[:, :axes]
n = goal.shape[0]
print(f"{n} segments, {data.inputs.shape[0]} samples; network {pconfig.layers} x {pconfig.hidden}")
rows = []
for epochs in args.epochs:
    for schedule in args.schedules:
        key = jax.random.PRNGKey(args.seed)
        k_init, k_fit = jax.random.split(key)
        pol = imitation.new_policy(pconfig, data, k_init, dtype)
        t0 = time.perf_counter()
        pol, err = imitation.fit(setup, dataclasses.replace(base, epochs=epochs), pol, data, k_fit,
                                 decay=schedule == "cosine")
        fit_s = time.perf_counter() - t0
        roots = evaluate.root_positions(setup.ch, segments.policy_executions(pconfig, pol))
        final = np.linalg.norm(roots[:, -1, :axes] - goal, axis=1)
        row = dict(epochs=epochs, schedule=schedule, train_error=err, within_0_2m=int(np.sum(final <= 0.2)),
                   n=n, final_distance_median=float(np.median(final)), fit_s=fit_s)
        rows.append(row)
        print(f"epochs {epochs:6d}  {schedule:8s}  train err {err:.4f}  own goals {row['within_0_2m']:2d}/{n}  "
              f"median {row['final_distance_median']:.3f} m  fit {fit_s:.0f} s", flush=True)
run_analysis.write(args, "fit_schedule.json", {"checkpoint": args.checkpoint, "rows": rows})
