"""The imitation phase's fit against the network's size (issue 27 item 6).

Refits a run's re-planning executions (its `imitation_expert.npz`) with a new network of
each `--sizes` LAYERSxHIDDEN for `--epochs` sweeps (the phase's Adam step and noise), then
runs the policy alone on the training segments: train error, own goals within 0.2 m,
median final distance, fit time.

    python benchmarks/fit_capacity.py runs/imit_swimmer_t64/checkpoint.msgpack --sizes 3x250 4x500 --epochs 1500
"""
import dataclasses
import pathlib
import time

import numpy as np
import run_analysis

ap = run_analysis.parser(__doc__)
ap.add_argument("--sizes", nargs="+", default=["3x250", "4x500"])
ap.add_argument("--epochs", type=int, default=3000)
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()
cfg, setup, ecfg, state, meta = run_analysis.load(args)
import jax  # noqa: E402

from cio_jax.config.build import imitation_config  # noqa: E402
from cio_jax.evaluation import evaluate  # noqa: E402
from cio_jax.execution import imitation  # noqa: E402

expert = imitation.Rollouts(**dict(np.load(pathlib.Path(args.checkpoint).parent / "imitation_expert.npz")))
config = dataclasses.replace(imitation_config(cfg), epochs=args.epochs)
segments = imitation.Segments(setup, state, ecfg, config)
data = imitation.samples(expert)
dtype = state.policy.norm.a_mean.dtype
n = segments.own_cost.shape[0]
print(f"{n} segments, {data.inputs.shape[0]} samples, {args.epochs} epochs")
rows = []
for size in args.sizes:
    layers, hidden = map(int, size.split("x"))
    pconfig = dataclasses.replace(setup.config.policy, layers=layers, hidden=hidden)
    sized = dataclasses.replace(setup, config=dataclasses.replace(setup.config, policy=pconfig))
    k_init, k_fit = jax.random.split(jax.random.PRNGKey(args.seed))
    pol = imitation.new_policy(pconfig, data, k_init, dtype)
    t0 = time.perf_counter()
    pol, err = imitation.fit(sized, config, pol, data, k_fit)
    fit_s = time.perf_counter() - t0
    roots = evaluate.root_positions(setup.ch, segments.policy_executions(pconfig, pol))
    final = evaluate.goal_distance(setup.ch, roots[:, -1], segments.params.cost.task.goal)
    row = dict(size=size, epochs=args.epochs, train_error=err, within_0_2m=int(np.sum(final <= 0.2)), n=n,
               final_distance_median=float(np.median(final)), fit_s=fit_s)
    rows.append(row)
    print(f"{size:8s}  train err {err:.4f}  own goals {row['within_0_2m']:2d}/{n}  "
          f"median {row['final_distance_median']:.3f} m  fit {fit_s:.0f} s", flush=True)
run_analysis.write(args, "fit_capacity.json", {"checkpoint": args.checkpoint, "rows": rows})
