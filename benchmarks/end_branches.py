"""Branches from the end of the trials: the data for cio-eval's goal jump (issue 27 item 6).

cio-eval's goal jumps at step T, when a policy that reached its first goal holds there in
the pose its leg ended in. The run's segments branch at b ∈ [1, T − 1] drawn uniformly, so
no segment starts there with a new goal. Here every trial k of the run at `checkpoint` (a
run with `n_branches=0`, best one whose trials are a family: `outer.family_stages`) gets
one branch at b = T − 1 (its last step), with a goal `distance` m away in a random
direction (as cio-eval's second goal, `distance` m from the first), solved as
`joint/family.py` solves branches: from the trial's tail, its goal turned in `--stages`
steps from the trial's goal to its own. Re-planning acts on the branches as the imitation
phase does; a new network of the run's size is fitted for `--epochs` to the trials'
executions (the run's `imitation_expert.npz`) plus the branches'. Then, beside the run's
own policy (the trials alone), the policy acts alone:

    own     the trials' and the branches' goals within 0.2 m (T steps from their starts)
    eval    cio-eval's test cases (its seed 1, 50 rollouts, 2.5 T steps, the goal jumping
            at T): success at the end, first goal reached by the jump, the second leg's
            progress toward the new goal in T steps (median)

    python benchmarks/end_branches.py runs/family_swimmer_t64_l4/checkpoint.msgpack
"""
import copy
import dataclasses
import pathlib
import time

import numpy as np
import run_analysis

ap = run_analysis.parser(__doc__)
ap.add_argument("--stages", type=int, default=12)
ap.add_argument("--stage-iterations", type=int, default=50)
ap.add_argument("--epochs", type=int, default=None, help="default: the run's imitation.epochs")
ap.add_argument("--trials", type=int, default=None, help="only the first K trials (default: all)")
ap.add_argument("--seed", type=int, default=0)
run_analysis.add_test_case_arguments(ap)
args = ap.parse_args()
cfg, setup, ecfg, state, meta = run_analysis.load(args)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from cio_jax.cio import goal_family, tasks  # noqa: E402
from cio_jax.cio import problem as problem_lib  # noqa: E402
from cio_jax.config.build import imitation_config  # noqa: E402
from cio_jax.evaluation import evaluate  # noqa: E402
from cio_jax.execution import imitation  # noqa: E402
from cio_jax.joint import segments as segments_lib  # noqa: E402
from cio_jax.joint.family import shifted  # noqa: E402

ch, ocfg = setup.ch, setup.config
T, nm = ocfg.horizon, ocfg.n_memory
segs = setup.segments
if (np.asarray(segs.parent) >= 0).any():
    raise SystemExit(f"{args.checkpoint}: needs a run with n_branches=0 (its trials get the branches here)")
n = min(int(segs.parent.shape[0]), args.trials or int(segs.parent.shape[0]))
config = imitation_config(cfg)
if args.epochs:
    config = dataclasses.replace(config, epochs=args.epochs)

# 2n segments: trial k at 2k, its branch at 2k + 1 from step T − 1 of the trial's X̄
direction, _ = tasks.goal_directions(ch, jax.random.PRNGKey(args.seed), n)
offset = np.zeros((2 * n, 3))
offset[0::2] = np.asarray(segs.offset)[:n]
offset[1::2] = cfg.distance * np.asarray(direction)
branched = segments_lib.Segments(
    parent=jnp.asarray(np.where(np.arange(2 * n) % 2, np.arange(2 * n) - 1, -1), jnp.int32),
    branch_step=jnp.asarray(np.where(np.arange(2 * n) % 2, T - 1, 0), jnp.int32),
    offset=jnp.asarray(offset, segs.offset.dtype),
    heading_offset=jnp.zeros(2 * n, segs.heading_offset.dtype))
setup2 = dataclasses.replace(setup, segments=branched)
parent_rows = np.repeat(np.arange(n), 2)
x = jax.tree.map(lambda a: a[parent_rows], state.x)
branch = np.arange(1, 2 * n, 2)
x = jax.tree.map(lambda a, b: a.at[branch].set(b), x,
                 shifted(jax.tree.map(lambda a: a[branch], x), np.full(n, T - 1)))
task, _ = segments_lib.initial_states(ch, branched, x, nm, x.q.dtype)
mine = jax.tree.map(lambda a: a[branch], task)
problem = problem_lib.make_problem(ch, T, nm)
t0 = time.perf_counter()


def progress(s, st):
    print(f"branches, stage {s}/{args.stages}: cost median {np.median(np.asarray(st.cost)):.3f}  "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)


st = goal_family.solve_toward(problem, ch, mine, setup.weights, jax.tree.map(lambda a: a[branch], x),
                              np.asarray(task.goal)[branch - 1], np.asarray(task.heading)[branch - 1],
                              args.stages, args.stage_iterations, 2 * args.stage_iterations, on_stage=progress)
branch_s = time.perf_counter() - t0
x = jax.tree.map(lambda a, b: a.at[branch].set(b.astype(a.dtype)), x, st.x)
final = evaluate.goal_distance(ch, evaluate.root_positions(ch, np.asarray(st.x.q))[:, -1], np.asarray(mine.goal))
print(f"{n} branches from step {T - 1} in {branch_s:.0f} s: cost median {np.median(np.asarray(st.cost)):.3f}, "
      f"goal distance median {np.median(final):.4f} m (max {np.max(final):.3f})", flush=True)

segments = imitation.Segments(setup2, state._replace(x=x, gains=state.gains[parent_rows], mu=state.mu[parent_rows]), ecfg, config)
t0 = time.perf_counter()
branches = copy.copy(segments)  # re-planning acts on the branches only (the trials' executions are the run's)
branches.x = jax.tree.map(lambda a: a[branch], segments.x)
branches.params = run_analysis.param_rows(segments.params, jnp.asarray(branch))
branches.own_cost = segments.own_cost[branch]
roll_b = branches.rollouts()
replan_s = time.perf_counter() - t0
reached = evaluate.goal_distance(ch, evaluate.root_positions(ch, roll_b.q)[:, -1],
                                 np.asarray(branches.params.cost.task.goal)) <= 0.2
print(f"re-planning acts on the branches ({replan_s:.0f} s): {int(reached.sum())}/{n} goals within 0.2 m, "
      f"{int(roll_b.kept.sum())}/{roll_b.kept.size} labels kept", flush=True)
np.savez(pathlib.Path(args.checkpoint).parent / "end_branches_expert.npz", **roll_b._asdict())

trials_ex = imitation.Rollouts(*(a[:n] for a in imitation.Rollouts(
    **dict(np.load(pathlib.Path(args.checkpoint).parent / "imitation_expert.npz")))))
both = imitation.Rollouts(*(np.concatenate([a, b]) for a, b in zip(trials_ex, roll_b)))
data = imitation.samples(both)
k_init, k_fit = jax.random.split(jax.random.PRNGKey(args.seed))
dtype = state.policy.norm.a_mean.dtype
t0 = time.perf_counter()
pol, err = imitation.fit(setup2, config, imitation.new_policy(ocfg.policy, data, k_init, dtype), data, k_fit)
fit_s = time.perf_counter() - t0
print(f"fit of {data.inputs.shape[0]} samples, {config.epochs} epochs: train error {err:.4f} ({fit_s:.0f} s)", flush=True)

steps = 2 * T + T // 2
cases = run_analysis.held_out_cases(args, cfg, ch, steps, T)
g = np.asarray(cases.goals)
rollout = evaluate.rollout_function(ch, ocfg.policy, ecfg, nm)
goals = np.asarray(segments.params.cost.task.goal)
rows = []
for name, p in (("the run's policy (trials)", state.policy), ("trials + end branches", pol)):
    own = evaluate.goal_distance(ch, evaluate.root_positions(ch, segments.policy_executions(ocfg.policy, p))[:, -1],
                                 goals) <= 0.2
    root = evaluate.root_positions(ch, np.asarray(rollout(p, setup.weights, cases.q_init, cases.goals, cases.headings).q))
    d1 = evaluate.goal_distance(ch, root[:, T], g[:, 0])
    d2 = np.stack([evaluate.goal_distance(ch, root[:, k], g[:, -1]) for k in (T, 2 * T, steps)], 1)
    row = dict(policy=name, own_trials=int(own[0::2].sum()), own_branches=int(own[1::2].sum()), n=n,
               success=float(np.mean(d2[:, 2] <= 0.2)), first_goal_reached=float(np.mean(d1 <= 0.2)),
               second_leg_progress_median=evaluate.finite_median(d2[:, 0] - d2[:, 1]),
               final_distance_median=evaluate.finite_median(d2[:, 2]))
    rows.append(row)
    print(f"{name:28s} own: trials {row['own_trials']}/{n}, branches {row['own_branches']}/{n} | held-out: success "
          f"{row['success']:.2f}, first goal {row['first_goal_reached']:.2f}, second leg's progress in T "
          f"{row['second_leg_progress_median']:.3f} m, final distance {row['final_distance_median']:.3f} m", flush=True)
run_analysis.write(args, "end_branches.json", {
    "checkpoint": args.checkpoint, "stages": args.stages, "stage_iterations": args.stage_iterations,
    "branch_s": branch_s, "replan_s": replan_s, "fit_s": fit_s, "train_error": err,
    "branches_reached_by_replanning": int(reached.sum()), "epochs": config.epochs, "rows": rows})
