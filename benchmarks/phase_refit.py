"""The imitation phase's first fit, refitted from a walker run's cached data under variants,
and what each does to the policy under kicks (issue 27 item 5; docs/experiments.md §44).

The biped's phase policy holds the kicked starts it was fitted on and falls from new kick
directions of the same size. This refits the phase's first fit (a new network of the run's
size, `imitation.epochs` sweeps, Adam decayed as the run's) on a run's re-planning data
(`imitation_expert.npz`, `imitation_kicked.npz` next to the checkpoint), each variant from
the same initial key, with fresh noise per minibatch:

- `plain`: the samples (s, a*) as they are (the run's σ_ε off, σ_γ on);
- `noise:k`: inputs s + ε, targets a* (ε ~ N(0, (k σ_s)²) per input component, σ_s the
  normaliser's std);
- `gains:k`: inputs s + ε, targets a* + a_s ε, a_s the closed-form re-planning gains
  (`replanning.replanning_gains`) about X̄ at the sample's segment and step: the paper's
  targets with re-planning's gains in place of the spring's;
- `decay:w`: AdamW's decoupled weight decay w on the network's weights;
- `frozen:σ`: the phase's own noise (`imitation.fit`): ε ~ N(0, σ²) in raw units, drawn once
  for the whole fit (`frozen:0.01` is the run's σ_ε).

With `--holdout-draw d` the kicked draw d is left out of every fit and its labels' error
reported beside the train error (the fit's generalisation across kick directions, in the
supervised sense). `--more-kicked` adds draws of re-planning acting from other kicked
starts (`imitation.Rollouts` [K, N, …] in an .npz) after the phase's, `--fit-draws k` fits
only the first k of them (the held-out one skipped): the curve of the kicked data. Each
policy then acts alone (T = 1) from the exact starts, from the phase's own kicked starts
(the directions of its data, the held-out draw's among them) and from new directions at
0.05 and 0.1 m/s.

    python benchmarks/phase_refit.py runs/biped_ib/checkpoint.msgpack --variants plain noise:0.05 gains:0.05
    python benchmarks/phase_refit.py runs/biped_ib/checkpoint.msgpack --holdout-draw 3 --variants plain decay:0.01
    python benchmarks/phase_refit.py runs/biped_ib/checkpoint.msgpack --more-kicked runs/biped_ib/kicked_extra8.npz \
        --holdout-draw 3 --fit-draws 7 --variants plain --out runs/biped_ib/phase_refit_draws7.json
"""

from __future__ import annotations

import dataclasses
import pathlib
import time

import run_analysis


def parse_variant(spec: str) -> tuple[str, float]:
    kind, _, value = spec.partition(":")
    if kind == "plain" and not value:
        return kind, 0.0
    if kind in ("noise", "gains", "decay", "frozen") and value:
        return kind, float(value)
    raise SystemExit(f"--variants: plain, noise:k, gains:k, decay:w or frozen:σ, got {spec!r}")


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--variants", nargs="+", default=["plain", "noise:0.05", "gains:0.05"])
    ap.add_argument("--epochs", type=int, default=None, help="default: the run's imitation.epochs")
    ap.add_argument("--draws", type=int, default=4, help="new kicked executions per segment and kick")
    ap.add_argument("--holdout-draw", type=int, default=None, help="a kicked draw left out of the fits")
    ap.add_argument("--more-kicked", nargs="*", default=[],
                    help="more kicked draws of re-planning acting (.npz of imitation.Rollouts [K, N, ...])")
    ap.add_argument("--fit-draws", type=int, default=None,
                    help="fit only the first this many kicked draws (the held-out one skipped)")
    ap.add_argument("--skip-draws", type=int, nargs="*", default=[], help="kicked draws left out of the fits")
    ap.add_argument("--seed", type=int, default=0, help="the run's seed (the phase's kick directions)")
    run_analysis.add_size_argument(ap)
    args = ap.parse_args()
    variants = [(spec, *parse_variant(spec)) for spec in args.variants]
    cfg, setup, ecfg, state, _ = run_analysis.load(args)
    setup, size = run_analysis.sized(setup, args.size)

    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax

    from cio_jax.config.build import imitation_config
    from cio_jax.evaluation import evaluate
    from cio_jax.execution import imitation
    from cio_jax.joint import outer, regression, replanning
    from cio_jax.joint import policy as policy_lib

    ch, x, pconfig = setup.ch, state.x, setup.config.policy
    icfg = imitation_config(cfg)
    epochs = icfg.epochs if args.epochs is None else args.epochs
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)
    folder = pathlib.Path(args.checkpoint).parent
    expert = imitation.load_rollouts(folder / "imitation_expert.npz")
    files = [imitation.load_rollouts(folder / "imitation_kicked.npz")] + [imitation.load_rollouts(f) for f in args.more_kicked]
    kicked = imitation.Rollouts(*(np.concatenate(arrays) for arrays in zip(*files)))
    n, T = x.q.shape[0], setup.config.horizon

    flat_gains = None
    if any(kind == "gains" for _, kind, _ in variants):
        t0 = time.perf_counter()
        _, free = replanning.make_problem(ch, T, setup.config.n_memory)
        gains = jax.jit(jax.vmap(
            lambda xi, p: replanning.replanning_gains(free, ch, xi, replanning.pin_params(p, xi, 0)),
            in_axes=(0, outer.PARAM_AXES)))(x, params)  # [N, T, da, ds]
        flat_gains = gains.reshape(n * T, *gains.shape[2:])
        print(f"re-planning gains about X̄ in {time.perf_counter() - t0:.0f} s, "
              f"RMS {float(jnp.sqrt(jnp.mean(gains**2))):.3g}", flush=True)
        # the oracle: the kicked re-plans' labels against the unkicked ones at the same
        # (segment, step), and what the gains predict for their difference of states
        both = kicked.kept & expert.kept[None]
        d_s, d_a = kicked.states - expert.states[None], kicked.labels - expert.labels[None]
        pred = np.einsum("ntij,kntj->knti", np.asarray(gains), d_s)
        norm_a, norm_p = np.linalg.norm(d_a, axis=-1), np.linalg.norm(pred, axis=-1)
        rel = np.linalg.norm(d_a - pred, axis=-1) / np.maximum(norm_a, 1e-12)
        cos = np.sum(d_a * pred, axis=-1) / np.maximum(norm_a * norm_p, 1e-12)
        scale = float(np.sum((d_a * pred)[both]) / np.sum((pred * pred)[both]))
        print("gains against the kicked re-plans (median over draws and segments): step, |Δs|, |Δa*|, |a_s Δs|, "
              "relative error of a_s Δs, cosine", flush=True)
        for t in (1, 2, 5, 10, 20, T - 1):
            sel = both[:, :, t]
            print(f"  {t:2d}  {np.median(np.linalg.norm(d_s, axis=-1)[:, :, t][sel]):.3f}  "
                  f"{np.median(norm_a[:, :, t][sel]):.3f}  {np.median(norm_p[:, :, t][sel]):.3f}  "
                  f"{np.median(rel[:, :, t][sel]):.3f}  {np.median(cos[:, :, t][sel]):.3f}", flush=True)
        print(f"  least-squares scale of a_s Δs onto Δa*: {scale:.3f}", flush=True)

    # the kept samples, the (segment, step) of each (its gain), the held-out draw apart
    seg_step = np.arange(n * T).reshape(n, T)
    fitted = kicked.kept.copy()
    if args.holdout_draw is not None:
        fitted[args.holdout_draw] = False
    if args.fit_draws is not None:
        others = [d for d in range(fitted.shape[0]) if d != args.holdout_draw]
        fitted[others[args.fit_draws:]] = False
    fitted[list(args.skip_draws)] = False
    held = np.zeros_like(fitted)
    if args.holdout_draw is not None:
        held[args.holdout_draw] = kicked.kept[args.holdout_draw]
    inputs = np.concatenate([expert.states[expert.kept], kicked.states[fitted]])
    targets = np.concatenate([expert.labels[expert.kept], kicked.labels[fitted]])
    index = np.concatenate([seg_step[expert.kept], np.broadcast_to(seg_step, kicked.kept.shape)[fitted]])
    m = inputs.shape[0]
    print(f"{m} samples fitted ({int(expert.kept.sum())} re-planning, {int(fitted.sum())} kicked), "
          f"{int(held.sum())} held out", flush=True)
    data = regression.Samples(jnp.asarray(inputs), jnp.asarray(targets))
    held_data = regression.Samples(jnp.asarray(kicked.states[held]), jnp.asarray(kicked.labels[held]))

    dtype = state.policy.norm.a_mean.dtype
    goals = np.asarray(params.cost.task.goal)
    phase_draws = files[0].kept.shape[0]
    own = imitation.random_kicks(imitation.kicks_key(jax.random.fold_in(jax.random.PRNGKey(args.seed), 3)),
                                 imitation.kick_sizes(dataclasses.replace(icfg, kicked=phase_draws)), phase_draws, n,
                                 x.q.dtype)  # the phase's draws
    cases = {"exact starts": jnp.zeros((1, n, 2), x.q.dtype), f"own kicks {icfg.kick:g}": own}
    for i, sigma in enumerate((0.05, 0.1)):
        cases[f"new kicks {sigma:g}"] = imitation.random_kicks(jax.random.fold_in(jax.random.PRNGKey(7), i), sigma,
                                                               args.draws, n, x.q.dtype)
    kicked_policy = jax.jit(jax.vmap(jax.vmap(
        lambda xi, p, kick, pol: imitation.policy_alone(setup, ecfg, xi, imitation.kicked_start(ch, p, kick),
                                                        pconfig, pol),
        in_axes=(0, outer.PARAM_AXES, 0, None)), in_axes=(None, None, 0, None)))

    def drive(pol) -> dict:
        out = {}
        for name, kicks in cases.items():
            root = np.asarray(evaluate.root_positions(ch, kicked_policy(x, params, kicks, pol)))
            fell = evaluate.fell(ch, root)
            dist = np.linalg.norm(root[:, :, -1, :2] - goals[None, :, :2], axis=-1)
            out[name] = {"falls": int(fell.sum()), "executions": int(fell.size), "reached": int((dist <= 0.2).sum())}
        return out

    batch = min(setup.config.regression.batch_size, m)
    n_batches = m // batch
    steps = epochs * n_batches
    lr = (icfg.learning_rate if icfg.final_learning_rate is None else
          optax.cosine_decay_schedule(icfg.learning_rate, steps, alpha=icfg.final_learning_rate / icfg.learning_rate))

    def fit(kind: str, value: float, key) -> policy_lib.Policy:
        pol = imitation.new_policy(pconfig, data, jax.random.fold_in(key, 0), dtype)
        opt = optax.adamw(lr, weight_decay=value) if kind == "decay" else optax.adam(lr)
        k_noise = value if kind in ("noise", "gains") else 0.0
        s_std = pol.norm.s_std.astype(inputs.dtype)
        idx_all = jnp.asarray(index)
        frozen = (value * jax.random.normal(jax.random.fold_in(key, 2), data.inputs.shape, data.inputs.dtype)
                  if kind == "frozen" else jnp.zeros_like(data.inputs))

        def loss(net, s, a, gamma):
            pred = jax.vmap(lambda si, g: policy_lib.apply(pconfig, policy_lib.Policy(net, pol.norm), si, g))(s, gamma)
            return 0.5 * jnp.mean(jnp.sum((a - pred) ** 2, axis=-1))

        @jax.jit
        def train(net, key):
            k_perm, k_step = jax.random.split(key)
            perm = jax.vmap(lambda k: jax.random.permutation(k, m)[: n_batches * batch])(
                jax.random.split(k_perm, epochs)).reshape(steps, batch)

            def step(carry, inp):
                net, st = carry
                idx, k = inp
                k_eps, k_gamma = jax.random.split(k)
                s, a = data.inputs[idx] + frozen[idx], data.targets[idx]
                eps = k_noise * s_std * jax.random.normal(k_eps, s.shape, s.dtype)
                if kind == "gains":
                    a = a + jnp.einsum("bij,bj->bi", flat_gains[idx_all[idx]], eps)
                gamma = policy_lib.sample_hidden_noise(pconfig, k_gamma, (batch,), dtype)
                grads = jax.grad(loss)(net, s + eps, a, gamma)
                updates, st = opt.update(grads, st, net)
                return (optax.apply_updates(net, updates), st), None

            (net, _), _ = jax.lax.scan(step, (net, opt.init(net)), (perm, jax.random.split(k_step, steps)))
            return net

        return policy_lib.Policy(jax.block_until_ready(train(pol.net, jax.random.fold_in(key, 1))), pol.norm)

    result = {"checkpoint": args.checkpoint, "size": size, "epochs": epochs, "samples": m, "held_out": int(held.sum()),
              "kicked_draws_fitted": int(fitted.any(axis=(1, 2)).sum()), "rows": []}
    for spec, kind, value in variants:
        t0 = time.perf_counter()
        pol = fit(kind, value, jax.random.PRNGKey(0))
        t_fit = time.perf_counter() - t0
        err = float(regression.error(pconfig, pol, data))
        held_err = float(regression.error(pconfig, pol, held_data)) if held.any() else float("nan")
        rows = drive(pol)
        result["rows"].append({"variant": spec, "train_error": err, "held_out_error": held_err, "fit_s": t_fit, **rows})
        print(f"{spec}: train error {err:.4f}, held-out draw {held_err:.4f} (fit {t_fit:.0f} s); " + "; ".join(
            f"{c}: falls {r['falls']}/{r['executions']}, within 0.2 m {r['reached']}" for c, r in rows.items()),
            flush=True)
    run_analysis.write(args, "phase_refit.json", result)


if __name__ == "__main__":
    main()
