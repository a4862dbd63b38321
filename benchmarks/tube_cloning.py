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

`--size LxH`: networks of L hidden layers of H units instead of the run's. The kicked
samples are cached next to the checkpoint (`tube_expert_<σ>x<draws>.npz`).

    python benchmarks/tube_cloning.py runs/biped_def/checkpoint.msgpack
    python benchmarks/tube_cloning.py runs/biped_def/checkpoint.msgpack --size 6x250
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
    ap.add_argument("--size", default=None, help="LxH: hidden layers x units of the fitted networks (default: the run's)")
    args = ap.parse_args()
    cfg, setup, ecfg, state, _ = run_analysis.load(args)
    import dataclasses
    import time

    import jax
    import numpy as np

    from cio_jax.config.build import imitation_config
    from cio_jax.execution import imitation
    from cio_jax.joint import regression

    icfg = imitation_config(cfg)
    seg = imitation.Segments(setup, state, ecfg, icfg)
    cache = pathlib.Path(args.checkpoint).parent / "imitation_expert.npz"
    expert = imitation.Rollouts(**dict(np.load(cache))) if cache.exists() else seg.rollouts()
    base = imitation.samples(expert)

    tube_cache = pathlib.Path(args.checkpoint).parent / f"tube_expert_{args.sigma}x{args.draws}.npz"
    if tube_cache.exists():
        kicked = regression.Samples(**dict(np.load(tube_cache)))
    else:
        t0 = time.perf_counter()
        run = fall_spread.kicked_runner(setup, ecfg, state, "replanning", icfg.iterations)
        kicks = fall_spread.random_kicks(jax.random.PRNGKey(123), args.sigma, args.draws, state.x.q.shape[0],
                                         state.x.q.dtype)
        raw = run(state.x, seg.params, kicks)  # MPCRollout, leaves [draws, N, ...]
        parts = [imitation.samples(seg.labelled(jax.tree.map(lambda a, d=d: a[d], raw))) for d in range(args.draws)]
        kicked = regression.Samples(np.concatenate([k.inputs for k in parts]), np.concatenate([k.targets for k in parts]))
        np.savez(tube_cache, **kicked._asdict())
        print(f"re-planning from {args.draws} × {state.x.q.shape[0]} kicked starts: "
              f"{kicked.inputs.shape[0]} samples kept, {time.perf_counter() - t0:.0f} s", flush=True)
    datasets = {
        "unperturbed expert (the phase's clone)": base,
        f"+ {args.draws} kicked starts at {args.sigma} m/s": regression.Samples(
            np.concatenate([base.inputs, kicked.inputs]), np.concatenate([base.targets, kicked.targets])),
    }
    if args.size:
        layers, hidden = (int(v) for v in args.size.lower().split("x"))
        pconfig = dataclasses.replace(setup.config.policy, layers=layers, hidden=hidden)
        setup = dataclasses.replace(setup, config=dataclasses.replace(setup.config, policy=pconfig))
    dtype = state.policy.norm.a_mean.dtype
    size = f"{setup.config.policy.layers}x{setup.config.policy.hidden}"
    result = {"checkpoint": args.checkpoint, "sigma": args.sigma, "draws": args.draws, "size": size, "fits": []}
    for name, data in datasets.items():
        t0 = time.perf_counter()
        k_init, k_fit = jax.random.split(jax.random.PRNGKey(7))
        pol = imitation.new_policy(setup.config.policy, data, k_init, dtype)
        pol, err = imitation.fit(setup, icfg, pol, data, k_fit)
        print(f"{name}, {size}: {data.inputs.shape[0]} samples, {icfg.epochs} epochs, train error {err:.4f}, "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
        rows = fall_spread.spread(setup, ecfg, state, seg.params, args.eval_sigmas, args.eval_seeds, policy=pol,
                                  label=f"  {name}: ")
        result["fits"].append({"data": name, "samples": int(data.inputs.shape[0]), "train_error": err, "rows": rows})
    run_analysis.write(args, "tube_cloning.json" if args.size is None else f"tube_cloning_{size}.json", result)


if __name__ == "__main__":
    main()
