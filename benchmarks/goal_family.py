"""A run's training trials solved as one family of motions, and re-planning acting on them
(issue 27 item 6).

`goal_continuation.py` found CIO's trials from rest isolated optima, and a continuation in
the goal direction a family. Here every trial of the run at `checkpoint` is solved by
`cio.goal_family.solve_family` from one root direction d₀ (`--root`, default the body's
forward axis +x):

    stage 0        d₀ solved from rest (the run's iterations and physics continuation)
    stage s = 1…S  every trial k toward the direction slerp(d₀, d_k, s/S), warm-started
                   from its own stage s − 1 (`--stage-iterations` LM iterations, full physics);
                   the last stage `--polish` iterations more

so trial k's solution is the end of a path of small turns from d₀, and neighbouring trials
are the ends of neighbouring paths (except around −d₀, where the paths part). Then
re-planning acts on these trajectories as the imitation phase does (`imitation.Segments`),
and its executions are written to `goal_family_expert.npz` next to the checkpoint, for
`expert_smoothness.py --expert` and `fit_capacity.py --expert`. Trials with branches: only
the roots are re-solved (branches keep the run's X̄), so use a run with `n_branches=0`.

    python benchmarks/goal_family.py runs/imit_swimmer_t64_l4/checkpoint.msgpack --stages 12
"""
import dataclasses
import pathlib
import time

import numpy as np
import run_analysis

ap = run_analysis.parser(__doc__)
ap.add_argument("--root", type=float, nargs=3, default=[1.0, 0.0, 0.0])
ap.add_argument("--stages", type=int, default=12)
ap.add_argument("--stage-iterations", type=int, default=50)
ap.add_argument("--polish", type=int, default=100)
ap.add_argument("--iterations", type=int, default=None, help="the root from rest (default: the run's)")
args = ap.parse_args()
cfg, setup, ecfg, state, meta = run_analysis.load(args)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from cio_jax.cio import goal_family  # noqa: E402
from cio_jax.cio import problem as problem_lib  # noqa: E402
from cio_jax.config.build import imitation_config  # noqa: E402
from cio_jax.evaluation import evaluate  # noqa: E402
from cio_jax.execution import imitation  # noqa: E402
from cio_jax.joint import outer  # noqa: E402
from cio_jax.joint.segments import root_trials  # noqa: E402

ch, ocfg = setup.ch, setup.config
problem = problem_lib.make_problem(ch, ocfg.horizon, ocfg.n_memory)
trials = root_trials(setup.segments)
params = outer.task_params(setup, state, jax.random.PRNGKey(0), ocfg.alpha)
tasks = jax.tree.map(lambda a: a[trials], params.cost.task)  # the trials' starts (at rest) and goals
t0 = time.perf_counter()


def progress(s, st):
    print(f"stage {s}/{args.stages}: cost median {np.median(np.asarray(st.cost)):.3f}  "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)


st = goal_family.solve_family(problem, ch, tasks, setup.weights, args.stages, args.stage_iterations,
                              int(args.iterations or cfg.iterations), ocfg.continuation_start,
                              ocfg.continuation_ramp, args.polish, args.root, progress)
x = st.x
family_s = time.perf_counter() - t0
final = evaluate.goal_distance(ch, evaluate.root_positions(ch, np.asarray(x.q))[:, -1], np.asarray(tasks.goal))
run_x = jax.tree.map(lambda a: a[trials], state.x)
print(f"{len(trials)} trials as one family in {family_s:.0f} s: cost median {np.median(np.asarray(st.cost)):.3f} "
      f"(max {np.max(np.asarray(st.cost)):.2f}), final goal distance median {np.median(final):.4f} m "
      f"(max {np.max(final):.3f}); joint distance to the run's X̄ median "
      f"{np.median(evaluate.joint_position_error(ch, np.asarray(x.q), np.asarray(run_x.q))):.3f} rad")

family = jax.tree.map(lambda a, b: a.at[jnp.asarray(trials)].set(b), state.x, x)
segments = imitation.Segments(setup, state._replace(x=family), ecfg, imitation_config(cfg))
t0 = time.perf_counter()
roll = segments.rollouts()
expert_s = time.perf_counter() - t0
roots = evaluate.root_positions(ch, roll.q)
goals = np.asarray(segments.params.cost.task.goal)
reached = evaluate.goal_distance(ch, roots[:, -1], goals) <= 0.2
print(f"re-planning acts on them ({expert_s:.0f} s): {int(reached.sum())}/{len(reached)} goals within 0.2 m, "
      f"{int(roll.kept.sum())}/{roll.kept.size} labels kept")
out = pathlib.Path(args.checkpoint).parent / "goal_family_expert.npz"
np.savez(out, **roll._asdict())
print(f"wrote {out}")
run_analysis.write(args, "goal_family.json", {
    "checkpoint": args.checkpoint, "root": args.root, "stages": args.stages,
    "stage_iterations": args.stage_iterations, "polish": args.polish, "family_s": family_s,
    "cost_median": float(np.median(np.asarray(st.cost))), "final_goal_distance_median": float(np.median(final)),
    "expert_s": expert_s, "expert_within_0_2m": int(reached.sum()), "labels_kept": int(roll.kept.sum()),
    "config": dataclasses.asdict(imitation_config(cfg))})
