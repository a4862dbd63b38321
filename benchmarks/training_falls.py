"""Where and why a walker's policy falls on its own training segments (issue 27 item 5).

On a trained run (after `cio-train`'s imitation phase), the policy drives each training
segment in the T = 1 execution while the phase's coupled re-plans label every state it
reaches (`imitation.Segments.mpc_rollouts(policy)`: the rollout a DAgger round labels, so
its executions are the policy alone's). Per segment:

- the step the root first drops below `--fall-ratio` × the standing height (the fall), its
  lowest height ratio and final distance to the goal;
- the labels the phase keeps (finite, re-plan cost ≤ `imitation.max_cost_ratio` × X̄'s own
  + 1), in all and in the `--window` steps before the fall, and the median ratio of the
  re-plan's cost to X̄'s there. If the falling segments' labels near the fall are the ones
  dropped, DAgger never sees the correction that would have caught it; if they are kept
  and cheap, re-planning still holds those states and the fit misses them.

    python benchmarks/training_falls.py runs/biped_def/checkpoint.msgpack
"""

from __future__ import annotations

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--fall-ratio", type=float, default=0.7)
    ap.add_argument("--window", type=int, default=10, help="steps before the fall whose labels are counted")
    args = ap.parse_args()
    cfg, setup, ecfg, state, _ = run_analysis.load(args)
    import numpy as np

    from cio_jax.config.build import imitation_config
    from cio_jax.evaluation import evaluate
    from cio_jax.execution import imitation

    ch = setup.ch
    seg = imitation.Segments(setup, state, ecfg, imitation_config(cfg))
    raw = seg.mpc_rollouts(setup.config.policy, state.policy)
    roll = seg.labelled(raw)
    cost_ratio = np.asarray(raw.cost) / seg.own_cost[:, None]  # [N, T]
    roots = evaluate.root_positions(ch, roll.q)  # [N, S, 3]
    height = roots[..., 2] / ch.standing_height
    final = evaluate.goal_distance(ch, roots[:, -1], np.asarray(seg.params.cost.task.goal))
    N, T = roll.kept.shape
    print(f"{N} training segments, T = {T}; a fall: the root below {args.fall_ratio} × the standing height")
    print("segment | fall step | lowest height | final distance | labels kept | kept before the fall | "
          "re-plan cost / X̄'s there (median)")
    rows = []
    for i in range(N):
        low = np.flatnonzero(height[i] < args.fall_ratio)
        fall = int(low[0]) if low.size else None
        end = T if fall is None else min(fall, T)  # labels at states 0 … end-1 precede the fall
        w = slice(max(0, end - args.window), end)
        row = {"segment": i, "fall_step": fall, "lowest_height_ratio": float(height[i].min()),
               "final_distance": float(final[i]), "kept": int(roll.kept[i].sum()),
               "kept_before_fall": int(roll.kept[i, w].sum()), "window": int(end - w.start),
               "cost_ratio_before_fall": float(np.median(cost_ratio[i, w])),
               "cost_ratio": cost_ratio[i].tolist()}
        rows.append(row)
        print(f"{i:7d} | {'-' if fall is None else fall:>9} | {row['lowest_height_ratio']:13.2f} | "
              f"{final[i]:12.3f} m | {row['kept']:5d}/{T} | {row['kept_before_fall']:10d}/{row['window']} | "
              f"{row['cost_ratio_before_fall']:.2f}")
    fallen = [r for r in rows if r["fall_step"] is not None]
    standing = [r for r in rows if r["fall_step"] is None]
    print(f"falls {len(fallen)}/{N}; labels kept: falling segments {sum(r['kept'] for r in fallen)}/"
          f"{len(fallen) * T}, the others {sum(r['kept'] for r in standing)}/{len(standing) * T}; "
          f"within 0.2 m {int(np.sum(final <= 0.2))}/{N}")
    run_analysis.write(args, "training_falls.json", {"n_segments": N, "falls": len(fallen), "rows": rows})


if __name__ == "__main__":
    main()
