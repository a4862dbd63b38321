"""Does a held-out goal fail because no training trial went its way? (issue 27 item 6)

For each of cio-eval's test rollouts (its eval.json, rebuilt test cases: same seed), the
angle between the first goal's direction and the nearest training trial's (the segments
from rest) and the nearest segment's goal direction, against the progress toward the
first goal by the jump (1 m − `first_goal_distance_at_switch`).

    python benchmarks/direction_coverage.py runs/imit_swimmer/checkpoint.msgpack runs/imit_swimmer/eval/eval.json
"""
import argparse
import json

import numpy as np

from cio_jax.config.runtime import configure_jax

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("checkpoint")
ap.add_argument("eval_json")
args = ap.parse_args()
configure_jax(True, None)
import jax  # noqa: E402

from cio_jax.config.build import load_run  # noqa: E402
from cio_jax.evaluation import evaluate  # noqa: E402

ckpt, ev = args.checkpoint, args.eval_json
cfg, setup, ecfg, state, meta = load_run(ckpt)
e = json.load(open(ev))
ch = setup.ch
cases = evaluate.make_test_cases(ch, jax.random.fold_in(jax.random.PRNGKey(e["seed"]), 7919), e["n_rollouts"],
                                 e["steps"], e["switch_step"], cfg.distance, cfg.max_heading_offset_deg)
start = evaluate.root_positions(ch, np.asarray(cases.q_init)[:, None])[:, 0]
g1 = np.asarray(cases.goals)[:, 0]
d_test = (g1 - start) / np.linalg.norm(g1 - start, axis=1, keepdims=True)
off = np.asarray(setup.segments.offset)
parent = np.asarray(setup.segments.parent)
d_train = off / np.linalg.norm(off, axis=1, keepdims=True)
trial = parent < 0


def nearest(dirs):
    return np.degrees(np.arccos(np.clip(d_test @ dirs.T, -1, 1))).min(axis=1)


ang_all, ang_trials = nearest(d_train), nearest(d_train[trial])
prog = 1.0 - np.array([r["first_goal_distance_at_switch"] for r in e["rollouts"]])  # metres gained toward goal 1
print(f"{trial.sum()} trials from rest, {len(off)} segments; test rollouts {len(prog)}")
print("corr(progress, angle to nearest trial direction) =", np.corrcoef(prog, ang_trials)[0, 1].round(3),
      "; to nearest segment direction =", np.corrcoef(prog, ang_all)[0, 1].round(3))
for lo, hi in ((0, 15), (15, 30), (30, 60), (60, 180)):
    m = (ang_trials >= lo) & (ang_trials < hi)
    if m.any():
        print(f"  angle to nearest trial {lo:3d}-{hi:3d} deg: {m.sum():2d} rollouts, progress median {np.median(prog[m]):.3f} m, "
              f"reached {np.mean(prog[m] >= 0.8):.2f}")
