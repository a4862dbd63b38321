"""cio-eval's hard-physics test rollouts in MuJoCo C (`execution.mode=mujoco`) and in MJX
(`execution.mode=mjx`), timed in the same process on the same test cases.

The test cases are cio-eval's (`evaluate.make_test_cases`, seed 1, the training run's goal
distance and heading offset; steps 2.5 × horizon, the goal jumps at the horizon). Each side
is timed with its compile apart: C — `hard_physics.timed_rollouts` (the batched policy and
inverse dynamics compile once, then a Python loop of control steps over R MjData);
MJX — `mjx_physics.timed_rollouts` (ahead-of-time `lower().compile()`, then one call for
all R rollouts). Also the metrics of both (success, falls, divergence, final distance) and
their largest root-path difference.

    .venv/bin/python benchmarks/mjx_rollouts.py CHECKPOINT [--n-rollouts 50] [--substeps 40]
        [--steps K] [--out benchmarks/results/mjx_rollouts_<character>.json]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--n-rollouts", type=int, default=50)
    ap.add_argument("--substeps", type=int, default=40)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from cio_jax.config.runtime import configure_jax, enable_compilation_cache

    configure_jax(True, None)
    enable_compilation_cache()
    import jax
    import numpy as np

    from cio_jax.config.build import load_run
    from cio_jax.evaluation import evaluate
    from cio_jax.execution import hard_physics, mjx_physics

    train_cfg, setup, ecfg, state, _ = load_run(pathlib.Path(args.checkpoint), {"mode": "mjx",
                                                                                 "substeps": args.substeps})
    ch, ocfg = setup.ch, setup.config
    steps = args.steps or 2 * ocfg.horizon + ocfg.horizon // 2
    cases = evaluate.make_test_cases(ch, jax.random.fold_in(jax.random.PRNGKey(1), 7919), args.n_rollouts, steps,
                                     min(ocfg.horizon, steps - 1), train_cfg.distance,
                                     train_cfg.max_heading_offset_deg)
    common = (ch, ocfg.policy, state.policy, cases.q_init, cases.goals, cases.headings, ecfg.substeps, ocfg.n_memory)
    c_ro, c_compile, c_run = hard_physics.timed_rollouts(*common)
    x = mjx_physics.timed_rollouts(*common)
    total = args.n_rollouts * steps

    def metrics(ro):
        rm = evaluate.rollout_metrics(ch, ro, cases)
        diverged = np.asarray(ro.info.diverged)[:, -1]
        return {"success_rate": float(np.mean(rm.success & ~diverged)),
                "fall_rate": float(np.mean(rm.fell)), "diverged_rate": float(np.mean(diverged)),
                "final_goal_distance_median": float(np.nanmedian(rm.final_goal_distance)),
                "actuators_clipped": float(np.mean(ro.info.clipped))}

    roots = {k: evaluate.root_positions(ch, np.asarray(ro.q)) for k, ro in (("mujoco", c_ro), ("mjx", x.rollout))}
    path_diff = np.linalg.norm(roots["mjx"] - roots["mujoco"], axis=2)  # [R, K + 1]
    result = {
        "checkpoint": str(args.checkpoint), "character": ch.name, "n_rollouts": args.n_rollouts, "steps": steps,
        "substeps": ecfg.substeps, "policy": {"hidden": ocfg.policy.hidden, "layers": ocfg.policy.layers},
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "device": str(jax.devices()[0]),
                    "load_average": list(os.getloadavg())},
        "mujoco": {"compile_s": c_compile, "run_s": c_run, "control_step_ms": 1e3 * c_run / steps,
                   "rollout_step_ms": 1e3 * c_run / total, **metrics(c_ro)},
        "mjx": {"compile_s": x.compile_s, "run_s": x.run_s, "control_step_ms": 1e3 * x.run_s / steps,
                "rollout_step_ms": 1e3 * x.run_s / total, **metrics(x.rollout)},
        "mjx_speedup": c_run / x.run_s,
        "root_path_difference_m": {"median_final": float(np.median(path_diff[:, -1])),
                                   "max": float(np.max(path_diff))},
    }
    out = pathlib.Path(args.out or pathlib.Path(__file__).parent / "results" / f"mjx_rollouts_{ch.name}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    for side in ("mujoco", "mjx"):
        r = result[side]
        print(f"{side:7s} compile {r['compile_s']:7.1f} s   {args.n_rollouts} rollouts x {steps} steps in "
              f"{r['run_s']:7.2f} s: {r['control_step_ms']:8.1f} ms a control step of all, "
              f"{r['rollout_step_ms']:6.2f} ms per rollout-step; success {r['success_rate']:.2f}, falls "
              f"{r['fall_rate']:.2f}, diverged {r['diverged_rate']:.2f}")
    print(f"MJX / C speed-up {result['mjx_speedup']:.2f}x; root paths apart by {result['root_path_difference_m']}; "
          f"-> {out}")


if __name__ == "__main__":
    main()
