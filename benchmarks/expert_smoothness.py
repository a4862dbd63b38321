"""Are re-planning's executions a continuous function of the goal direction? (issue 27 item 6)

For every pair of a run's trials from rest (its `imitation_expert.npz`: re-planning acting on
each training segment), the angle between their goal directions against the distance of
their executed actions: RMS over the T steps and the action's components of the
difference of the labels a*, each component in units of its std over all samples (the
network's normalised units). A smooth family of executions grows from 0 with the angle; a
family whose neighbours are solved by different manoeuvres shows pairs a few degrees apart
as far apart as opposite directions. Prints the distance's quartiles per band of angle.
`--source trajectories` measures the joint method's optimised trajectories X̄ instead
(their actions, as the outer step's regression reads them).

    python benchmarks/expert_smoothness.py runs/imit_swimmer_t64_l4/checkpoint.msgpack
"""
import pathlib

import numpy as np
import run_analysis

ap = run_analysis.parser(__doc__)
ap.add_argument("--source", choices=["executions", "trajectories"], default="executions")
ap.add_argument("--expert", default=None, help="executions .npz (default: the run's imitation_expert.npz)")
ap.add_argument("--bands", type=float, nargs="+", default=[0, 10, 20, 40, 90, 180], help="angle bands (degrees)")
args = ap.parse_args()
cfg, setup, ecfg, state, meta = run_analysis.load(args)
from cio_jax.joint.segments import root_trials  # noqa: E402

trials = root_trials(setup.segments)
if args.source == "executions":
    expert = np.load(args.expert or pathlib.Path(args.checkpoint).parent / "imitation_expert.npz")
    labels = expert["labels"][trials]  # [K, T, da]
    if not expert["kept"][trials].all():
        print(f"note: {int((~expert['kept'][trials]).sum())} labels were dropped by the phase; kept in the distances")
else:
    import jax

    from cio_jax.joint import coupling, outer

    params = outer.task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)
    _, actions = jax.vmap(lambda xi, p: coupling.state_action(setup.ch, xi, p), in_axes=(0, outer.PARAM_AXES))(
        state.x, params)
    labels = np.asarray(actions)[trials]
std = labels.reshape(-1, labels.shape[-1]).std(axis=0) + 1e-12
z = labels / std
off = np.asarray(setup.segments.offset)[trials]
d = off / np.linalg.norm(off, axis=1, keepdims=True)
i, j = np.triu_indices(len(trials), 1)
angle = np.degrees(np.arccos(np.clip(np.sum(d[i] * d[j], axis=1), -1, 1)))
dist = np.sqrt(np.mean((z[i] - z[j]) ** 2, axis=(1, 2)))
first = np.sqrt(np.mean((z[i, :5] - z[j, :5]) ** 2, axis=(1, 2)))  # the first 5 control steps
print(f"{len(trials)} trials ({args.source}), {len(i)} pairs; action distance in units of each component's std "
      f"(RMS over steps and components)")
print("| angle between the goals | pairs | distance, quartiles (all T steps) | first 5 steps, median |\n|---|---|---|---|")
rows = []
for lo, hi in zip(args.bands[:-1], args.bands[1:]):
    m = (angle >= lo) & (angle < hi)
    if not m.any():
        continue
    q = np.percentile(dist[m], [25, 50, 75])
    rows.append({"angle_lo": lo, "angle_hi": hi, "pairs": int(m.sum()), "quartiles": q.tolist(),
                 "first_steps_median": float(np.median(first[m]))})
    print(f"| {lo:g}–{hi:g}° | {m.sum()} | {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} | {np.median(first[m]):.2f} |")
near = angle < args.bands[1]
print(f"corr(distance, angle) = {np.corrcoef(dist, angle)[0, 1]:.3f}; pairs under {args.bands[1]:g}°: "
      f"{int(near.sum())}")
run_analysis.write(args, f"expert_smoothness_{args.source}.json",
                   {"checkpoint": args.checkpoint, "source": args.source, "rows": rows})
