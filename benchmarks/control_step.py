"""Time one control step of policy execution (execute.control_step, jitted) of a trained
checkpoint, for several Gauss–Newton iteration counts, and say what fewer iterations cost
in accuracy.

For each `--iterations` value k: compile time of the step, then the median of `--repeats`
steps (each ended by jax.block_until_ready) from the first held-out test start of
cio-eval's seed; and, over `--steps` steps of one rollout with k iterations, the median
final residual ½‖r‖² of the T = 1 problem and the median tracking error ‖a − π(s)‖, so a
faster setting is judged by what it gives up. Prints a table and writes JSON.

    python benchmarks/control_step.py runs/train_biped_v3/checkpoint.msgpack --iterations 4 3 2
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("--iterations", type=int, nargs="+", default=[4, 3, 2])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="benchmarks/results/control_step.json")
    args = ap.parse_args()

    from cio_jax.config.runtime import configure_jax

    configure_jax(True, None)
    import jax
    import numpy as np

    from cio_jax.config.build import load_run
    from cio_jax.evaluation import evaluate
    from cio_jax.execution import execute

    cfg, setup, ecfg0, state, _ = load_run(args.checkpoint)
    ch, ocfg = setup.ch, setup.config
    h = ocfg.horizon
    cases = evaluate.make_test_cases(ch, jax.random.fold_in(jax.random.PRNGKey(args.seed), 7919), 1,
                                     2 * h + h // 2, h, cfg.distance, cfg.max_heading_offset_deg)
    goal, heading = cases.goals[0, 0], cases.headings[0, 0]
    rows = []
    for k in args.iterations:
        ecfg = ecfg0.__class__(**{**ecfg0.__dict__, "iterations": k}).validate()
        step = jax.jit(lambda st, g, hd, e=ecfg: execute.control_step(ch, ocfg.policy, e, setup.weights,
                                                                      state.policy, st, g, hd))
        st = execute.start_state(ch, cases.q_init[0], ocfg.n_memory)
        t0 = time.perf_counter()
        compiled = step.lower(st, goal, heading).compile()
        compile_s = time.perf_counter() - t0
        residual, tracking = [], []
        for _ in range(args.steps):
            st, info = compiled(st, goal, heading)
            residual.append(float(info.residual))
            tracking.append(float(info.tracking))
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            out, _ = compiled(st, goal, heading)
            jax.block_until_ready(out)
            times.append(time.perf_counter() - t0)
        rows.append({"iterations": k, "compile_s": compile_s, "step_ms_median": 1e3 * statistics.median(times),
                     "residual_median": float(np.median(residual)), "tracking_median": float(np.median(tracking))})
        print(f"iterations {k}: step {rows[-1]['step_ms_median']:.2f} ms (compile {compile_s:.1f} s), "
              f"residual {rows[-1]['residual_median']:.3g}, tracking {rows[-1]['tracking_median']:.3g}", flush=True)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"checkpoint": args.checkpoint, "character": ch.name,
                               "policy": f"{ocfg.policy.layers}x{ocfg.policy.hidden}", "rows": rows}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
