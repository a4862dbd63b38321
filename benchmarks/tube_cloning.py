"""Does cloning re-planning from perturbed starts make a walker's policy robust? (issue 27 item 5)

`fall_spread.py` found the default biped's policy falling in ~40 % of its training segments'
executions when the start's root velocity moves by 5 cm/s, while re-planning acting holds
every such start up to 0.3 m/s. So the data that would hold them exists. This benchmark
asks whether the network learns it when it is there:

1. re-planning acts on every training segment from `--draws` starts kicked by `--sigma` m/s
   (random horizontal directions; `imitation.Segments.kicked_rollouts`), its executed states and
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
    python benchmarks/tube_cloning.py runs/biped_def/checkpoint.msgpack --size 6x250 --reconverge 160
    python benchmarks/tube_cloning.py runs/biped_def/checkpoint.msgpack --size 6x250 --final-learning-rate 1e-5 --fit-draws 1 2 4
"""

from __future__ import annotations

import pathlib

import fall_spread
import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def reconverged(setup, state, iterations: int):
    """The run's state with X̄ replaced by `iterations` LM iterations of each segment's
    re-planning problem pinned at its start (so the expert's first re-plan is at its fixed
    point; X̄ itself was optimised with the coupling to the joint method's policy)."""
    import jax

    from cio_jax import solver
    from cio_jax.joint import outer, replanning

    pinned, _ = replanning.make_problem(setup.ch, setup.config.horizon, setup.config.n_memory)
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)

    def one(xi, p):
        pin = replanning.pin_params(p, xi, 0)
        st = replanning.replan(pinned, xi, pin, 0, iterations)
        return st.x, solver.cost(pinned, xi, pin), st.cost

    x, before, after = jax.jit(jax.vmap(one, in_axes=(0, outer.PARAM_AXES)))(state.x, params)
    print(f"X̄ re-converged by {iterations} LM iterations: re-planning cost median {float(jax.numpy.median(before)):.3f}"
          f" → {float(jax.numpy.median(after)):.3f}", flush=True)
    return state._replace(x=x)


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--sigma", type=float, default=0.1, help="m/s, the kicks of the extra expert executions")
    ap.add_argument("--draws", type=int, default=4, help="perturbed expert executions per segment (0: the clone only)")
    ap.add_argument("--iterations", type=int, default=None,
                    help="LM iterations of the expert's re-plans (default: the run's imitation.iterations)")
    ap.add_argument("--eval-sigmas", type=float, nargs="+", default=[0.0, 0.05, 0.1])
    ap.add_argument("--eval-seeds", type=int, default=8)
    run_analysis.add_size_argument(ap)
    ap.add_argument("--reconverge", type=int, default=0,
                    help="K > 0: X̄ first replaced by K LM iterations of its own re-planning problem from its start")
    ap.add_argument("--final-learning-rate", type=float, default=None,
                    help="the fits' Adam step decayed (cosine) to this (imitation.final_learning_rate)")
    ap.add_argument("--fit-draws", type=int, nargs="+", default=None,
                    help="one fit per K: the clone's data + the first K kicked draws (default: all --draws)")
    ap.add_argument("--fit-key", type=int, default=0, help="the fits' initial key (PRNGKey(7 + this))")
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
    if args.final_learning_rate is not None:
        icfg = dataclasses.replace(icfg, final_learning_rate=args.final_learning_rate)
    tag = f"_rc{args.reconverge}" if args.reconverge else ""
    if args.iterations is not None and args.iterations != icfg.iterations:
        icfg = dataclasses.replace(icfg, iterations=args.iterations)
        tag += f"_it{args.iterations}"
    if args.reconverge:
        state = reconverged(setup, state, args.reconverge)
    seg = imitation.Segments(setup, state, ecfg, dataclasses.replace(icfg, kicked=args.draws, kick=args.sigma))
    cache = pathlib.Path(args.checkpoint).parent / f"imitation_expert{tag}.npz"
    if cache.exists():
        expert = imitation.load_rollouts(cache)
    else:
        t0 = time.perf_counter()
        expert = seg.rollouts()
        if tag:
            np.savez(cache, **expert._asdict())
        print(f"re-planning acts from the unperturbed starts: {int(expert.kept.sum())} samples kept, "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
    base = imitation.samples(expert)
    fit_setup, size = run_analysis.sized(setup, args.size)
    dtype = state.policy.norm.a_mean.dtype
    result = {"checkpoint": args.checkpoint, "sigma": args.sigma, "draws": args.draws, "size": size,
              "final_learning_rate": icfg.final_learning_rate, "fit_key": args.fit_key, "fits": []}

    def fit_and_spread(name, data):
        t0 = time.perf_counter()
        k_init, k_fit = jax.random.split(jax.random.PRNGKey(7 + args.fit_key))
        pol = imitation.new_policy(fit_setup.config.policy, data, k_init, dtype)
        pol, err = imitation.fit(fit_setup, icfg, pol, data, k_fit)
        print(f"{name}, {size}: {data.inputs.shape[0]} samples, {icfg.epochs} epochs, train error {err:.4f}, "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
        rows = fall_spread.spread(fit_setup, ecfg, state, seg.params, args.eval_sigmas, args.eval_seeds, policy=pol,
                                  label=f"  {name}: ")
        result["fits"].append({"data": name, "samples": int(data.inputs.shape[0]), "train_error": err, "rows": rows})

    fit_and_spread("unperturbed expert (the phase's clone)", base)
    fit_tag = tag + ("" if args.final_learning_rate is None else f"_lr{args.final_learning_rate:g}")
    fit_tag += f"_key{args.fit_key}" if args.fit_key else ""
    out_name = f"tube_cloning{fit_tag}.json" if args.size is None else f"tube_cloning{fit_tag}_{size}.json"
    if args.draws == 0:
        return run_analysis.write(args, out_name, result)
    N = state.x.q.shape[0]
    tube_cache = pathlib.Path(args.checkpoint).parent / f"tube_expert_{args.sigma}x{args.draws}{tag}.npz"
    what = f"{args.draws} kicked starts at {args.sigma} m/s"
    if tube_cache.exists():
        tube = regression.Samples(**dict(np.load(tube_cache)))
    else:
        t0 = time.perf_counter()
        tube = imitation.samples(seg.kicked_rollouts(jax.random.PRNGKey(123)))  # rows: draw, segment, step
        np.savez(tube_cache, **tube._asdict())
        print(f"re-planning, {what}: {tube.inputs.shape[0]} samples kept, {time.perf_counter() - t0:.0f} s",
              flush=True)
    per_draw = N * (state.x.q.shape[1] - 1)  # a draw's rows when every kicked label is kept (checked below)
    for k in args.fit_draws or [args.draws]:
        if not 1 <= k <= args.draws or (k < args.draws and per_draw * args.draws != tube.inputs.shape[0]):
            raise SystemExit(f"--fit-draws {k}: needs 1 ≤ K ≤ --draws ({args.draws}) and, below it, every kicked "
                             "label kept (the draws' rows are then equal blocks)")
        rows = slice(0, k * per_draw)
        fit_and_spread(f"+ the first {k} of {what}" if k < args.draws else f"+ {what}",
                       regression.Samples(np.concatenate([base.inputs, tube.inputs[rows]]),
                                          np.concatenate([base.targets, tube.targets[rows]])))
    run_analysis.write(args, out_name, result)


if __name__ == "__main__":
    main()
