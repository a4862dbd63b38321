"""Does CIO solve neighbouring goal directions by one family of motions? (issue 27 item 6)

`expert_smoothness.py` found trials a few degrees apart as different as opposite ones. Here,
for `--bases` random goal directions each turned by the `--angles` (degrees, about one random
axis ⊥ it, so each base gives a family along a great circle), two ways of solving the family:

    from rest      every goal from the trivial initialisation (as the trials are), the
                   run's iterations and physics continuation
    continuation   the base (δ = 0) from rest as above, then each next angle warm-started
                   from the previous angle's solution, `--step-iterations` LM iterations at
                   full physics

Per angle: the actuated joints' RMS distance (rad, over the T steps) to the same method's
δ = 0 solution (a smooth family grows from 0), the final goal distance and the cost. The
character, weights, horizon and continuation are those of the run at `checkpoint`.

    python benchmarks/goal_continuation.py runs/imit_swimmer_t64_l4/checkpoint.msgpack --bases 4
"""
import time

import numpy as np
import run_analysis
from goal_generalisation import rotated

ap = run_analysis.parser(__doc__)
ap.add_argument("--bases", type=int, default=4)
ap.add_argument("--angles", type=float, nargs="+", default=[0, 5, 10, 20, 40])
ap.add_argument("--iterations", type=int, default=None, help="from rest (default: the run's)")
ap.add_argument("--step-iterations", type=int, default=100)
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()
cfg, setup, ecfg, state, meta = run_analysis.load(args)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from cio_jax.cio import problem as problem_lib  # noqa: E402
from cio_jax.cio.costs import TaskData  # noqa: E402
from cio_jax.evaluation import evaluate  # noqa: E402

ch, ocfg = setup.ch, setup.config
T, iterations = ocfg.horizon, int(args.iterations or cfg.iterations)
problem = problem_lib.make_problem(ch, T, ocfg.n_memory)
rng = np.random.default_rng(args.seed)
B, A = args.bases, len(args.angles)
base = rng.standard_normal((B, 3))
if ch.spec.goal_space == "horizontal":
    base[:, 2] = 0.0
base /= np.linalg.norm(base, axis=1, keepdims=True)
dirs = np.stack([np.concatenate([rotated(base[[b]], np.deg2rad(a), np.random.default_rng(args.seed + 1 + b))
                                 for b in range(B)]) for a in args.angles], axis=1)  # [B, A, 3]
q_ref = np.asarray(ch.reference_qpos)
start = evaluate.root_positions(ch, q_ref[None, None])[0, 0]


def tasks_of(d):
    n = d.shape[0]
    goal = start + cfg.distance * d
    heading = np.arctan2(d[:, 1], d[:, 0]) if ch.spec.goal_space == "horizontal" else np.zeros(n)
    return TaskData(q_init=jnp.tile(jnp.asarray(q_ref), (n, 1)), v_init=jnp.zeros((n, ch.nv)),
                    goal=jnp.asarray(goal), heading=jnp.asarray(heading))


t0 = time.perf_counter()
rest = problem_lib.optimize_tasks(problem, ch, tasks_of(dirs.reshape(-1, 3)), setup.weights, iterations,
                                  ocfg.continuation_start, ocfg.continuation_ramp)
rest_s = time.perf_counter() - t0
rest_q = np.asarray(rest.x.q).reshape(B, A, T + 1, ch.nq)
rest_cost = np.asarray(rest.cost).reshape(B, A)

cont_x = jax.tree.map(lambda a: a.reshape((B, A) + a.shape[1:])[:, 0], rest.x)
cont_q, cont_cost = [rest_q[:, 0]], [rest_cost[:, 0]]
t0 = time.perf_counter()
for k in range(1, A):
    st = problem_lib.optimize_tasks(problem, ch, tasks_of(dirs[:, k]), setup.weights, args.step_iterations,
                                    1.0, 0, x0=cont_x)
    cont_x = st.x
    cont_q.append(np.asarray(st.x.q))
    cont_cost.append(np.asarray(st.cost))
cont_s = time.perf_counter() - t0
cont_q, cont_cost = np.stack(cont_q, 1), np.stack(cont_cost, 1)


def final_distance(q):
    root = evaluate.root_positions(ch, q.reshape(-1, T + 1, ch.nq))[:, -1]
    return evaluate.goal_distance(ch, root, start + cfg.distance * dirs.reshape(-1, 3)).reshape(B, A)


rows = []
for name, q, cost in (("from rest", rest_q, rest_cost), ("continuation", cont_q, cont_cost)):
    dist = np.stack([evaluate.joint_position_error(ch, q[:, k], q[:, 0]) for k in range(A)], 1)  # [B, A]
    fin = final_distance(q)
    for k, a in enumerate(args.angles):
        rows.append({"method": name, "angle_deg": a, "joint_distance_to_base_median": float(np.median(dist[:, k])),
                     "joint_distance_to_base": dist[:, k].tolist(), "final_goal_distance_median": float(np.median(fin[:, k])),
                     "cost_median": float(np.median(cost[:, k]))})
opposite = evaluate.joint_position_error(ch, rest_q[:, 0], rest_q[::-1, 0])  # between the bases' own solutions
print(f"{B} bases × {A} angles; from rest {iterations} iterations ({rest_s:.0f} s), continuation "
      f"{args.step_iterations} a step ({cont_s:.0f} s); two bases' solutions apart: median "
      f"{np.median(opposite[opposite > 0]):.3f} rad")
print("| method | δ | joint distance to δ = 0 (rad), median | final goal distance, median | cost, median |\n|---|---|---|---|---|")
for r in rows:
    print(f"| {r['method']} | {r['angle_deg']:g}° | {r['joint_distance_to_base_median']:.3f} | "
          f"{r['final_goal_distance_median']:.4f} m | {r['cost_median']:.2f} |")
run_analysis.write(args, "goal_continuation.json", {"checkpoint": args.checkpoint, "iterations": iterations,
                                                    "step_iterations": args.step_iterations, "rest_s": rest_s,
                                                    "continuation_s": cont_s, "rows": rows})
