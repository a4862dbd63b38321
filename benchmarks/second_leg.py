"""What stops a policy after cio-eval's goal jump (issue 27 item 6).

cio-eval's test rollouts (its seed 1, 50 rollouts, 2.5 T steps, the goal jumping at step T
to a place `distance` m from the first goal). The policy alone drives the first leg; at
the jump its state is replaced by each variant below, and the policy drives the second
leg from there toward the new goal:

    as is                      the state the first leg reached (cio-eval's rollout)
    memory zeroed              r = 0
    at rest                    incoming velocity and forces 0 (pose and memory kept)
    at rest, memory zeroed
    joints reset               the reference pose's joint angles, the root's place and
                               rotation kept, at rest, r = 0
    rotation reset             the reference rotation, the joint angles kept, at rest, r = 0
    fresh start                the reference pose at rest at the root's place: a trial's start

Reported per variant: the median distance to the new goal at the jump and T steps later,
its median progress, and the fraction within 0.2 m T steps after the jump and at the end.
Also: the first leg's goals reached by the jump, and with the goal not jumping, how many
the policy still holds at 2.5 T (it stops at a goal, or it drifts on). For walkers, the
falls (root below 0.7 × the standing height, as cio-eval counts them) of each leg: on the
first leg by the jump, with the goal not jumping by 2.5 T, and on each variant's second leg.

    python benchmarks/second_leg.py runs/family_swimmer_t64_l4/checkpoint.msgpack
"""
import numpy as np
import run_analysis

ap = run_analysis.parser(__doc__)
run_analysis.add_test_case_arguments(ap)
args = ap.parse_args()
cfg, setup, ecfg, state, meta = run_analysis.load(args)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from cio_jax.evaluation import evaluate  # noqa: E402
from cio_jax.execution import execute  # noqa: E402

ch, ocfg = setup.ch, setup.config
T, nm = ocfg.horizon, ocfg.n_memory
steps = 2 * T + T // 2
cases = run_analysis.held_out_cases(args, cfg, ch, steps, T)
g = np.asarray(cases.goals)
visit = jax.jit(jax.vmap(lambda s, goals, headings: execute.visited_states(
    ch, ocfg.policy, ecfg, setup.weights, state.policy, s, goals, headings)))
start = jax.vmap(lambda q: execute.start_state(ch, q, nm))
free = int(ch.mj_model.jnt_qposadr[ch.mj_model.dof_jntid[ch.root_dofs[0]]])
reference = jnp.asarray(ch.reference_qpos)


def fell(states):
    """[R] bool: the root dropped below cio-eval's fall ratio at some step (False for swimmers)."""
    return evaluate.fell(ch, evaluate.root_positions(ch, np.asarray(states.q)))


def legs(states, goals):
    root = evaluate.root_positions(ch, np.asarray(states.q))
    return np.stack([evaluate.goal_distance(ch, root[:, k], goals) for k in range(root.shape[1])], 1)


first = visit(start(cases.q_init), cases.goals[:, :T], cases.headings[:, :T])
at_jump = jax.tree.map(lambda a: a[:, T], first)
d_first = legs(first, g[:, 0])[:, T]
held_states = visit(start(cases.q_init), jnp.repeat(cases.goals[:, :1], steps, 1), cases.headings)
held = legs(held_states, g[:, 0])
turn = 2 * np.degrees(np.arccos(np.clip(np.abs(np.asarray(at_jump.q[:, free + 3:free + 7] @ reference[free + 3:free + 7])),
                                        0, 1)))
print(f"first leg: {np.mean(d_first <= 0.2):.2f} within 0.2 m by the jump (median {np.median(d_first):.3f} m); "
      f"the root turned {np.median(turn):.0f}° (median) from the start's rotation")
print(f"goal not jumping: within 0.2 m at T {np.mean(held[:, T] <= 0.2):.2f}, at 2.5 T {np.mean(held[:, -1] <= 0.2):.2f}")
falls = {"first_leg": float(np.mean(fell(first))), "goal_not_jumping": float(np.mean(fell(held_states)))}
if ch.spec.goal_space == "horizontal":
    print(f"falls: first leg (by the jump) {falls['first_leg']:.2f}; the goal not jumping (by 2.5 T) "
          f"{falls['goal_not_jumping']:.2f}")
rest = at_jump._replace(v_prev=0 * at_jump.v_prev, f_prev=0 * at_jump.f_prev)
joints_reset = start(jnp.broadcast_to(reference, at_jump.q.shape).at[:, free:free + 7].set(at_jump.q[:, free:free + 7]))
rotation_reset = start(at_jump.q.at[:, free + 3:free + 7].set(reference[free + 3:free + 7]))
fresh = start(jnp.broadcast_to(reference, at_jump.q.shape).at[:, free:free + 3].set(at_jump.q[:, free:free + 3]))
variants = {"as is": at_jump, "memory zeroed": at_jump._replace(r=0 * at_jump.r), "at rest": rest,
            "at rest, memory zeroed": rest._replace(r=0 * rest.r), "joints reset": joints_reset,
            "rotation reset": rotation_reset, "fresh start": fresh}
rows = []
for name, s in variants.items():
    second = visit(s, cases.goals[:, T:], cases.headings[:, T:])
    d = legs(second, g[:, -1])
    row = dict(variant=name, distance_at_jump=float(np.median(d[:, 0])), distance_after_T=float(np.median(d[:, T])),
               progress=float(np.median(d[:, 0] - d[:, T])), reached_after_T=float(np.mean(d[:, T] <= 0.2)),
               reached_at_end=float(np.mean(d[:, -1] <= 0.2)), second_leg_falls=float(np.mean(fell(second))))
    rows.append(row)
    walker = f", falls {row['second_leg_falls']:.2f}" if ch.spec.goal_space == "horizontal" else ""
    print(f"{name:24s} new goal {row['distance_at_jump']:.3f} m away → {row['distance_after_T']:.3f} m after T "
          f"(progress {row['progress']:+.3f} m); within 0.2 m after T {row['reached_after_T']:.2f}, "
          f"at the end {row['reached_at_end']:.2f}{walker}")
run_analysis.write(args, "second_leg.json", {
    "checkpoint": args.checkpoint, "first_goal_reached": float(np.mean(d_first <= 0.2)),
    "root_turn_deg_median": float(np.median(turn)), "held_at_end": float(np.mean(held[:, -1] <= 0.2)),
    "falls": falls, "rows": rows})
