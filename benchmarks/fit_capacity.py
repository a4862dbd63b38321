"""The imitation phase's fit against the network's size and its data (issue 27 item 6).

Refits a run's re-planning executions (its `imitation_expert.npz`), those of its first K
segments for each `--segments` K (default: all), with a new network of each `--sizes`
LAYERSxHIDDEN for `--epochs` sweeps (the phase's Adam step and noise), then runs the policy
alone on those K training segments (own goals within 0.2 m, median final distance) and,
for T steps from cio-eval's held-out starts, toward their first goals (its test cases of
`--eval-seed`, cio-eval's seed 1 by default: the fraction within 0.2 m at the jump, and
the median distance there). Train error and fit time beside them.

    python benchmarks/fit_capacity.py runs/imit_swimmer_t64/checkpoint.msgpack --sizes 3x250 4x500 --epochs 1500
    python benchmarks/fit_capacity.py runs/imit_swimmer_t64_l4/checkpoint.msgpack --sizes 4x250 --segments 8 16 32 64
    python benchmarks/fit_capacity.py runs/t128_setup/checkpoint.msgpack --expert runs/t128_setup/goal_family_expert.npz \
        --sizes 6x250 --segments 128 --save runs/t128_setup/fits     # then second_leg.py on fits/6x250_k128
"""
import dataclasses
import pathlib
import time

import numpy as np
import run_analysis

ap = run_analysis.parser(__doc__)
ap.add_argument("--sizes", nargs="+", default=["3x250", "4x500"])
ap.add_argument("--segments", type=int, nargs="+", default=None, help="K: fit the first K segments' executions")
ap.add_argument("--epochs", type=int, default=3000)
ap.add_argument("--batch-sizes", type=int, nargs="+", default=None, help="default: the run's regression.batch_size")
ap.add_argument("--learning-rates", type=float, nargs="+", default=None, help="default: the phase's imitation.learning_rate")
ap.add_argument("--seed", type=int, default=0)
run_analysis.add_test_case_arguments(ap)
ap.add_argument("--expert", default=None, help="executions .npz (default: the run's imitation_expert.npz)")
ap.add_argument("--save", default=None, help="folder: each fit as <folder>/<size>_k<K>/checkpoint.msgpack, the run's "
                "state with this policy and its config's network size (for second_leg.py, cio-eval)")
args = ap.parse_args()
cfg, setup, ecfg, state, meta = run_analysis.load(args)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from cio_jax.config.build import imitation_config  # noqa: E402
from cio_jax.evaluation import evaluate  # noqa: E402
from cio_jax.execution import imitation  # noqa: E402
from cio_jax.joint import checkpoint, regression  # noqa: E402

ch, T = setup.ch, setup.config.horizon
expert = imitation.load_rollouts(args.expert or pathlib.Path(args.checkpoint).parent / "imitation_expert.npz")
config = dataclasses.replace(imitation_config(cfg), epochs=args.epochs)
segments = imitation.Segments(setup, state, ecfg, config)
dtype = state.policy.norm.a_mean.dtype
n = segments.own_cost.shape[0]
cases = run_analysis.held_out_cases(args, cfg, ch, 2 * T, T)
first_goals = np.asarray(cases.goals)[:, 0]
print(f"{n} segments, {args.epochs} epochs; held-out: {args.test_cases} first goals (cio-eval seed {args.eval_seed})")
rows = []
for size in args.sizes:
    layers, hidden = map(int, size.split("x"))
    pconfig = dataclasses.replace(setup.config.policy, layers=layers, hidden=hidden)
    sized = dataclasses.replace(setup, config=dataclasses.replace(setup.config, policy=pconfig))
    rollout = evaluate.rollout_function(ch, pconfig, ecfg, setup.config.n_memory)
    grid = [(k, b, lr) for k in args.segments or [n] for b in args.batch_sizes or [cfg.regression.batch_size]
            for lr in args.learning_rates or [config.learning_rate]]
    for k, batch, lr in grid:
        k = min(k, n)
        batched = dataclasses.replace(sized, config=dataclasses.replace(
            sized.config, regression=dataclasses.replace(sized.config.regression, batch_size=batch)))
        fit_config = dataclasses.replace(config, learning_rate=lr)
        data = imitation.samples(imitation.Rollouts(*(a[:k] for a in expert)))
        k_init, k_fit = jax.random.split(jax.random.PRNGKey(args.seed))
        pol = imitation.new_policy(pconfig, data, k_init, dtype)
        t0 = time.perf_counter()
        pol, err = imitation.fit(batched, fit_config, pol, data, k_fit)
        fit_s = time.perf_counter() - t0
        roots = evaluate.root_positions(ch, segments.policy_executions(pconfig, pol)[:k])
        final = evaluate.goal_distance(ch, roots[:, -1], np.asarray(segments.params.cost.task.goal)[:k])
        ro = rollout(pol, setup.weights, cases.q_init, jnp.repeat(jnp.asarray(first_goals)[:, None], T, 1),
                     jnp.asarray(cases.headings)[:, :T])
        held = evaluate.goal_distance(ch, evaluate.root_positions(ch, np.asarray(ro.q))[:, -1], first_goals)
        m = int(data.inputs.shape[0])
        row = dict(size=size, segments=k, samples=m, epochs=args.epochs, batch_size=batch, learning_rate=lr,
                   adam_steps=args.epochs * (m // min(batch, m)), train_error=err,
                   within_0_2m=int(np.sum(final <= 0.2)), n=k, final_distance_median=float(np.median(final)),
                   held_out_first_goal_reached=float(np.mean(held <= 0.2)),
                   held_out_first_goal_distance_median=evaluate.finite_median(held), fit_s=fit_s)
        rows.append(row)
        if args.save:
            saved = dict(meta, config={**meta["config"], "policy": {**meta["config"]["policy"], "layers": layers,
                                                                  "hidden": hidden}})
            fitted = state._replace(policy=pol, opt_state=regression.optimizer(setup.config.regression).init(pol.net))
            row["checkpoint"] = str(checkpoint.save(pathlib.Path(args.save) / f"{size}_k{k}" / "checkpoint.msgpack",
                                                    fitted, saved))
        print(f"{size:8s} {k:4d} segments  batch {batch:4d}  step {lr:.0e}  {row['adam_steps']:7d} Adam steps  "
              f"train err {err:.4f}  own goals {row['within_0_2m']:2d}/{k}  "
              f"median {row['final_distance_median']:.3f} m  held-out first goals "
              f"{row['held_out_first_goal_reached']:.2f} (median {row['held_out_first_goal_distance_median']:.3f} m)"
              f"  fit {fit_s:.0f} s", flush=True)
run_analysis.write(args, "fit_capacity.json",
                   {"checkpoint": args.checkpoint, "expert": args.expert, "eval_seed": args.eval_seed, "rows": rows})
