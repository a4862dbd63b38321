"""Can the optimal feedback gains hold a trajectory that open-loop replay loses?

On a trained run's final trajectories (its training segments' own starts and goals), the
T = 1 execution is fed (a) the policy, (b) the trajectories' own actions ā open loop, and
(c) those actions in closed loop through the feedback gains, ā + a_s (s − s̄) — the gains
the regression uses as targets (METHOD.md), recomputed at every `--lam` (and the stored
ones). A walker that falls under (b) but stands under (c) has gains that balance it: the
policy has a stabilising target to learn. Reported: median root drift from the trajectory
after 5 / 10 / 20 / 40 steps, median final distance to the goal, and (walkers) the share
of segments whose root drops below `--fall-ratio` × standing height. Prints a line per
mode and writes JSON next to the checkpoint.

    python benchmarks/feedback_replay.py runs/train_biped_v3/checkpoint.msgpack --lam 1e2 1e4
"""

from __future__ import annotations

import time

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--lam", type=float, nargs="*", default=[1e2, 1e4])
    ap.add_argument("--fall-ratio", type=float, default=0.7)
    args = ap.parse_args()

    _, setup, ecfg, state, _ = run_analysis.load(args)  # JAX configured before it is imported
    import jax
    import numpy as np

    from cio_jax.evaluation import evaluate
    from cio_jax.joint import outer

    ch = setup.ch
    walker = ch.spec.goal_space == "horizontal"
    steps = [k for k in (5, 10, 20, 40) if k <= setup.config.horizon]

    def summary(final, drift, low):
        return {"final_distance_median": float(np.median(final)),
                "drift_median": {str(k): float(np.median(drift[:, k])) for k in steps},
                "fall_rate": float(np.mean(low < args.fall_ratio)) if walker else None}

    def show(name, row):
        drift = " / ".join(f"{v:.3f}" for v in row["drift_median"].values())
        fall = f", falls {row['fall_rate']:.2f}" if walker else ""
        print(f"{name:>22}: drift after {'/'.join(map(str, steps))} steps {drift} m, final distance "
              f"{row['final_distance_median']:.3f} m{fall}", flush=True)

    t0 = time.perf_counter()
    check = evaluate.training_task_check(setup, ecfg, state)
    result = {"checkpoint": args.checkpoint, "n": int(check.policy_final_distance.shape[0]),
              "trajectory_final_distance_median": float(np.median(check.trajectory_final_distance)),
              "policy": summary(check.policy_final_distance, check.policy_drift, check.min_height_ratio["policy"]),
              "replay": summary(check.replay_final_distance, check.replay_drift, check.min_height_ratio["replay"]),
              "feedback": {"stored": summary(check.feedback_final_distance, check.feedback_drift,
                                             check.min_height_ratio["feedback"])}}
    print(f"{result['n']} training segments; trajectories end {result['trajectory_final_distance_median']:.3f} m "
          f"from their goals (median); first pass {time.perf_counter() - t0:.0f} s")
    show("policy", result["policy"])
    show("open-loop replay", result["replay"])
    show(f"feedback (stored λ={setup.config.lam:g})", result["feedback"]["stored"])
    for lam in args.lam:
        g = jax.jit(outer.gains_at, static_argnums=(0,))(setup, state, lam)
        c = evaluate.training_task_check(setup, ecfg, state._replace(gains=g))
        row = summary(c.feedback_final_distance, c.feedback_drift, c.min_height_ratio["feedback"])
        row["gain_rms"] = float(np.sqrt(np.mean(np.asarray(g) ** 2)))
        name = f"paper λ={lam:g}"
        result["feedback"][name] = row
        show(name, row)
    run_analysis.write(args, "feedback_replay.json", result)


if __name__ == "__main__":
    main()
