"""`cio-eval checkpoint=<path>`: held-out test rollouts of a trained policy.

Writes into the Hydra run dir:
    eval.json     n_rollouts, success_rate, fall_rate, root_force_ratio (mean over rollouts),
                  joint_position_error {mean, std}, step_ms (median control step),
                  first_goal {distance_at_switch_median, reached_rate}, per-rollout values,
                  the test-error curve over training checkpoints, timing, and
                  `training_tasks`: the training segments' own starts and goals executed
                  with the policy and by replaying the optimised actions (fit vs. execution),
                  and `hard_physics`: the same test rollouts in MuJoCo's own mj_step (hard
                  contacts, no root force; `execution/hard_physics.py`), with the top level's
                  keys (success_rate, fall_rate, joint_position_error, …) and `timing`
                  (compile_s, run_s, control_step_ms: one control step of all the rollouts,
                  rollout_step_ms: that over the rollouts);
                  `mjx` (execution.mode=mjx only): the same rollouts and keys in MJX's step
                  (`execution/mjx_physics.py`, all rollouts in one jitted call; its step_ms is
                  the amortised rollout_step_ms), and `speedup_vs_mujoco` (C run_s / MJX run_s)
    errors.png    training error (from the run's metrics.jsonl) and test joint position error
                  over outer iterations
    rollouts.gif  a few rollouts (in `execution.mode`); the green goal jumps at `switch_step`
"""

from __future__ import annotations

import json
import pathlib
import time

import numpy as np
from omegaconf import DictConfig

from cio_jax.checks import at_least, in_choices
from cio_jax.cli.common import hydra_entry, require, write_json
from cio_jax.config.build import load_run
from cio_jax.config.runtime import configure_jax
from cio_jax.joint import checkpoint as checkpoint_lib


def _curve_checkpoints(ckpt: pathlib.Path, count: int) -> list[pathlib.Path]:
    files = sorted((ckpt.parent / "checkpoints").glob(f"iter_*{checkpoint_lib.SUFFIX}"))
    if count <= 0 or not files:
        return []
    pick = np.unique(np.linspace(0, len(files) - 1, min(count, len(files))).round().astype(int))
    return [files[i] for i in pick]


def _plot(train_rows, curve, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax1 = plt.subplots(figsize=(6, 3.5))
    if train_rows:
        ax1.semilogy([r["iteration"] for r in train_rows], [r["train_error"] for r in train_rows],
                     color="tab:blue", label="training error ‖a − π(s)‖²")
    ax1.set_xlabel("outer iteration")
    ax1.set_ylabel("training error", color="tab:blue")
    ax2 = ax1.twinx()
    if curve:
        # log scale: an early checkpoint's errors can be an order of magnitude off (diverged rollouts are apart)
        err = [np.nan if c["joint_position_error"] is None else c["joint_position_error"] for c in curve]
        ax2.semilogy([c["iteration"] for c in curve], err, "o-",
                     color="tab:red", label="test joint position error")
    ax2.set_ylabel("test joint position error (rad)", color="tab:red")
    fig.legend(loc="upper center", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _training_tasks(setup, ecfg, state, success_radius: float, fall_ratio: float) -> dict:
    """The training segments executed by the policy, by replaying their own actions and by
    that replay through the feedback gains (`evaluate.training_task_check`), summarised."""
    from cio_jax.evaluation import evaluate

    check = evaluate.training_task_check(setup, ecfg, state)
    horizon = setup.config.horizon
    drift_steps = [k for k in (5, 10, 20, 40) if k <= horizon]
    median = evaluate.finite_median
    diverged = {name: ~np.isfinite(getattr(check, f"{name}_final_distance"))
                for name in ("policy", "replay", "feedback")}
    for name, bad in diverged.items():
        if bad.any():
            print(f"[cio-eval] warning: {name} executions of training segments {np.flatnonzero(bad).tolist()} "
                  "became non-finite (counted as failures; medians over the others)", flush=True)
    training_tasks = {
        "n": int(check.policy_final_distance.shape[0]),
        "trajectory_final_distance_median": median(check.trajectory_final_distance),
        "policy_final_distance_median": median(check.policy_final_distance),
        "replay_final_distance_median": median(check.replay_final_distance),
        "policy_success_rate": float(np.mean(check.policy_final_distance <= success_radius)),
        "policy_drift_median": {str(k): median(check.policy_drift[:, k]) for k in drift_steps},
        "replay_drift_median": {str(k): median(check.replay_drift[:, k]) for k in drift_steps},
        "feedback_final_distance_median": median(check.feedback_final_distance),
        "feedback_drift_median": {str(k): median(check.feedback_drift[:, k]) for k in drift_steps},
        "diverged": {name: int(bad.sum()) for name, bad in diverged.items()},
        "fall_rate": ({k: float(np.mean(v < fall_ratio)) for k, v in check.min_height_ratio.items()}
                      if setup.ch.spec.goal_space == "horizontal" else None),
    }
    m = {k: "—" if v is None else f"{v:.3f}" for k, v in training_tasks.items() if k.endswith("distance_median")}
    print(f"[cio-eval] training tasks: final distance median {m['policy_final_distance_median']} m "
          f"with the policy, {m['replay_final_distance_median']} m replaying the optimised "
          f"actions ({m['feedback_final_distance_median']} m with the feedback gains), "
          f"{m['trajectory_final_distance_median']} m for the trajectories; falls "
          f"{training_tasks['fall_rate']}", flush=True)
    return training_tasks


def _rollout_summary(rm, jpe, n_ref: int, step_ms: float, walker: bool, first_reached: float) -> dict:
    """eval.json's keys for one set of test rollouts (the top level: T = 1 execution;
    `hard_physics`: MuJoCo's mj_step)."""
    return {
        "success_rate": float(np.mean(rm.success)), "fall_rate": float(np.mean(rm.fell)) if walker else None,
        "root_force_ratio": float(np.nanmean(rm.root_force_ratio)),
        "joint_position_error": {"mean": float(np.nanmean(jpe)), "std": float(np.nanstd(jpe)), "n": n_ref},
        "step_ms": step_ms,
        "final_goal_distance": {"median": float(np.nanmedian(rm.final_goal_distance)),
                                "max": float(np.nanmax(rm.final_goal_distance))},
        "first_goal": {"distance_at_switch_median": float(np.nanmedian(rm.first_goal_distance)),
                       "reached_rate": first_reached},
        "rollouts": [{"final_goal_distance": float(d), "success": bool(s), "fell": bool(f),
                      "root_force_ratio": float(r), "min_height_ratio": float(h) if walker else None,
                      "first_goal_distance_at_switch": float(g)}
                     for d, s, f, r, h, g in zip(*rm)],
    }


def _hard_physics(setup, ecfg, state, cases, ref, n_ref: int, success_radius: float, fall_ratio: float) -> dict:
    """The same test rollouts in MuJoCo's hard physics (`hard_physics.rollouts`): eval.json's
    `hard_physics` (its root_force_ratio: the root force the policy's motion would have
    needed and did not get) and the rollouts themselves."""
    import time

    from cio_jax.evaluation import evaluate
    from cio_jax.execution import hard_physics

    ch, ocfg = setup.ch, setup.config
    t0 = time.perf_counter()
    ro, compile_s, run_s = hard_physics.timed_rollouts(ch, ocfg.policy, state.policy, cases.q_init, cases.goals,
                                                       cases.headings, ecfg.substeps, ocfg.n_memory)
    rollout_s = time.perf_counter() - t0
    rm = evaluate.rollout_metrics(ch, ro, cases, success_radius, fall_ratio)
    diverged = ro.info.diverged[:, -1]
    rm = rm._replace(success=rm.success & ~diverged)  # a rollout MuJoCo could not integrate failed
    jpe = evaluate.joint_position_error(ch, ro.q[:n_ref], ref.q)
    step_ms = hard_physics.step_time_ms(ch, ocfg.policy, state.policy, cases.q_init[0], cases.goals[0, 0],
                                        cases.headings[0, 0], ecfg.substeps, ocfg.n_memory)
    first_reached = float(np.mean(rm.first_goal_distance <= success_radius))
    walker = ch.spec.goal_space == "horizontal"
    summary = {"substeps": ecfg.substeps, **_rollout_summary(rm, jpe, n_ref, step_ms, walker, first_reached),
               "actuators_clipped": float(np.mean(ro.info.clipped)), "diverged_rate": float(np.mean(diverged)),
               "rollouts_s": rollout_s, "timing": _timing(compile_s, run_s, *np.shape(cases.goals)[:2])}
    print(f"[cio-eval] hard physics (MuJoCo mj_step, {ecfg.substeps} substeps): success "
          f"{summary['success_rate']:.2f}, falls {summary['fall_rate']}, joint position error "
          f"{summary['joint_position_error']['mean']:.4f} rad, root force it lacked {summary['root_force_ratio']:.3f} "
          f"m g, control step {step_ms:.2f} ms", flush=True)
    return {"summary": summary, "rollout": ro}


def _timing(compile_s: float, run_s: float, n_rollouts: int, steps: int) -> dict:
    """The rollouts' timing, compile apart: one control step of all of them, and per rollout."""
    return {"compile_s": compile_s, "run_s": run_s, "n_rollouts": n_rollouts, "steps": steps,
            "control_step_ms": 1e3 * run_s / steps, "rollout_step_ms": 1e3 * run_s / (steps * n_rollouts)}


def _mjx_physics(setup, ecfg, cases, state, ref, n_ref: int, success_radius: float, fall_ratio: float,
                 mujoco_run_s: float) -> dict:
    """The same test rollouts in MJX (`mjx_physics.timed_rollouts`, one jitted call for all):
    eval.json's `mjx`, with `hard_physics`' keys."""
    from cio_jax.evaluation import evaluate
    from cio_jax.execution import mjx_physics

    ch, ocfg = setup.ch, setup.config
    t0 = time.perf_counter()
    timed = mjx_physics.timed_rollouts(ch, ocfg.policy, state.policy, cases.q_init, cases.goals, cases.headings,
                                       ecfg.substeps, ocfg.n_memory)
    rollout_s = time.perf_counter() - t0
    ro = timed.rollout
    rm = evaluate.rollout_metrics(ch, ro, cases, success_radius, fall_ratio)
    diverged = ro.info.diverged[:, -1]
    rm = rm._replace(success=rm.success & ~diverged)
    jpe = evaluate.joint_position_error(ch, ro.q[:n_ref], ref.q)
    timing = _timing(timed.compile_s, timed.run_s, *np.shape(cases.goals)[:2])
    first_reached = float(np.mean(rm.first_goal_distance <= success_radius))
    walker = ch.spec.goal_space == "horizontal"
    summary = {"substeps": ecfg.substeps,
               **_rollout_summary(rm, jpe, n_ref, timing["rollout_step_ms"], walker, first_reached),
               "actuators_clipped": float(np.mean(ro.info.clipped)), "diverged_rate": float(np.mean(diverged)),
               "rollouts_s": rollout_s, "timing": timing, "speedup_vs_mujoco": mujoco_run_s / timed.run_s}
    print(f"[cio-eval] MJX hard physics ({ecfg.substeps} substeps): success {summary['success_rate']:.2f}, falls "
          f"{summary['fall_rate']}, joint position error {summary['joint_position_error']['mean']:.4f} rad; "
          f"{timing['n_rollouts']} rollouts in {timed.run_s:.2f} s (compile {timed.compile_s:.1f} s apart): "
          f"{timing['control_step_ms']:.1f} ms a control step of all, {summary['speedup_vs_mujoco']:.2f}× "
          f"MuJoCo C's {mujoco_run_s:.2f} s", flush=True)
    return {"summary": summary, "rollout": ro}


def run(cfg: DictConfig, out_dir: pathlib.Path) -> dict:
    configure_jax(cfg.x64, cfg.get("compilation_cache"))
    import jax

    from cio_jax.evaluation import evaluate
    from cio_jax.model import render

    require(cfg.checkpoint is not None, "checkpoint=<run dir>/checkpoint.msgpack is required")
    ckpt = pathlib.Path(str(cfg.checkpoint)).expanduser()
    require(ckpt.is_file(), f"checkpoint: no file {str(ckpt)!r}")
    at_least("n_rollouts", cfg.n_rollouts, 1)
    in_choices("render.format", cfg.render.format, ("gif", "mp4"))
    train_cfg, setup, ecfg, state, meta = load_run(ckpt, cfg.execution)
    ch, ocfg = setup.ch, setup.config
    template = state
    horizon = ocfg.horizon
    steps = int(cfg.steps) if cfg.steps is not None else 2 * horizon + horizon // 2
    switch = int(cfg.switch_step) if cfg.switch_step is not None else horizon
    try:
        cases = evaluate.make_test_cases(ch, jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 7919), cfg.n_rollouts,
                                         steps, switch, train_cfg.distance, train_cfg.max_heading_offset_deg,
                                         cfg.joint_noise)
    except ValueError as e:
        raise SystemExit(f"config error: {e}") from None
    print(f"[cio-eval] {ch.name}: {cfg.n_rollouts} test rollouts of {steps} steps, goal jumps at step {switch}; "
          f"checkpoint {ckpt} (outer iteration {int(state.iteration)})", flush=True)
    rollout = evaluate.rollout_function(ch, ocfg.policy, ecfg, ocfg.n_memory)
    t0 = time.perf_counter()
    ro = rollout(state.policy, setup.weights, cases.q_init, cases.goals, cases.headings)
    jax.block_until_ready(ro)
    rollout_s = time.perf_counter() - t0
    rm = evaluate.rollout_metrics(ch, ro, cases, cfg.success_radius, cfg.fall_ratio)
    bad = evaluate.diverged(ch, ro.q)
    if bad.any():
        print(f"[cio-eval] warning: rollouts {np.flatnonzero(bad).tolist()} diverged (non-finite, or a speed "
              f"above {evaluate.MAX_SPEED:g})", flush=True)
    step_ms = evaluate.step_time_ms(ch, ocfg.policy, ecfg, setup.weights, state.policy, cases.q_init[0],
                                    cases.goals[0, 0], cases.headings[0, 0], ocfg.n_memory)
    first_reached = float(np.mean(rm.first_goal_distance <= cfg.success_radius))
    print(f"[cio-eval] success {np.mean(rm.success):.2f}, first goal reached by the jump "
          f"{first_reached:.2f}, falls {np.mean(rm.fell):.2f} (walkers only), "
          f"root force ratio {np.nanmean(rm.root_force_ratio):.4f}, control step {step_ms:.2f} ms", flush=True)

    n_ref = min(int(cfg.n_reference), cfg.n_rollouts)
    ref_iters = int(cfg.reference_iterations if cfg.reference_iterations is not None else train_cfg.iterations)
    first = evaluate.TestCases(cases.q_init[:n_ref], cases.goals[:n_ref, :horizon], cases.headings[:n_ref, :horizon], switch)
    print(f"[cio-eval] reference: CIO of {n_ref} test starts to their first goal ({ref_iters} iterations)...", flush=True)
    t1 = time.perf_counter()
    cache = cfg.get("reference_cache")
    ref, reference_cached = evaluate.cached_reference_trajectories(
        cache, ch, first, horizon, ref_iters, setup.weights, setup.config.continuation_start,
        setup.config.continuation_ramp)
    jax.block_until_ready(ref)
    reference_s = time.perf_counter() - t1
    if reference_cached:
        print(f"[cio-eval] reference: loaded from the cache {cache}", flush=True)
    jpe = evaluate.joint_position_error(ch, ro.q[:n_ref], ref.q)
    # the same error of a character that holds its start pose: the level a policy must beat
    still = evaluate.joint_position_error(ch, np.repeat(np.asarray(first.q_init)[:, None], ref.q.shape[1], 1), ref.q)

    curve = []
    for path in _curve_checkpoints(ckpt, int(cfg.curve_checkpoints)):
        st, m = checkpoint_lib.load(path, template)
        # the test cases' own shapes (the compiled rollout); the error reads the first n_ref, first T steps
        r = rollout(st.policy, setup.weights, cases.q_init, cases.goals, cases.headings)
        e = evaluate.joint_position_error(ch, r.q[:n_ref], ref.q)
        blown = evaluate.diverged(ch, r.q[:n_ref])
        mean = float(np.nanmean(e[~blown])) if (~blown).any() else None
        curve.append({"iteration": int(m["iteration"]), "joint_position_error": mean,
                      "diverged_rollouts": int(blown.sum()), "checkpoint": str(path)})
        apart = f" ({int(blown.sum())} of {n_ref} rollouts diverged, counted apart)" if blown.any() else ""
        print(f"[cio-eval] test error at outer iteration {m['iteration']}: "
              f"{'none' if mean is None else f'{mean:.4f} rad'}{apart}", flush=True)

    training_tasks = None
    if cfg.training_tasks:
        training_tasks = _training_tasks(setup, ecfg, state, cfg.success_radius, cfg.fall_ratio)

    walker = ch.spec.goal_space == "horizontal"
    train_rows = []
    metrics_path = ckpt.parent / "metrics.jsonl"
    if metrics_path.exists():
        train_rows = [json.loads(line) for line in metrics_path.read_text().splitlines() if line]
    _plot(train_rows, curve, out_dir / "errors.png")

    result = {
        "checkpoint": str(ckpt), "character": ch.name, "ablation": train_cfg.get("ablation_name", "full"),
        "iteration": int(state.iteration), "seed": cfg.seed,
        "n_rollouts": cfg.n_rollouts, "steps": steps, "switch_step": switch,
        **_rollout_summary(rm, jpe, n_ref, step_ms, walker, first_reached), "diverged_rate": float(np.mean(bad)),
        "joint_position_error_hold_still": {"mean": float(np.mean(still)), "std": float(np.std(still))},
        "train_error": train_rows[-1]["train_error"] if train_rows else None,
        "test_error_curve": curve,
        "training_tasks": training_tasks,
        "timing": {"rollouts_s": rollout_s, "reference_s": reference_s, "reference_cached": reference_cached},
        "train_time_s": meta.get("train_s"),
    }
    hard = _hard_physics(setup, ecfg, state, cases, ref, n_ref, cfg.success_radius, cfg.fall_ratio)
    result["hard_physics"] = hard["summary"]
    mjx_run = None
    if ecfg.mode == "mjx":
        mjx_run = _mjx_physics(setup, ecfg, cases, state, ref, n_ref, cfg.success_radius, cfg.fall_ratio,
                               hard["summary"]["timing"]["run_s"])
        result["mjx"] = mjx_run["summary"]
    write_json(out_dir / "eval.json", result)
    if cfg.render.n_rollouts > 0:
        k = min(cfg.render.n_rollouts, cfg.n_rollouts)
        goals = np.concatenate([np.asarray(cases.goals[:k, :1]), np.asarray(cases.goals[:k])], axis=1)
        # the video shows execution.mode
        shown = {"mujoco": hard["rollout"].q, "mjx": mjx_run["rollout"].q if mjx_run else None}.get(ecfg.mode, ro.q)
        frames = render.render_trajectories(ch, np.asarray(shown[:k]), goals, k, cfg.render.width, cfg.render.height)
        video = render.save_video(frames, str(out_dir / f"rollouts.{cfg.render.format}"), fps=1.0 / ch.dt)
        print(f"[cio-eval] video: {video}", flush=True)
    print(f"[cio-eval] joint position error {result['joint_position_error']['mean']:.4f} ± "
          f"{result['joint_position_error']['std']:.4f} rad (holding the start pose: {np.mean(still):.4f}); "
          f"eval: {out_dir / 'eval.json'}", flush=True)
    return result


main = hydra_entry("eval", run)


if __name__ == "__main__":
    main()
