"""How often a walker's policy falls on its own training segments when their starts are
perturbed a little: the fall rate over many executions instead of one per segment
(issue 27 item 5).

A run's bar counts falls over its 16 training segments, one deterministic execution each,
so one segment more or less is 6 % of it. Here each segment's T = 1 execution by the
policy alone (`imitation.policy_alone`, as `Segments.policy_executions`) starts from its own start with
the root's horizontal velocity changed by σ m/s in a random direction, `--seeds` draws per
σ (σ = 0: the unperturbed executions, the run's own count). Per σ: falls (root below
`--fall-ratio` × standing height at any step) and segments within 0.2 m of the goal, with
Wilson 95 % intervals over the N × seeds executions, and the falls per segment.

`--actor replanning`: re-planning acts instead of the policy (`mpc.mpc_rollout`, the rest
of the segment re-optimised at every control step with `--iterations` LM iterations, as
the imitation phase's expert): the upper bound of feedback, i.e. whether the labels
exist that would hold these starts (minutes per 16 rollouts).

    python benchmarks/fall_spread.py runs/biped_def/checkpoint.msgpack
    python benchmarks/fall_spread.py runs/biped_def/checkpoint.msgpack --actor replanning --seeds 1 --sigmas 0.05 0.1 0.3
"""

from __future__ import annotations

import math

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def kicked_runner(setup, ecfg, state, actor: str = "policy", iterations: int = 10, policy=None, alone=None):
    """jit(vmap over draws of vmap over segments) of (x, params, kicks [draws, N, 2]) → the
    rollouts: the policy alone (`policy`, default the run's) in the T = 1 execution, or
    re-planning acting (`mpc.MPCRollout`), from starts whose root horizontal velocity is
    changed by the kicks. `alone(setup, ecfg, xi, p, pconfig, pol) → poses [S, nq]`: how the
    policy drives a segment (default `imitation.policy_alone`)."""
    import jax

    from cio_jax.execution import imitation, mpc
    from cio_jax.joint import outer, replanning

    ch = setup.ch
    if ch.spec.goal_space != "horizontal":
        raise SystemExit(f"{ch.name}: only walkers fall (goal_space 'horizontal'), this one is {ch.spec.goal_space!r}")
    if len(ch.root_dofs) < 6:
        raise SystemExit(f"{ch.name}: needs a free root joint (6 root dofs) to perturb its velocity")
    pol = state.policy if policy is None else policy
    alone = imitation.policy_alone if alone is None else alone
    pinned, _ = replanning.make_problem(ch, setup.config.horizon, setup.config.n_memory)

    def one(xi, p, kick):
        p = imitation.kicked_start(ch, p, kick)
        if actor == "replanning":
            return mpc.mpc_rollout(pinned, ch, ecfg, setup.weights, xi, p, iterations)
        return alone(setup, ecfg, xi, p, setup.config.policy, pol)

    return jax.jit(jax.vmap(jax.vmap(one, in_axes=(0, outer.PARAM_AXES, 0)), in_axes=(None, None, 0)))


def spread(setup, ecfg, state, params, sigmas, seeds: int, fall_ratio: float = 0.7, success_radius: float = 0.2,
           actor: str = "policy", iterations: int = 10, policy=None, label: str = "", alone=None) -> list[dict]:
    """One row per σ: falls and goals reached over the N × seeds kicked executions."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from cio_jax.evaluation import evaluate
    from cio_jax.execution import imitation

    ch, x = setup.ch, state.x
    run = kicked_runner(setup, ecfg, state, actor, iterations, policy, alone)
    n = x.q.shape[0]
    goals = np.asarray(params.cost.task.goal)
    rows = []
    for i, sigma in enumerate(sigmas):
        draws = 1 if sigma == 0 else seeds
        out = run(x, params, imitation.random_kicks(jax.random.fold_in(jax.random.PRNGKey(0), i), sigma, draws, n, x.q.dtype))
        q = np.asarray(out if actor == "policy" else out.q)
        root = np.asarray(evaluate.root_positions(ch, jnp.asarray(q)))  # [draws, N, S, 3]
        fell = evaluate.fell(ch, root, fall_ratio)  # [draws, N]
        dist = np.linalg.norm(root[:, :, -1, :2] - goals[None, :, :2], axis=-1)
        reached = dist <= success_radius  # as cio-eval's success: a fall may still end there
        total = draws * n
        row = {"sigma": sigma, "executions": total, "falls": int(fell.sum()), "reached": int(reached.sum()),
               "fall_rate": float(fell.mean()), "fall_rate_95": wilson(int(fell.sum()), total),
               "reached_rate": float(reached.mean()), "reached_rate_95": wilson(int(reached.sum()), total),
               "median_final_distance": float(np.median(dist)),
               "falls_per_segment": fell.sum(axis=0).tolist()}
        rows.append(row)
        lo, hi = row["fall_rate_95"]
        print(f"{label}σ = {sigma:.2f} m/s: falls {row['falls']:3d} / {total} = {row['fall_rate']:.3f} "
              f"[{lo:.3f}, {hi:.3f}], within {success_radius} m {row['reached']:3d} / {total}, "
              f"median distance {row['median_final_distance']:.3f} m, falls per segment {row['falls_per_segment']}",
              flush=True)
    return rows


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3],
                    help="root horizontal velocity perturbations, m/s")
    ap.add_argument("--seeds", type=int, default=8, help="perturbed executions per segment and σ")
    ap.add_argument("--fall-ratio", type=float, default=0.7)
    ap.add_argument("--success-radius", type=float, default=0.2)
    ap.add_argument("--actor", choices=("policy", "replanning"), default="policy")
    ap.add_argument("--iterations", type=int, default=10, help="LM iterations per re-plan (--actor replanning)")
    args = ap.parse_args()
    _, setup, ecfg, state, _ = run_analysis.load(args)
    import jax

    from cio_jax.joint import outer

    params = outer.task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)
    rows = spread(setup, ecfg, state, params, args.sigmas, args.seeds, args.fall_ratio, args.success_radius,
                  args.actor, args.iterations)
    name = "fall_spread.json" if args.actor == "policy" else "fall_spread_replanning.json"
    run_analysis.write(args, name, {"checkpoint": args.checkpoint, "actor": args.actor, "seeds": args.seeds,
                                    "iterations": args.iterations, "fall_ratio": args.fall_ratio, "rows": rows})


if __name__ == "__main__":
    main()
