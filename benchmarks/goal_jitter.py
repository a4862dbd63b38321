"""Re-planning toward goals turned around the trials, or more trials? (issue 27 item 6)

`goal_generalisation.py` measures the policy's basin in goal space: around a trial whose
own goal it reaches, half the goals 5° away are missed. Its data hold one goal per
trial direction, so the network never sees how the action should change with the goal
at a given state. This benchmark fits three networks of the run's size, each for
`--epochs` sweeps (the phase's Adam step and noise), on the re-planning executions of:

    own        the first B trials (from the run's imitation_expert.npz): B·T samples
    jittered   those, plus J re-planning executions per trial toward its goal turned by
               δ ~ U(lo, hi)° about a random axis (`Segments.toward`: warm-started from
               the trial's X̄): (B + B·J)·T samples
    trials     those B, plus the next B·J trials' own executions: the same sample count

and runs each policy alone for T steps from rest toward (i) the B trials' own goals,
(ii) goals turned by `--offsets`° around them, (iii) cio-eval's held-out first goals
(its test cases, `--eval-seed`): the fraction within 0.2 m, and the median distance.
Needs a run from rest (`n_branches=0`) with ≥ B·(1 + J) trials.

    python benchmarks/goal_jitter.py runs/imit_swimmer_t64_l4/checkpoint.msgpack --base 16 --jitter 3
"""
import dataclasses
import pathlib
import time

import numpy as np
import run_analysis
from goal_generalisation import rotated

ap = run_analysis.parser(__doc__)
ap.add_argument("--base", type=int, default=16, help="B: trials every arm holds")
ap.add_argument("--jitter", type=int, default=3, help="J: turned goals per base trial")
ap.add_argument("--angles", type=float, nargs=2, default=[3.0, 15.0], help="δ range (degrees) of the turned goals")
ap.add_argument("--offsets", type=float, nargs="+", default=[5.0, 10.0, 20.0])
ap.add_argument("--repeats", type=int, default=2, help="random axes per base trial and offset")
ap.add_argument("--epochs", type=int, default=3000)
ap.add_argument("--test-cases", type=int, default=50)
ap.add_argument("--eval-seed", type=int, default=0, help="cio-eval's seed: its held-out test cases")
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()
cfg, setup, ecfg, state, meta = run_analysis.load(args)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from cio_jax.config.build import imitation_config  # noqa: E402
from cio_jax.evaluation import evaluate  # noqa: E402
from cio_jax.execution import imitation  # noqa: E402
from cio_jax.joint import regression  # noqa: E402
from cio_jax.joint import segments as segments_lib  # noqa: E402

ch, ocfg = setup.ch, setup.config
T, B, J = ocfg.horizon, args.base, args.jitter
horizontal = ch.spec.goal_space == "horizontal"
trials = segments_lib.root_trials(setup.segments)
if len(trials) < B * (1 + J):
    raise SystemExit(f"--base {B} --jitter {J} need {B * (1 + J)} trials from rest; the run has {len(trials)}")
base, more = trials[:B], trials[B:B * (1 + J)]
rng = np.random.default_rng(args.seed)
config = dataclasses.replace(imitation_config(cfg), epochs=args.epochs)
segs = imitation.Segments(setup, state, ecfg, config)
expert = imitation.Rollouts(**dict(np.load(pathlib.Path(args.checkpoint).parent / "imitation_expert.npz")))
offsets = np.asarray(setup.segments.offset)
q_ref = np.asarray(ch.reference_qpos)
start = evaluate.root_positions(ch, q_ref[None, None])[0, 0]


def heading_of(off):
    return np.arctan2(off[:, 1], off[:, 0]) if horizontal else np.zeros(len(off))


# the jittered executions: each base trial J times, its goal turned by δ ~ U(lo, hi)
index = np.repeat(base, J)
turned = np.concatenate([rotated(offsets[[i]], np.deg2rad(rng.uniform(*args.angles)), rng) for i in index])
t0 = time.perf_counter()
jittered = segs.toward(index, start + turned, heading_of(turned)).rollouts()
replan_s = time.perf_counter() - t0
print(f"re-planning toward {len(index)} turned goals: {int(jittered.kept.sum())} of {jittered.kept.size} samples "
      f"kept, {replan_s:.0f} s", flush=True)


def pick(roll, rows):
    return imitation.Rollouts(*(a[rows] for a in roll))


def merged(*rolls):
    parts = [imitation.samples(r) for r in rolls]
    return regression.Samples(np.concatenate([p.inputs for p in parts]), np.concatenate([p.targets for p in parts]))


arms = {"own": merged(pick(expert, base)), "jittered": merged(pick(expert, base), jittered),
        "trials": merged(pick(expert, base), pick(expert, more))}
rollout = evaluate.rollout_function(ch, ocfg.policy, ecfg, ocfg.n_memory)
cases = evaluate.make_test_cases(ch, jax.random.fold_in(jax.random.PRNGKey(args.eval_seed), 7919), args.test_cases,
                                 2 * T, T, cfg.distance, cfg.max_heading_offset_deg)


def reached(pol, q0, goals, headings):
    """Distances [K] at step T of the policy alone from q0 [K, nq] toward goals [K, 3]."""
    ro = rollout(pol, setup.weights, jnp.asarray(q0), jnp.asarray(np.repeat(goals[:, None], T, 1)),
                 jnp.asarray(np.repeat(np.asarray(headings)[:, None], T, 1)))
    return evaluate.goal_distance(ch, evaluate.root_positions(ch, np.asarray(ro.q))[:, -1], goals)


def from_rest(pol, offs):
    return reached(pol, np.tile(q_ref, (len(offs), 1)), start + offs, heading_of(offs))


dtype = state.policy.norm.a_mean.dtype
eval_rng = np.random.default_rng(args.seed + 1)  # the same turned goals for every arm
around = {deg: rotated(np.tile(offsets[base], (args.repeats, 1)), np.deg2rad(deg), eval_rng) for deg in args.offsets}
rows = []
for name, data in arms.items():
    key = jax.random.PRNGKey(args.seed)
    t0 = time.perf_counter()
    pol = imitation.new_policy(ocfg.policy, data, key, dtype)
    pol, err = imitation.fit(setup, config, pol, data, jax.random.fold_in(key, 1))
    fit_s = time.perf_counter() - t0
    own = from_rest(pol, offsets[base])
    row = {"arm": name, "samples": int(data.inputs.shape[0]), "train_error": err, "fit_s": fit_s,
           "own_goals": int(np.sum(own <= 0.2))}
    for deg, offs in around.items():
        row[f"turned_{deg:g}"] = float(np.mean(from_rest(pol, offs) <= 0.2))
    held = reached(pol, np.asarray(cases.q_init), np.asarray(cases.goals)[:, 0], np.asarray(cases.headings)[:, 0])
    row["held_out_reached"] = float(np.mean(held <= 0.2))
    row["held_out_distance_median"] = evaluate.finite_median(held)
    rows.append(row)
    print(row, flush=True)

cols = [f"turned_{deg:g}" for deg in args.offsets]
print(f"\n| data ({B} base trials) | samples | train error | own goals (of {B}) | "
      + " | ".join(f"{deg:g}° around them" for deg in args.offsets)
      + f" | held-out first goals (of {args.test_cases}) | held-out distance, median | fit |")
print("|" + "---|" * (7 + len(cols)))
for r in rows:
    print(f"| {r['arm']} | {r['samples']} | {r['train_error']:.3f} | {r['own_goals']} | "
          + " | ".join(f"{r[c]:.2f}" for c in cols)
          + f" | {r['held_out_reached']:.2f} | {r['held_out_distance_median']:.3f} m | {r['fit_s']:.0f} s |")
run_analysis.write(args, "goal_jitter.json", {"checkpoint": args.checkpoint, "base": B, "jitter": J,
                                              "angles": args.angles, "epochs": args.epochs, "replan_s": replan_s,
                                              "rows": rows})
