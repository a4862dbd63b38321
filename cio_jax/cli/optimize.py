"""`cio-optimize experiment=<name>`: optimise N tasks of one character, batched.

Writes into the Hydra run dir: metrics.json (per-task metrics, summary, timing),
progress.jsonl (one line per logged iteration), trajectories.npz and a video (GIF/mp4) of
a few optimised trajectories with their goals marked.
"""

from __future__ import annotations

import json
import pathlib
import time

import numpy as np
from omegaconf import DictConfig, OmegaConf

from cio_jax.checks import at_least, in_choices, positive
from cio_jax.cli.common import hydra_entry, write_json
from cio_jax.config.build import build_weights, character_spec
from cio_jax.config.runtime import configure_jax


def run(cfg: DictConfig, out_dir: pathlib.Path) -> dict:
    configure_jax(cfg.x64, cfg.get("compilation_cache"))
    import jax
    import jax.numpy as jnp

    from cio_jax import exported
    from cio_jax.cio import metrics, problem, restarts
    from cio_jax.cio import tasks as tasks_mod
    from cio_jax.model import render
    from cio_jax.model.character import load_character

    at_least("n_tasks", cfg.n_tasks, 1)
    at_least("horizon", cfg.horizon, 2)
    at_least("iterations", cfg.iterations, 1)
    at_least("restarts", cfg.restarts, 0)
    at_least("restart_iterations", cfg.restart_iterations, 1)
    positive("distance", cfg.distance)  # the goals' distance: finite (a NaN goal fails here, not in XLA)
    in_choices("render.format", cfg.render.format, ("gif", "mp4"))
    try:
        ch = load_character(character_spec(cfg), cfg.timestep)
    except ValueError as e:
        raise SystemExit(f"config error: {e}") from None
    for note in ch.notes:
        print(f"[cio-optimize] note: {note}", flush=True)
    weights = build_weights(cfg.weights)
    task_data = tasks_mod.sample_tasks(ch, jax.random.PRNGKey(cfg.seed), cfg.n_tasks, cfg.distance,
                                       cfg.max_heading_offset_deg)
    prob = problem.make_problem(ch, cfg.horizon)
    # the traced program is kept beside the compilation cache: a warm run skips tracing (cio_jax/exported.py)
    export_key = f"{exported.character_key(ch)}|horizon={cfg.horizon}" if cfg.export else None
    _, step = problem.compiled_steps(prob, export_key)
    x0 = problem.initial_trajectories(ch, task_data, cfg.horizon)
    dtype = task_data.goal.dtype
    scalar = jnp.asarray(1.0, dtype)

    print(f"[cio-optimize] {ch.name}: N={cfg.n_tasks} tasks, T={cfg.horizon} steps of {ch.dt * 1e3:.0f} ms, "
          f"{cfg.iterations} iterations; compiling...", flush=True)
    t0 = time.perf_counter()
    step.lower(problem.initial_state(x0, cfg.mu0, dtype), task_data, weights, scalar).compile()
    compile_s = time.perf_counter() - t0
    print(f"[cio-optimize] compiled in {compile_s:.1f} s", flush=True)

    progress = (out_dir / "progress.jsonl").open("w")
    t_start = time.perf_counter()

    def log(k, state, scale):
        if k % cfg.log_every and k != cfg.iterations - 1:
            return
        jax.block_until_ready(state.cost)
        cost = np.asarray(state.cost)
        row = {"iteration": k + 1, "elapsed_s": time.perf_counter() - t_start, "physics_scale": scale,
               "cost_mean": float(cost.mean()), "cost_max": float(cost.max()),
               "accepted_fraction": float(np.mean(np.asarray(state.accepted))),
               "mu_median": float(np.median(np.asarray(state.mu)))}
        progress.write(json.dumps(row) + "\n")
        progress.flush()
        print(f"[cio-optimize] it {k + 1:4d}/{cfg.iterations}  cost mean {row['cost_mean']:10.3f} "
              f"max {row['cost_max']:10.3f}  physics x{scale:.3g}  accepted {row['accepted_fraction']:.2f}  "
              f"{row['elapsed_s']:.1f} s", flush=True)

    try:
        state = problem.optimize_tasks(prob, ch, task_data, weights, cfg.iterations,
                                       cfg.continuation.start, cfg.continuation.ramp_iterations,
                                       cfg.mu0, x0=x0, callback=log, export_key=export_key)
    except FloatingPointError as e:
        raise SystemExit(f"[cio-optimize] stopped: {e}") from None
    jax.block_until_ready(state.x)
    criteria = {k: (tuple(v) if not isinstance(v, (int, float)) else v)
                for k, v in OmegaConf.to_container(cfg.criteria).items()}

    def log_restart(k, state, scale):
        if (k + 1) % cfg.log_every == 0 or k == cfg.restart_iterations - 1:
            print(f"[cio-optimize] restart it {k + 1:4d}/{cfg.restart_iterations}  cost mean "
                  f"{float(np.asarray(state.cost).mean()):10.3f}  {time.perf_counter() - t_start:.1f} s", flush=True)

    def log_round(round_, stuck, report):
        if report is None:
            print(f"[cio-optimize] restart {round_}: {int(stuck.sum())} of {stuck.size} tasks fail the criteria",
                  flush=True)
            return
        print(f"[cio-optimize] restart {round_}: tasks {report['restarted']} from the trajectories of "
              f"{report['donors']}, {cfg.restart_iterations} iterations; lower cost: {report['improved']} "
              f"({time.perf_counter() - t_start:.1f} s)", flush=True)

    try:
        state, per_task, restart_log = restarts.restart_rounds(
            prob, ch, task_data, weights, state, criteria, cfg.restarts, cfg.restart_iterations, cfg.mu0,
            callback=log_restart, on_round=log_round, export_key=export_key)
    except FloatingPointError as e:
        raise SystemExit(f"[cio-optimize] stopped {e}") from None
    solve_s = time.perf_counter() - t_start
    progress.close()

    np.savez(out_dir / "trajectories.npz", q=np.asarray(state.x.q), f=np.asarray(state.x.f),
             r=np.asarray(state.x.r), goal=np.asarray(task_data.goal), heading=np.asarray(task_data.heading),
             q_init=np.asarray(task_data.q_init), cost=np.asarray(state.cost), dt=ch.dt)
    for i, m in enumerate(per_task):
        m["task"] = i
        m["cost"] = float(np.asarray(state.cost)[i])
        m["passes"] = metrics.passes(m, criteria)
    result = {
        "character": ch.name,
        "n_tasks": cfg.n_tasks,
        "horizon": cfg.horizon,
        "dt": ch.dt,
        "seed": cfg.seed,
        "tasks": per_task,
        "summary": metrics.summarize(per_task, criteria),
        "restarts": restart_log,
        "timing": {"compile_s": compile_s, "solve_s": solve_s, "iterations": cfg.iterations,
                   "iteration_s": solve_s / cfg.iterations},
    }
    write_json(out_dir / "metrics.json", result)
    if cfg.render.n_tasks > 0:
        frames = render.render_trajectories(ch, state.x.q, task_data.goal, cfg.render.n_tasks,
                                            cfg.render.width, cfg.render.height, forces=state.x.f)
        video = render.save_video(frames, str(out_dir / f"{ch.name}.{cfg.render.format}"), fps=1.0 / ch.dt)
        print(f"[cio-optimize] video: {video}")
    s = result["summary"]
    gait = "".join(f"{label}: tasks {s[key]}; " for key, label in
                   (("one_footed_tasks", "on one foot"), ("not_stepping_tasks", "not stepping"),
                    ("fallen_tasks", "fallen")) if s[key])
    print(f"[cio-optimize] {s.get('n_pass', '-')} / {cfg.n_tasks} tasks pass the criteria; {gait}"
          f"goal distance median {s['goal_distance']['median']:.3f} m; "
          f"root force ratio median {s['root_force_ratio']['median']:.4f}; metrics: {out_dir / 'metrics.json'}")
    return result


main = hydra_entry("optimize", run)


if __name__ == "__main__":
    main()
