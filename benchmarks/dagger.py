"""Can the policy reproduce its training tasks once it learns re-planned actions on its
own states? (issue 27, items 3 and 5: the DAgger-like data the feedback ladder pointed at)

On a trained run's final trajectories X̄ (its training segments' starts and goals), away
from the coupled training loop:

- round 0, behaviour cloning: the network fitted (`--epochs` sweeps) to the trajectories'
  own samples (s̄, ā), with the sensor noise on the inputs (no gains);
- round k ≥ 1, DAgger: the policy of round k−1 drives every segment in the T = 1
  execution, and at each state it reaches the segment is re-planned (the optimiser pinned
  there, `--iterations` LM iterations warm-started from the previous plan,
  `mpc.mpc_rollout(policy=...)`); its first action is that state's label. The
  network is refitted on X̄'s samples plus every round's (s, a*) so far.

Each round's policy is scored on the rollouts that label its data (they are the policy's
own closed-loop executions): median drift from X̄ after 5 / 10 / 20 / 40 steps, median
final distance to the goal, the share ending within 0.2 m, falls (walkers). The
checkpoint's own policy and re-planning itself (MPC) are the rows before and after.
The last round's rollouts label nothing (no re-plans: they only score its policy).

`--coupling α1 α2 …` couples each labelling re-plan to the acting policy, √α (a − π(s))
at every step (`replanning.coupled_problem`: the paper's coupling term, guided policy
search's trust region), so the label is the best correction near the policy's own action;
one compiled rollout serves every α (traced).

`--iterations K1 K2 …` sweeps the labels' LM iterations (how far each re-plan from a
state off the trajectory converges): the rounds are run once per K from the same
behaviour-cloned policy, with one compiled rollout (the iteration count is traced).

    python benchmarks/dagger.py runs/lad_swimmer/checkpoint.msgpack --rounds 4
    python benchmarks/dagger.py runs/lad_swimmer/checkpoint.msgpack --rounds 1 --iterations 20 60 150 \
           --expert-iterations 20 --expert-cache runs/lad_swimmer/mpc20_expert.npz
"""

from __future__ import annotations

import functools
import pathlib
import time

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--rounds", type=int, default=4, help="DAgger rounds after behaviour cloning")
    ap.add_argument("--iterations", type=int, nargs="+", default=[3],
                    help="LM iterations of each re-plan that labels a policy's state (several: a sweep)")
    ap.add_argument("--coupling", type=float, nargs="+", default=None,
                    help="α of the labelling re-plans' coupling √α (a − π(s)) to the acting policy "
                         "(several: a sweep; default: uncoupled re-plans)")
    ap.add_argument("--expert-iterations", type=int, default=None,
                    help="LM iterations of each re-plan when re-planning acts (default: the first of --iterations)")
    ap.add_argument("--epochs", type=int, default=200, help="regression sweeps over the data per round")
    ap.add_argument("--learning-rate", type=float, default=None, help="(default: the run's)")
    ap.add_argument("--segments", type=int, default=None, help="only the first K training segments")
    ap.add_argument("--noise", type=float, default=None, help="sensor noise σ_ε on the inputs (default: the run's)")
    ap.add_argument("--max-cost-ratio", type=float, default=10.0,
                    help="labels whose re-plan costs more than this × X̄'s own are dropped")
    ap.add_argument("--fall-ratio", type=float, default=0.7)
    ap.add_argument("--source", choices=("replanning", "trajectories"), default="replanning",
                    help="round 0's data: re-planning's own executions, or X̄'s samples")
    ap.add_argument("--checkpoint-row", action="store_true", help="also score the checkpoint's own policy")
    ap.add_argument("--fresh", type=int, nargs=2, default=None, metavar=("HIDDEN", "LAYERS"),
                    help="a new network of this size, its normaliser from round 0's data (default: the checkpoint's)")
    ap.add_argument("--expert-cache", default=None,
                    help="an .npz of re-planning's executions: written on the first run, read on the next")
    ap.add_argument("--save-checkpoint", default=None,
                    help="write the last round's policy into a copy of the run's checkpoint (for cio-eval)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    expert_iterations = args.expert_iterations or args.iterations[0]
    if args.save_checkpoint and args.segments:
        ap.error("--save-checkpoint keeps every training segment: leave out --segments")

    run_cfg, setup, ecfg, state, meta = run_analysis.load(args)  # JAX configured before it is imported
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    from cio_jax import solver
    from cio_jax.evaluation import evaluate
    from cio_jax.execution import imitation, mpc
    from cio_jax.joint import coupling, outer, regression, replanning

    ch, cfg = setup.ch, setup.config
    T, n_mem = cfg.horizon, cfg.n_memory
    walker = ch.spec.goal_space == "horizontal"
    axes = 2 if walker else 3
    pinned, _ = replanning.make_problem(ch, T, n_mem)
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), cfg.alpha)
    axes_p = outer.PARAM_AXES
    state, params = run_analysis.first_segments(state, params, args.segments)
    x = state.x
    N = x.q.shape[0]
    tasks = params.cost.task
    s_bar, a_bar = jax.vmap(lambda xi, p: coupling.state_action(ch, xi, p), in_axes=(0, axes_p))(x, params)
    noise = cfg.sensor_noise if args.noise is None else args.noise
    rconfig = dataclasses.replace(cfg.regression, epochs=args.epochs)
    if args.learning_rate:
        rconfig = dataclasses.replace(rconfig, learning_rate=args.learning_rate)
    a_groups = {"velocity": np.arange(ch.nv), "memory": ch.nv + np.arange(n_mem),
                "forces": np.arange(ch.nv + n_mem, a_bar.shape[-1])}
    a_groups = {k: v for k, v in a_groups.items() if v.size}
    own_cost = jax.jit(jax.vmap(lambda xi, p: solver.cost(pinned, xi, replanning.pin_params(p, xi, 0)),
                                in_axes=(0, axes_p)))(x, params)
    result = {"checkpoint": args.checkpoint, "n_segments": N, "horizon": T, "iterations": args.iterations,
              "coupling": args.coupling,
              "expert_iterations": expert_iterations,
              "epochs": args.epochs, "learning_rate": rconfig.learning_rate, "noise": noise, "rows": []}

    def summarise(q):
        roots = evaluate.root_positions(ch, np.asarray(q))
        ref = evaluate.root_positions(ch, np.asarray(x.q))
        drift = np.linalg.norm(roots[..., :axes] - ref[..., :axes], axis=2)
        final = np.linalg.norm(roots[:, -1, :axes] - np.asarray(tasks.goal)[:, :axes], axis=1)
        row = {"drift_median": {str(k): float(np.median(drift[:, k])) for k in (5, 10, 20, 40) if k <= T},
               "final_distance_median": float(np.median(final)), "within_0.2m": float(np.mean(final <= 0.2))}
        if walker:
            row["fall_rate"] = float(np.mean(roots[..., 2].min(axis=1) / ch.standing_height < args.fall_ratio))
        return row

    def report(name, row):
        falls = f"falls {row['fall_rate']:.2f}, " if walker else ""
        drift = " / ".join(f"{v:.3f}" for v in row["drift_median"].values())
        extra = "".join(f", {k} {row[k]:.3g}" for k in ("train_error", "samples", "seconds") if k in row)
        print(f"  {name:>28}: {falls}drift {drift}, final {row['final_distance_median']:.3f}, "
              f"within {row['within_0.2m']:.2f}{extra}", flush=True)
        result["rows"].append({"name": name, **row})

    @functools.partial(jax.jit, static_argnums=(0, 4))
    def _policy_rollouts(pconfig, pol, iterations, alpha, coupled):
        def one(xi, p):
            return mpc.mpc_rollout(pinned, ch, ecfg, setup.weights, xi, p, iterations, policy=(pconfig, pol),
                                   alpha=alpha if coupled else None)
        return jax.vmap(one, in_axes=(0, axes_p))(x, params)

    def policy_rollouts(pconfig, pol, iterations=0, alpha=None):  # 0: the policy scored, its states not labelled
        coupled = alpha is not None and iterations > 0
        return _policy_rollouts(pconfig, pol, jnp.asarray(iterations, jnp.int32),
                                jnp.asarray(0.0 if alpha is None else alpha, x.q.dtype), coupled)

    fit_config = imitation.ImitationConfig(epochs=args.epochs, learning_rate=rconfig.learning_rate)

    def fit(pconfig, pol, inputs, targets, key):
        return imitation.fit(dataclasses.replace(setup, config=dataclasses.replace(cfg, policy=pconfig)), fit_config,
                             pol, regression.Samples(inputs, targets), key, noise=noise)

    def labelled(roll):
        ratio = np.asarray(roll.cost) / np.asarray(own_cost)[:, None]
        ok = np.array(jnp.isfinite(roll.cost) & (roll.cost <= args.max_cost_ratio * own_cost[:, None] + 1.0))
        ok &= np.all(np.isfinite(np.asarray(roll.labels)), axis=-1)
        off = np.asarray(roll.labels) - np.asarray(a_bar)  # label − ā at the same (segment, t)
        print(f"    re-plan cost / X̄'s: median {np.nanmedian(ratio):.3g}, 90 % {np.nanpercentile(ratio, 90):.3g}; "
              f"kept {int(ok.sum())} of {ok.size}; ‖a* − ā‖ median: " + ", ".join(
                  f"{g} {np.median(np.linalg.norm(off[..., idx], axis=-1)[ok]) if ok.any() else np.nan:.3g}"
                  f" (‖ā‖ {np.median(np.linalg.norm(np.asarray(a_bar)[..., idx], axis=-1)):.3g})"
                  for g, idx in a_groups.items()))
        stats = {"replan_cost_ratio_median": float(np.nanmedian(ratio)),
                 "replan_cost_ratio_p90": float(np.nanpercentile(ratio, 90)), "labels_kept": int(ok.sum())}
        return np.asarray(roll.states)[ok], np.asarray(roll.labels)[ok], stats

    print(f"{N} training segments of {T} steps; re-planning acts with {expert_iterations} LM iterations a step, "
          f"labels from {args.iterations} per re-plan; "
          f"{args.epochs} epochs per fit; round 0's data: "
          + ("X̄'s samples" if args.source == "trajectories" else "re-planning's own executions (MPC)"), flush=True)
    t0 = time.perf_counter()
    cache = pathlib.Path(args.expert_cache) if args.expert_cache else None
    if cache and cache.is_file():  # the same checkpoint, segments and iterations: the caller's promise
        expert = mpc.MPCRollout(**{k: jnp.asarray(v) for k, v in np.load(cache).items()})
        print(f"  re-planning's executions from {cache}", flush=True)
    else:
        expert = jax.jit(jax.vmap(lambda xi, p: mpc.mpc_rollout(pinned, ch, ecfg, setup.weights, xi, p,
                                                                expert_iterations), in_axes=(0, axes_p)))(x, params)
        if cache:
            np.savez(cache, **{k: np.asarray(v) for k, v in expert._asdict().items()})
    report("re-planning acts (MPC)", {**summarise(expert.q), "seconds": time.perf_counter() - t0})
    if args.source == "trajectories":
        inputs = np.asarray(s_bar.reshape(-1, s_bar.shape[-1]))
        targets = np.asarray(a_bar.reshape(-1, a_bar.shape[-1]))
    else:
        inputs, targets, _ = labelled(expert)

    key = jax.random.PRNGKey(args.seed)
    pconfig, pol = cfg.policy, state.policy
    if args.checkpoint_row:
        t0 = time.perf_counter()
        report("checkpoint's policy", {**summarise(policy_rollouts(pconfig, pol).q),
                                       "seconds": time.perf_counter() - t0})
    if args.fresh:
        pconfig = dataclasses.replace(cfg.policy, hidden=args.fresh[0], layers=args.fresh[1])
        key, sub = jax.random.split(key)
        pol = imitation.new_policy(pconfig, regression.Samples(inputs, targets), sub, pol.norm.a_mean.dtype)
    key, sub = jax.random.split(key)
    t0 = time.perf_counter()
    bc_pol, bc_err = fit(pconfig, pol, jnp.asarray(inputs), jnp.asarray(targets), sub)
    bc_fit = time.perf_counter() - t0
    bc_data = (inputs, targets)
    sweep = [(k, a) for k in args.iterations for a in (args.coupling or [None])] if args.rounds else [(0, None)]
    for iterations, alpha in sweep:
        pol, (inputs, targets), t_fit = bc_pol, bc_data, bc_fit
        for k in range(args.rounds + 1):
            t0 = time.perf_counter()
            if k:
                key, sub = jax.random.split(key)
                pol, err = fit(pconfig, pol, jnp.asarray(inputs), jnp.asarray(targets), sub)
                t_fit = time.perf_counter() - t0
            label_iterations = iterations if k < args.rounds else 0  # the last round only scores
            roll = policy_rollouts(pconfig, pol, label_iterations, alpha)
            name = "behaviour cloning" if k == 0 else f"DAgger round {k}, labels {iterations} it" + (
                "" if alpha is None else f", α {alpha:g}")
            row = {**summarise(roll.q), "train_error": bc_err if k == 0 else err, "samples": int(inputs.shape[0]),
                   "fit_seconds": t_fit, "label_iterations": label_iterations, "coupling": alpha}
            if label_iterations:
                new_inputs, new_targets, stats = labelled(roll)
                inputs = np.concatenate([inputs, new_inputs])
                targets = np.concatenate([targets, new_targets])
                row.update(stats)
            report(name, {**row, "seconds": time.perf_counter() - t0})
    run_analysis.write(args, "dagger.json", result)
    if args.save_checkpoint:  # the run's state and config with this policy: cio-eval scores it on new goals
        from omegaconf import OmegaConf

        from cio_jax.joint import checkpoint

        config = OmegaConf.to_container(run_cfg, resolve=True)
        config["policy"].update(hidden=pconfig.hidden, layers=pconfig.layers)
        config["regression"]["learning_rate"] = rconfig.learning_rate
        opt_state = regression.optimizer(rconfig).init(pol.net)
        checkpoint.save(args.save_checkpoint, state._replace(policy=pol, opt_state=opt_state),
                        {**meta, "config": config, "dagger": {k: v for k, v in result.items() if k != "rows"}})
        print(f"wrote {args.save_checkpoint}")


if __name__ == "__main__":
    main()
