"""`cio-train experiment=<name>`: learn a policy with the joint method.

Writes into the Hydra run dir:
    metrics.jsonl          one line per outer step (costs, train error, gains, time)
    checkpoint.msgpack     the latest TrainState (+ the resolved config); the final one at the end
                           (with `outer.family_stages`, also once the family is solved, before step 1)
    checkpoints/iter_XXXXXX.msgpack   every `checkpoint_every` steps (cio-eval's test-error curve)
    train_summary.json     compile_s, train_s, iterations, final errors, `imitation` (its stages)
    training.png           training curves
    imitation.jsonl        with `imitation.epochs` > 0, one line per stage of the last phase (the
                           policy fitted to re-planning's executions: execution/imitation.py)
    imitation_expert.npz   re-planning's executions of the training segments (a resumed run reads them)
    imitation_kicked.npz   with `imitation.kicked` > 0, its executions from kicked starts (likewise)
`resume=true` continues from <run dir>/checkpoint.msgpack; with the same seed the result is
identical to an uninterrupted run (the noise of step k is drawn from fold_in(seed, k)).
"""

from __future__ import annotations

import json
import pathlib
import time

from omegaconf import DictConfig, OmegaConf

from cio_jax.cli.common import hydra_entry, require, write_json
from cio_jax.config.build import build_setup, imitation_config
from cio_jax.config.runtime import configure_jax


def _plot(rows, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [r["iteration"] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].semilogy(it, [r["train_error"] for r in rows], label="train error ‖a − π(s)‖²")
    ax[0].semilogy(it, [max(r["coupling_cost_mean"], 1e-12) for r in rows], label="coupling cost (mean)")
    ax[0].set_xlabel("outer iteration")
    ax[0].legend(fontsize=8)
    ax[1].semilogy(it, [r["cio_cost_mean"] for r in rows], label="CIO cost (mean)")
    ax[1].set_xlabel("outer iteration")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _cached_rollouts(path: pathlib.Path, what: str, doing: str, compute, settings: dict | None = None):
    """Rollouts read from `path` when it holds ones of the same `settings` (arrays saved
    beside them: a resumed run), else `compute()`d (announced as `doing`) and written there
    with the settings."""
    import numpy as np

    from cio_jax.execution import imitation

    settings = settings or {}
    if path.is_file():
        saved = dict(np.load(path))
        if all(k in saved and np.array_equal(saved[k], v) for k, v in settings.items()):
            print(f"[cio-train] imitation: {what} from {path}", flush=True)
            return imitation.load_rollouts(path)
        print(f"[cio-train] imitation: {path} was written with other settings: re-planning again", flush=True)
    t0 = time.perf_counter()
    print(f"[cio-train] imitation: {doing} (compiling)...", flush=True)
    rollouts = compute()
    np.savez(path, **rollouts._asdict(), **settings)
    print(f"[cio-train] imitation: {int(rollouts.kept.sum())} of {rollouts.kept.size} labels kept, "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    return rollouts


def _imitate(setup, ecfg, state, config, seed: int, out_dir: pathlib.Path) -> tuple[object, list[dict]]:
    """The last phase (`imitation.epochs` > 0): the policy fitted to re-planning's
    executions of the training segments, then coupled DAgger rounds; one line per stage."""
    import jax
    import numpy as np

    from cio_jax.evaluation import evaluate
    from cio_jax.execution import imitation
    from cio_jax.joint import regression

    ch = setup.ch
    t0 = time.perf_counter()
    segments = imitation.Segments(setup, state, ecfg, config)
    n = segments.own_cost.shape[0]
    # the executions' starts: a cache of executions from other starts (before 2026-12-25,
    # X̄'s first poses instead of the tasks' own) is not this run's data
    starts = np.asarray(segments.params.cost.task.q_init)
    expert = _cached_rollouts(
        out_dir / "imitation_expert.npz", "re-planning's executions",
        f"re-planning acts on the {n} training segments ({config.iterations} LM iterations a control step)",
        segments.rollouts, {"iterations": np.asarray(config.iterations), "starts": starts})
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 3)
    sizes = imitation.kick_sizes(config)
    kicked = None if not config.kicked else _cached_rollouts(
        out_dir / "imitation_kicked.npz", "re-planning's kicked executions",
        f"re-planning acts from {config.kicked} starts per segment kicked by "
        f"{', '.join(f'{v:g}' for v in sorted(set(sizes)))} m/s",
        lambda: segments.kicked_rollouts(imitation.kicks_key(key)),
        {"iterations": np.asarray(config.iterations), "starts": starts,
         "kicks": np.asarray(imitation.random_kicks(imitation.kicks_key(key), sizes, config.kicked, n, segments.x.q.dtype))})
    walker = ch.spec.goal_space == "horizontal"
    rows = []
    log = (out_dir / "imitation.jsonl").open("w")

    def on_stage(stage: imitation.Stage):
        roots = evaluate.root_positions(ch, stage.q)
        final = evaluate.goal_distance(ch, roots[:, -1], segments.params.cost.task.goal)
        row = {"stage": stage.name, "within_0.2m": float(np.mean(final <= 0.2)),
               "final_distance_median": float(np.median(final)),
               "fall_rate": float(np.mean(evaluate.fell(ch, roots))) if walker else None,
               "labels_kept": stage.labels_kept, "samples": stage.n_samples,
               "train_error": None if np.isnan(stage.train_error) else stage.train_error,
               "elapsed_s": time.perf_counter() - t0}
        rows.append(row)
        log.write(json.dumps(row) + "\n")
        log.flush()
        falls = f", falls {row['fall_rate']:.2f}" if walker else ""
        fitted = "" if row["train_error"] is None else f"; then fitted on {stage.n_samples} samples, " \
            f"train err {stage.train_error:.4f}"
        print(f"[cio-train] imitation, {stage.name}: {int(np.sum(final <= 0.2))}/{n} within 0.2 m of the goal "
              f"(median {row['final_distance_median']:.3f} m){falls}{fitted}  {row['elapsed_s']:.0f} s", flush=True)

    try:
        pol = imitation.imitate(segments, state.policy, key, expert, on_stage, kicked)
    finally:
        log.close()
    opt_state = regression.optimizer(setup.config.regression).init(pol.net)
    return state._replace(policy=pol, opt_state=opt_state), rows


def run(cfg: DictConfig, out_dir: pathlib.Path) -> dict:
    configure_jax(cfg.x64, cfg.get("compilation_cache"))
    import jax

    from cio_jax.joint import checkpoint, outer, training

    setup, ecfg = build_setup(cfg)
    imitation = imitation_config(cfg)
    ckpt_path = out_dir / f"checkpoint{checkpoint.SUFFIX}"
    metrics_path = out_dir / "metrics.jsonl"
    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved["start_pose"] = setup.ch.spec.start_pose  # and its start pose (cio-eval, cio-play rebuild it)
    train_s_before = 0.0
    imitated = None  # the stages of the last phase, once it has run
    if cfg.resume and ckpt_path.is_file():
        template = outer.init_state(setup, jax.random.PRNGKey(0))
        state, meta = checkpoint.load(ckpt_path, template)
        train_s_before = float(meta.get("train_s", 0.0))
        imitated = meta.get("imitation")
        done = int(state.iteration)
        rows = [json.loads(line) for line in metrics_path.read_text().splitlines()] if metrics_path.exists() else []
        rows = [r for r in rows if r["iteration"] <= done]
        metrics_path.write_text("".join(json.dumps(r) + "\n" for r in rows))
        print(f"[cio-train] resuming {ckpt_path} at outer iteration {done}", flush=True)
    else:
        require(not cfg.resume or not metrics_path.exists(),
                f"resume=true but {ckpt_path} is missing while {metrics_path} exists")
        state = outer.init_state(setup, jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 2))
        rows = []
        metrics_path.write_text("")
        if setup.config.family_stages:
            from cio_jax.joint import family

            t0 = time.perf_counter()
            print(f"[cio-train] the segments' first trajectories as one family ({setup.config.family_stages} "
                  f"goal turns of {setup.config.family_iterations} LM iterations; compiling)...", flush=True)
            state = state._replace(x=family.family_trajectories(setup, state.x, log=lambda m: print(m, flush=True)))
            train_s_before = time.perf_counter() - t0
            checkpoint.save(ckpt_path, state, {"config": resolved, "iteration": 0, "train_s": train_s_before})
    n = setup.segments.parent.shape[0]
    ds, da = setup.sizes
    for note in setup.ch.notes:
        print(f"[cio-train] note: {note}", flush=True)
    print(f"[cio-train] {setup.ch.name}: N={n} segments ({cfg.n_trials} trials x {1 + cfg.n_branches}), "
          f"T={cfg.horizon}, policy {cfg.policy.layers}x{cfg.policy.hidden} ({ds} -> {da}), "
          f"ablation {cfg.get('ablation_name', 'full')}; compiling the outer step...", flush=True)
    t0 = time.perf_counter()
    step = outer.compiled_outer_step(setup).lower(state, outer.iteration_key(cfg.seed, 0)).compile()
    compile_s = time.perf_counter() - t0
    print(f"[cio-train] compiled in {compile_s:.1f} s", flush=True)

    t_start = time.perf_counter()
    log = metrics_path.open("a")

    def save(st, path):
        meta = {"config": resolved, "iteration": int(st.iteration),
                "train_s": train_s_before + time.perf_counter() - t_start}
        checkpoint.save(path, st, meta if imitated is None else {**meta, "imitation": imitated})

    def on_step(st, row):
        row["elapsed_s"] = train_s_before + time.perf_counter() - t_start
        rows.append(row)
        log.write(json.dumps(row) + "\n")
        log.flush()
        k = row["iteration"]
        if k % cfg.log_every == 0 or k == cfg.outer_iterations:
            print(f"[cio-train] {k:5d}/{cfg.outer_iterations}  cost {row['cost_mean']:9.3f}  "
                  f"CIO {row['cio_cost_mean']:9.3f}  coupling {row['coupling_cost_mean']:8.4f}  "
                  f"train err {row['train_error']:.4f}  alpha {row['alpha']:g}  {row['step_s']:.2f} s/step  "
                  f"{row['elapsed_s']:.0f} s", flush=True)
        if k % cfg.checkpoint_every == 0 or k == cfg.outer_iterations:
            save(st, ckpt_path)
            save(st, out_dir / "checkpoints" / f"iter_{k:06d}{checkpoint.SUFFIX}")

    try:
        state = training.train(step, state, cfg.seed, cfg.outer_iterations, on_step)
    except FloatingPointError as e:
        raise SystemExit(f"[cio-train] stopped: {e}") from None
    finally:
        log.close()
    save(state, ckpt_path)
    if imitation.epochs and imitated is None:
        try:
            state, imitated = _imitate(setup, ecfg, state, imitation, cfg.seed, out_dir)
        except FloatingPointError as e:
            raise SystemExit(f"[cio-train] stopped: {e}") from None
        save(state, ckpt_path)
    elif imitated is not None:
        print("[cio-train] imitation: done before the resume (its policy is the checkpoint's)", flush=True)
    train_s = train_s_before + time.perf_counter() - t_start
    summary = {
        "character": setup.ch.name, "ablation": cfg.get("ablation_name", "full"), "seed": cfg.seed,
        "n_segments": n, "outer_iterations": cfg.outer_iterations, "compile_s": compile_s,
        "train_s": train_s, "total_s": compile_s + train_s, "checkpoint": str(ckpt_path),
        "final": rows[-1] if rows else None, "imitation": imitated,
    }
    write_json(out_dir / "train_summary.json", summary)
    if rows:
        _plot(rows, out_dir / "training.png")
    print(f"[cio-train] done: {cfg.outer_iterations} outer steps in {train_s:.0f} s (+{compile_s:.0f} s compile); "
          f"final checkpoint {ckpt_path}", flush=True)
    return summary


main = hydra_entry("train", run)


if __name__ == "__main__":
    main()
