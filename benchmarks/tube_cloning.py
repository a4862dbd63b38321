"""Does cloning re-planning from perturbed starts make a walker's policy robust? (issue 27 item 5)

`fall_spread.py` found the default biped's policy falling in ~40 % of its training segments'
executions when the start's root velocity moves by 5 cm/s, while re-planning acting holds
every such start up to 0.3 m/s. So the data that would hold them exists. This benchmark
asks whether the network learns it when it is there:

1. re-planning acts on every training segment from `--draws` starts kicked by `--sigma` m/s
   (random horizontal directions; `fall_spread.kicked_runner`), its executed states and
   first actions kept by the phase's cost filter (`imitation.Segments.labelled`);
2. two fresh networks of the run's size are fitted as the phase's first fit is
   (`imitation.fit`, its epochs): on re-planning's unperturbed executions alone (the
   run's cached `imitation_expert.npz`: the phase's clone), and on those plus the kicked
   ones;
3. each drives the segments alone at the σ of `--eval-sigmas` (`fall_spread.spread`).

    python benchmarks/tube_cloning.py runs/biped_def/checkpoint.msgpack
"""

from __future__ import annotations

import pathlib

import fall_spread
import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--sigma", type=float, default=0.1, help="m/s, the kicks of the extra expert executions")
    ap.add_argument("--draws", type=int, default=4, help="kicked expert executions per segment")
    ap.add_argument("--eval-sigmas", type=float, nargs="+", default=[0.0, 0.05, 0.1])
    ap.add_argument("--eval-seeds", type=int, default=8)
    args = ap.parse_args()
    cfg, setup, ecfg, state, _ = run_analysis.load(args)
    import time

    import jax
    import numpy as np

    from cio_jax.config.build import imitation_config
    from cio_jax.execution import imitation
    from cio_jax.joint import outer, regression

    icfg = imitation_config(cfg)
    seg = imitation.Segments(setup, state, ecfg, icfg)
    cache = pathlib.Path(args.checkpoint).parent / "imitation_expert.npz"
    expert = imitation.Rollouts(**dict(np.load(cache))) if cache.exists() else seg.rollouts()
    base = imitation.samples(expert)

    t0 = time.perf_counter()
    run = fall_spread.kicked_runner(setup, ecfg, state, "replanning", icfg.iterations)
    kicks = fall_spread.random_kicks(jax.random.PRNGKey(123), args.sigma, args.draws, state.x.q.shape[0],
                                     state.x.q.dtype)
    raw = run(state.x, seg.params, kicks)  # MPCRollout, leaves [draws, N, ...]
    kicked = [imitation.samples(seg.labelled(jax.tree.map(lambda a, d=d: a[d], raw))) for d in range(args.draws)]
    print(f"re-planning from {args.draws} × {state.x.q.shape[0]} kicked starts: "
          f"{sum(k.inputs.shape[0] for k in kicked)} samples kept, {time.perf_counter() - t0:.0f} s", flush=True)
    datasets = {
        "unperturbed expert (the phase's clone)": base,
        f"+ {args.draws} kicked starts at {args.sigma} m/s": regression.Samples(
            np.concatenate([base.inputs] + [k.inputs for k in kicked]),
            np.concatenate([base.targets] + [k.targets for k in kicked])),
    }
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)
    dtype = state.policy.norm.a_mean.dtype
    result = {"checkpoint": args.checkpoint, "sigma": args.sigma, "draws": args.draws, "fits": []}
    for name, data in datasets.items():
        t0 = time.perf_counter()
        k_init, k_fit = jax.random.split(jax.random.PRNGKey(7))
        pol = imitation.new_policy(setup.config.policy, data, k_init, dtype)
        pol, err = imitation.fit(setup, icfg, pol, data, k_fit)
        print(f"{name}: {data.inputs.shape[0]} samples, {icfg.epochs} epochs, train error {err:.4f}, "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
        rows = fall_spread.spread(setup, ecfg, state, params, args.eval_sigmas, args.eval_seeds, policy=pol,
                                  label=f"  {name}: ")
        result["fits"].append({"data": name, "samples": int(data.inputs.shape[0]), "train_error": err, "rows": rows})
    run_analysis.write(args, "tube_cloning.json", result)


if __name__ == "__main__":
    main()
