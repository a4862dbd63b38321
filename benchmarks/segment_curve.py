"""Held-out control against the number of training segments (issue 17's scaling curve).

For each `--trials` k, trains `cio-train experiment=<name> n_trials=k` with every other
setting at the experiment's default (plus `--set` overrides, the same for every point), so
N = k (1 + n_branches) segments, then evaluates it with `cio-eval seed=1 n_rollouts=50`
(goal 1 m away, jumping once mid-way, the policy alone in the loop). One JSON line per
point goes to `<out>/curve.jsonl`; `<out>/curve.png` plots held-out success, the median
final and first-goal distances and the training tasks' success against N, and
`<out>/curve.md` holds the table.

Each point is a pair of subprocesses run one after the other (time them alone: the
machine has 2 cores). A point whose point.json exists is read, not rerun; a killed training
run resumes from its checkpoint (`resume=true`), so the whole sweep can be restarted with
the same command. Peak memory is the training processes' maximum resident set and the wall
times theirs (`/usr/bin/time -v`, read back from each point's logs); the median seconds of a
plain-CIO step and of a joint step come from each run's metrics.jsonl.

    python benchmarks/segment_curve.py --experiment swimmer --trials 8 16 32 --out runs/curve_swimmer

`--runs` tabulates and plots finished cio-train runs instead (each folder with its cio-eval in
eval/), against their trials from rest:

    python benchmarks/segment_curve.py --runs runs/imit_swimmer_t32 runs/imit_swimmer_t64 --out runs/curve_trials
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
import statistics
import subprocess
import sys

BIN = pathlib.Path(sys.executable).parent


def _run(cmd: list[str], log: pathlib.Path) -> None:
    """Run `cmd` under `/usr/bin/time -v`, stdout+stderr appended to `log`."""
    with log.open("a") as f:
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        proc = subprocess.run(["/usr/bin/time", "-v", *cmd], stdout=f, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise SystemExit(f"failed ({proc.returncode}): {' '.join(cmd)}; see {log}")


def _resources(log: pathlib.Path) -> tuple[list[float], float]:
    """(wall seconds of every process `log` records, the largest peak RSS in GiB)."""
    text = log.read_text() if log.is_file() else ""
    walls = []
    for clock in re.findall(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", text):
        parts = [float(v) for v in clock.split(":")]
        walls.append(sum(v * 60 ** i for i, v in enumerate(reversed(parts))))
    rss = [int(v) for v in re.findall(r"Maximum resident set size \(kbytes\): (\d+)", text)]
    return walls, max(rss) / 2**20 if rss else float("nan")


def _step_times(train_dir: pathlib.Path) -> dict:
    """Median seconds of a plain-CIO outer step (coupling off) and of a joint step (coupling
    on), from the run's metrics.jsonl: the per-step cost apart from compile and pauses."""
    rows = [json.loads(line) for line in (train_dir / "metrics.jsonl").read_text().splitlines() if line]

    def median(v):
        return statistics.median(v) if v else None

    return {"warmup_step_s_median": median([r["step_s"] for r in rows if r["alpha"] == 0.0]),
            "joint_step_s_median": median([r["step_s"] for r in rows if r["alpha"] > 0.0])}


def run_row(experiment: str, k: int, overrides: list[str], train_dir: pathlib.Path, eval_dir: pathlib.Path,
            train_log: pathlib.Path | None = None, eval_log: pathlib.Path | None = None) -> dict:
    """One point of the curve from a finished run (its train_summary.json) and its cio-eval
    (eval.json); wall times and memory from the `/usr/bin/time -v` logs where given. The
    train error is the imitation phase's last fit where the run had one."""
    train_walls, rss_train = _resources(train_log) if train_log else ([], float("nan"))
    eval_walls, _ = _resources(eval_log) if eval_log else ([], float("nan"))
    summary = json.loads((train_dir / "train_summary.json").read_text())
    ev = json.loads((eval_dir / "eval.json").read_text())
    tt = ev.get("training_tasks") or {}
    fits = [r["train_error"] for r in summary.get("imitation") or [] if r.get("train_error") is not None]
    return {
        "experiment": experiment, "n_trials": k, "n_segments": summary["n_segments"],
        "overrides": overrides, "outer_iterations": summary["outer_iterations"],
        "compile_s": summary["compile_s"], "train_s": summary["train_s"], "total_s": summary["total_s"],
        "train_wall_s": sum(train_walls), "train_processes": len(train_walls),
        "eval_wall_s": eval_walls[-1] if eval_walls else float("nan"),
        "train_peak_rss_gib": rss_train,
        "train_error": fits[-1] if fits else summary["final"].get("train_error"),
        "success_rate": ev["success_rate"], "fall_rate": ev["fall_rate"],
        "joint_position_error": ev["joint_position_error"],
        "joint_position_error_hold_still": ev.get("joint_position_error_hold_still"),
        "final_goal_distance_median": ev["final_goal_distance"]["median"],
        "first_goal_distance_at_switch_median": ev["first_goal"]["distance_at_switch_median"],
        "first_goal_reached_rate": ev["first_goal"]["reached_rate"],
        "root_force_ratio": ev["root_force_ratio"], "step_ms": ev["step_ms"],
        "training_tasks_policy_success_rate": tt.get("policy_success_rate"),
        "training_tasks_policy_final_distance_median": tt.get("policy_final_distance_median"),
        **_step_times(train_dir),
    }


def point(args, k: int) -> dict:
    run = pathlib.Path(args.out) / f"trials_{k:04d}"
    train_dir, eval_dir = run / "train", run / "eval"
    run.mkdir(parents=True, exist_ok=True)
    row_path = run / "point.json"
    if row_path.is_file():
        return {**_step_times(train_dir), **json.loads(row_path.read_text())}
    overrides = [f"experiment={args.experiment}", f"n_trials={k}", *args.set]
    if not (train_dir / "train_summary.json").is_file():
        resume = ["resume=true"] if (train_dir / "checkpoint.msgpack").is_file() else []
        print(f"[curve] training n_trials={k} -> {train_dir}", flush=True)
        _run([str(BIN / "cio-train"), *overrides, *resume, f"hydra.run.dir={train_dir}"], run / "train.log")
    print(f"[curve] evaluating n_trials={k} -> {eval_dir}", flush=True)
    _run([str(BIN / "cio-eval"), f"checkpoint={train_dir / 'checkpoint.msgpack'}", "seed=1",
          f"n_rollouts={args.rollouts}", f"hydra.run.dir={eval_dir}"], run / "eval.log")
    row = run_row(args.experiment, k, args.set, train_dir, eval_dir, run / "train.log", run / "eval.log")
    row_path.write_text(json.dumps(row, indent=1))
    return row


def plot(rows: list[dict], path: pathlib.Path, title: str, x: str = "n_segments") -> None:
    """Against N (`x="n_segments"`) or the trials from rest (`x="n_trials"`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r[x] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.4))
    ax[0].plot(n, [r["success_rate"] for r in rows], "o-", label="held-out success (≤ 0.2 m)")
    ax[0].plot(n, [r["first_goal_reached_rate"] for r in rows], "s--", label="held-out first goal reached")
    ax[0].plot(n, [r["training_tasks_policy_success_rate"] or 0 for r in rows], "^:", label="training tasks, policy")
    if rows[0]["fall_rate"] is not None:
        ax[0].plot(n, [r["fall_rate"] for r in rows], "x-", label="held-out fall rate")
    ax[0].set_ylim(-0.03, 1.03)
    ax[0].set_ylabel("fraction of rollouts")
    ax[1].plot(n, [r["final_goal_distance_median"] for r in rows], "o-", label="final goal distance (median)")
    ax[1].plot(n, [r["first_goal_distance_at_switch_median"] for r in rows], "s--",
               label="first goal distance at the jump (median)")
    ax[1].axhline(1.0, color="0.6", lw=0.8)
    ax[1].set_ylabel("m (start: 1 m)")
    jpe = [r["joint_position_error"] for r in rows]
    ax[2].errorbar(n, [j["mean"] for j in jpe], yerr=[j["std"] for j in jpe], fmt="o-", capsize=3,
                   label="joint position error vs CIO")
    hold = rows[0].get("joint_position_error_hold_still")
    if hold:
        ax[2].axhline(hold["mean"], color="0.5", ls="--", lw=1, label="holding the start pose")
    ax[2].set_ylabel("rad (RMS, first T steps)")
    ax[2].set_ylim(bottom=0)
    for a in ax:
        a.set_xscale("log", base=2)
        a.set_xticks(n, [str(v) for v in n])
        a.set_xlabel("training segments N" if x == "n_segments" else "trials from rest")
        a.legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(rows: list[dict]) -> str:
    """The curve as a markdown table (docs/experiments.md §17)."""
    head = ("| segments (trials) | held-out success | fall rate | final distance, median (m) | first goal at "
            "the jump (m) | joint pos. error (rad) | training tasks: policy success / final distance (m) | "
            "train error | compile + training (s) | step: plain CIO / joint (s, median) | peak memory (GiB) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        jpe = r["joint_position_error"]
        fall = "—" if r["fall_rate"] is None else f"{r['fall_rate']:.2f}"
        lines.append(
            f"| {r['n_segments']} ({r['n_trials']}) | {r['success_rate']:.2f} | {fall} | "
            f"{r['final_goal_distance_median']:.2f} | {r['first_goal_distance_at_switch_median']:.2f} | "
            f"{jpe['mean']:.3f} ± {jpe['std']:.3f} | {r['training_tasks_policy_success_rate']:.2f} / "
            f"{r['training_tasks_policy_final_distance_median']:.2f} | {r['train_error']:.3f} | "
            f"{r['compile_s']:.0f} + {r['train_s']:.0f} | {r['warmup_step_s_median']:.2f} / "
            f"{r['joint_step_s_median']:.2f} | {r['train_peak_rss_gib']:.1f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--experiment", default="swimmer")
    ap.add_argument("--trials", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--set", nargs="*", default=[], help="cio-train overrides shared by every point")
    ap.add_argument("--rollouts", type=int, default=50)
    ap.add_argument("--out", default=None, help="default: runs/curve_<experiment>")
    ap.add_argument("--runs", nargs="*", default=None,
                    help="finished cio-train run folders, each with its cio-eval in eval/: tabulate and plot "
                         "them against their trials from rest instead of training")
    args = ap.parse_args()
    args.out = args.out or f"runs/curve_{args.experiment}"
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.runs:
        from omegaconf import OmegaConf

        rows = []
        for run in map(pathlib.Path, args.runs):
            cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
            rows.append(run_row(cfg.character, int(cfg.n_trials), list(OmegaConf.load(run / ".hydra" / "overrides.yaml")),
                                run, run / "eval"))
        rows.sort(key=lambda r: r["n_trials"])
        (out / "curve.jsonl").write_text("".join(json.dumps(x) + "\n" for x in rows))
        plot(rows, out / "curve.png", f"{rows[0]['experiment']}: held-out control against trials from rest", "n_trials")
        (out / "curve.md").write_text(table(rows))
        print(table(rows))
        print(f"wrote {out / 'curve.jsonl'}, {out / 'curve.png'}, {out / 'curve.md'}")
        return
    rows = []
    for k in args.trials:
        rows.append(point(args, k))
        r = rows[-1]
        print(f"[curve] N={r['n_segments']}: success {r['success_rate']:.2f}, final distance "
              f"{r['final_goal_distance_median']:.2f} m, first goal {r['first_goal_distance_at_switch_median']:.2f} m, "
              f"training tasks {r['training_tasks_policy_success_rate']}, {r['total_s'] / 60:.1f} min", flush=True)
        (out / "curve.jsonl").write_text("".join(json.dumps(x) + "\n" for x in rows))
        plot(rows, out / "curve.png", f"{args.experiment}: held-out control against training segments")
        (out / "curve.md").write_text(table(rows))
    print(table(rows))
    print(f"wrote {out / 'curve.jsonl'}, {out / 'curve.png'}, {out / 'curve.md'}")


if __name__ == "__main__":
    main()
