"""How far from its training goals does a trained policy still reach its goal?

From the reference pose at rest (like a trial; optionally with cio-eval's joint noise),
the policy alone drives the character for one horizon T toward goals at an angle
`--offsets` (degrees) from its own trials' goal directions (each trial goal, as of the
checkpoint's last step if `outer.goal_sweep` turned it, rotated about a random axis
perpendicular to it, same distance), and toward uniformly random goals.
Reported per offset: the median final distance to the goal and the fraction within
`--radius` m (a rollout that became non-finite fails, is counted in `diverged` and left out
of the median), and that fraction around the trials whose own goal the policy reaches (the
width of its basin where it has one). Offset 0 is the trials' own goals; a policy that generalises degrades
slowly with the offset, one that memorised its trials falls to the random-goal level
within a few degrees. For walkers a turned goal keeps its trial's heading offset (goal
heading − travel direction), and the falls are counted as cio-eval counts them. Prints one
line per row and writes JSON.

    python benchmarks/goal_generalisation.py runs/train_swimmer_w500/checkpoint.msgpack
"""

from __future__ import annotations

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def rotated(directions, angle, rng):
    """Each row of `directions` [K, 3] turned by `angle` about a random perpendicular axis
    (horizontal goals stay horizontal: the axis is then z)."""
    import numpy as np

    out = []
    for v in directions:
        if abs(v[2]) < 1e-12:
            axis_dir = np.cross([0.0, 0.0, 1.0], v)
            axis_dir *= rng.choice([-1.0, 1.0])
        else:
            axis_dir = rng.standard_normal(3)
            axis_dir -= axis_dir.dot(v) / v.dot(v) * v
        axis_dir /= np.linalg.norm(axis_dir)
        out.append(np.cos(angle) * v + np.sin(angle) * np.linalg.norm(v) * axis_dir)
    return np.array(out)


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--offsets", type=float, nargs="+", default=[0, 10, 20, 40, 90])
    ap.add_argument("--repeats", type=int, default=4, help="random rotation axes per trial goal and offset")
    ap.add_argument("--random-goals", type=int, default=64)
    ap.add_argument("--joint-noise", type=float, nargs="+", default=[0.0, 0.02])
    ap.add_argument("--radius", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    cfg, setup, ecfg, state, _ = run_analysis.load(args)  # JAX configured before it is imported
    import jax.numpy as jnp
    import numpy as np

    from cio_jax.evaluation import evaluate
    from cio_jax.joint import segments

    ch, ocfg = setup.ch, setup.config
    horizontal = ch.spec.goal_space == "horizontal"
    T = ocfg.horizon
    q0 = np.asarray(ch.reference_qpos)
    start = evaluate.root_positions(ch, q0[None, None])[0, 0]
    # the trials: the root segments (they start from the reference pose); goal = start + offset,
    trial = segments.root_trials(setup.segments)
    trial_dirs = np.asarray(setup.segments.offset)[trial]
    trial_heading_offsets = np.asarray(setup.segments.heading_offset)[trial]  # walkers: heading − travel direction
    rng = np.random.default_rng(args.seed)
    rollout = evaluate.rollout_function(ch, ocfg.policy, ecfg, ocfg.n_memory)
    free = int(ch.mj_model.jnt_qposadr[ch.mj_model.dof_jntid[ch.root_dofs[0]]])
    joints = np.setdiff1d(np.arange(ch.nq), np.arange(free, free + 7))
    axes = 2 if horizontal else 3

    def final_distance(offsets, noise, heading_offsets=None):
        """The final distances [n] to the goals at `offsets` [n, 3] from the start, and the falls [n]."""
        n = len(offsets)
        q = np.tile(q0, (n, 1))
        q[:, joints] += noise * rng.standard_normal((n, joints.size))
        goal = start + offsets
        heading = np.arctan2(offsets[:, 1], offsets[:, 0]) if horizontal else np.zeros(n)
        if horizontal and heading_offsets is not None:  # a turned trial goal keeps its heading offset
            heading = heading + heading_offsets
        ro = rollout(state.policy, setup.weights, jnp.asarray(q), jnp.asarray(np.repeat(goal[:, None], T, 1)),
                     jnp.asarray(np.repeat(heading[:, None], T, 1)))
        roots = evaluate.root_positions(ch, np.asarray(ro.q))
        return np.linalg.norm(roots[:, -1, :axes] - goal[:, :axes], axis=1), evaluate.fell(ch, roots)

    def summary(d, fell):
        return {"n": int(d.size), "diverged": int((~np.isfinite(d)).sum()),
                "final_distance_median": evaluate.finite_median(d), "success_rate": float(np.mean(d <= args.radius)),
                "fall_rate": float(np.mean(fell)) if horizontal else None}

    own = final_distance(trial_dirs, 0.0, trial_heading_offsets)[0] <= args.radius  # [trials]: its own goal reached
    rows = []
    for noise in args.joint_noise:
        for deg in args.offsets:
            d, fell = final_distance(rotated(np.tile(trial_dirs, (args.repeats, 1)), np.deg2rad(deg), rng), noise,
                                     np.tile(trial_heading_offsets, args.repeats))
            around = (d.reshape(args.repeats, -1) <= args.radius)[:, own]
            rows.append({"joint_noise": noise, "offset_deg": deg, **summary(d, fell),
                         "success_rate_around_reached": float(around.mean()) if own.any() else None})
            print(f"joint noise {noise:.2f} rad, {deg:5.1f}° from a trial goal: final distance median "
                  f"{rows[-1]['final_distance_median']:.3f} m, within {args.radius} m {rows[-1]['success_rate']:.2f}"
                  f" (around the {int(own.sum())} trials whose own goal is reached: "
                  f"{rows[-1]['success_rate_around_reached']})"
                  + (f", falls {rows[-1]['fall_rate']:.2f}" if horizontal else ""), flush=True)
    v = rng.standard_normal((args.random_goals, 3))
    if horizontal:
        v[:, 2] = 0.0
    v *= cfg.distance / np.linalg.norm(v, axis=1, keepdims=True)
    random_row = summary(*final_distance(v, 0.0))
    print(f"random goals: final distance median {random_row['final_distance_median']:.3f} m, within "
          f"{args.radius} m {random_row['success_rate']:.2f}"
          + (f", falls {random_row['fall_rate']:.2f}" if horizontal else ""), flush=True)
    result = {"checkpoint": args.checkpoint, "n_trials": int(len(trial)), "own_goals_reached": int(own.sum()),
              "horizon": T, "radius": args.radius,
              "offsets": rows, "random_goals": random_row}
    run_analysis.write(args, "goal_generalisation.json", result)


if __name__ == "__main__":
    main()
