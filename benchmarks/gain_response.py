"""What do the feedback gains a_s answer? The change of the action a_s ε for a unit
perturbation ε of the sensed state, on a trained run's final trajectories, at several λ.

Two perturbations: `--goal-offset` m of the goal offset Gᵀ(p − g) in s along y (where
the root is relative to the goal), and `--joint` rad of the first joint angle. Reported:
RMS over tasks and steps of the root-velocity and joint-velocity parts of a_s ε, next to
the RMS of the actions themselves. Prints a line per λ and writes JSON.

    python benchmarks/gain_response.py runs/train_swimmer_w500/checkpoint.msgpack --lam 1e2 1e4 1e6
"""

from __future__ import annotations

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--lam", type=float, nargs="+", default=[1e2, 1e3, 1e4, 1e5, 1e6])
    ap.add_argument("--goal-offset", type=float, default=0.1)
    ap.add_argument("--joint", type=float, default=0.05)
    args = ap.parse_args()

    _, setup, _, state, _ = run_analysis.load(args)  # JAX configured before it is imported
    import jax
    import numpy as np

    from cio_jax.joint import coupling, observation, outer

    ch = setup.ch
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)
    axes = outer.PARAM_AXES
    _, actions = jax.vmap(lambda x, p: coupling.state_action(ch, x, p), in_axes=(0, axes))(state.x, params)
    root = slice(int(ch.root_dofs[0]), int(ch.root_dofs[0]) + 3)  # linear root velocity in a
    joint_vel = np.setdiff1d(np.arange(ch.nv), np.arange(root.start, root.start + 6))
    ds, _ = setup.sizes
    first_joint = observation.GOAL_OFFSET.stop + 6  # s = [goal offset (3), rotation (6), joints, ...]

    rms = lambda v, idx: float(np.sqrt(np.mean(np.asarray(v)[..., idx] ** 2)))  # noqa: E731
    a = np.asarray(actions)
    result = {"checkpoint": args.checkpoint, "goal_offset_m": args.goal_offset, "joint_rad": args.joint,
              "action_rms": {"root_velocity": rms(a, root), "joint_velocity": rms(a, joint_vel)}, "rows": []}
    print(f"actions: root velocity RMS {result['action_rms']['root_velocity']:.3f} m/s, joint velocity RMS "
          f"{result['action_rms']['joint_velocity']:.3f} rad/s")
    for lam in args.lam:
        g = np.asarray(jax.jit(outer.gains_at, static_argnums=0)(setup, state, lam))  # [N, T, da, ds]
        e_goal = np.zeros(ds)
        e_goal[observation.GOAL_OFFSET.start + 1] = args.goal_offset
        e_joint = np.zeros(ds)
        e_joint[first_joint] = args.joint
        da_goal, da_joint = g @ e_goal, g @ e_joint
        row = {"lam": lam,
               "goal_offset": {"root_velocity": rms(da_goal, root), "joint_velocity": rms(da_goal, joint_vel)},
               "joint": {"joint_velocity": rms(da_joint, joint_vel)}}
        result["rows"].append(row)
        print(f"λ = {lam:.0e}: {args.goal_offset} m of goal offset → root velocity {row['goal_offset']['root_velocity']:.4f} "
              f"m/s, joint velocities {row['goal_offset']['joint_velocity']:.4f} rad/s; {args.joint} rad of the first "
              f"joint → joint velocities {row['joint']['joint_velocity']:.4f} rad/s (RMS)", flush=True)
    run_analysis.write(args, "gain_response.json", result)


if __name__ == "__main__":
    main()
