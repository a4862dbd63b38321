"""Time one batched Levenberg–Marquardt iteration: cio_jax (jit(vmap(solver.iterate)))
against the C + finite-difference reference of `reference_c_fd.py`.

For each (N tasks, T steps) of the grid:
  * problem.make_problem(ch, T), tasks from tasks.sample_tasks(ch, PRNGKey(0), N),
    x from problem.initial_trajectories followed by `--warmup-iterations` LM iterations
    (so the state is not the trivial standing one);
  * JAX: problem.batched_iterate(prob) — lowering and compile times from
    `.lower(...)` and `.compile()`
    (with the persistent compilation cache on, a warm cache makes this a load time; the
    JSON says whether the cache gained entries), then the median of `--repeats` runs of
    the compiled iteration on the same state, each ended by jax.block_until_ready; for
    the pair N = 32, T = 40 and 80, also 2 × `--repeats` pairs of calls in turn
    (`interleaved_ratio`: time(T = 80) / time(T = 40) with the machine in one state);
  * reference: reference_c_fd.reference_iteration on the same state (same x and μ),
    median of `--ref-repeats` runs; for N ≥ 32 only the first `--ref-max-tasks` tasks are
    timed and the time is scaled by N / tasks (the reference is a Python loop over
    tasks, so it is linear in N; the output says when this was done).

Work per iteration is not identical: batched_iterate runs up to solver.iterate's
default trials = 3 damped solves + cost evaluations (a while_loop that runs while any
task of the batch is rejected; `jax_trials_run` says how many the timed state ran), while
the reference runs trials = 1, as asked. The JSON therefore also gives
reference_3trials_est_ms = linearize + 3 × (solve + cost), from the reference's own time
breakdown, and the time share of mjd_inverseFD (pure C) in the reference.

Writes <out>/iteration.json and <out>/iteration.md and prints the table.

    python benchmarks/bench_iteration.py --grid small --repeats 2
    python benchmarks/bench_iteration.py --grid target        # N = 32, T = 40 and 80
    python benchmarks/bench_iteration.py --grid accelerator   # N = 256 and 1024 on a GPU
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import time

_BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
jax = None  # imported in main(), after the BLAS thread count is set

GRIDS = {
    "full": ([1, 8, 32, 64], [20, 40, 80]),
    "small": ([1, 2], [20]),
    "target": ([32], [40, 80]),  # issue 16's targets: the iteration against mjd_inverseFD, T80/T40
    "accelerator": ([256, 1024], [40]),  # the same code on a GPU (pip install -e .[cuda])
}


def _configure(cache: bool):
    jax.config.update("jax_enable_x64", True)
    if cache:
        path = os.path.expanduser("~/.cache/cio_jax/jit")
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
        return path
    return None


def _cache_entries(path):
    if not path or not os.path.isdir(path):
        return 0
    return len(os.listdir(path))


def _machine():
    import jaxlib
    import mujoco
    import numpy
    import scipy

    cpu = ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {
        "nproc": os.cpu_count(),
        "nproc_available": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cpu": cpu,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "mujoco": mujoco.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "loadavg_at_start": load,
        "thread_env": {k: os.environ[k] for k in _BLAS_ENV + ("XLA_FLAGS",) if k in os.environ},
    }


def _median_time(fn, repeats):
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, out


def run_case(ch, N, T, args, cache_dir, keep=None):
    import jax.numpy as jnp
    import numpy as np
    import reference_c_fd as ref

    from cio_jax.cio import problem, tasks
    from cio_jax.cio.costs import CostWeights, TaskData
    from cio_jax.model.trajectory import Trajectory

    weights = CostWeights()
    prob = problem.make_problem(ch, T)
    task_b = tasks.sample_tasks(ch, jax.random.PRNGKey(0), N)
    x0 = problem.initial_trajectories(ch, task_b, T)
    scale = jnp.asarray(1.0, jnp.float64)
    mu0 = jnp.asarray(1e-2, jnp.float64)

    t0 = time.perf_counter()
    state = jax.block_until_ready(problem.batched_init(prob)(x0, task_b, weights, scale, mu0))
    init_s = time.perf_counter() - t0

    step = problem.batched_iterate(prob)
    before = _cache_entries(cache_dir)
    t0 = time.perf_counter()
    lowered = step.lower(state, task_b, weights, scale)  # trace + lower to StableHLO
    lower_s = time.perf_counter() - t0
    compiled = lowered.compile()  # XLA compile (or persistent-cache load)
    compile_s = time.perf_counter() - t0 - lower_s
    cache_note = None
    if cache_dir:
        cache_note = "miss (entries written)" if _cache_entries(cache_dir) > before else "hit (or below min compile time)"

    for _ in range(args.warmup_iterations):
        state = jax.block_until_ready(compiled(state, task_b, weights, scale))
    # first call after compile (allocation, thread pool warm-up): not timed
    jax.block_until_ready(compiled(state, task_b, weights, scale))
    def call():
        return jax.block_until_ready(compiled(state, task_b, weights, scale))

    jax_s, jax_times, new_state = _median_time(call, args.repeats)
    if not np.all(np.isfinite(np.asarray(new_state.cost))):
        raise FloatingPointError(f"N={N} T={T}: non-finite JAX cost")
    if keep is not None:  # for the interleaved timing of the linear-in-T pair
        keep[(N, T)] = call

    # ---- reference on the same state (x, μ) — a subset of the tasks for large N
    k = N if N < 32 else min(N, args.ref_max_tasks)
    sub = slice(0, k)
    x_np = Trajectory(*(np.asarray(a)[sub] for a in state.x))
    tasks_np = TaskData(*(np.asarray(a)[sub] for a in task_b))
    mu_np = np.asarray(state.mu)[sub]
    infos = []

    def ref_run():
        info = {}
        out = ref.reference_iteration(ch, T, x_np, tasks_np, mu=mu_np, weights=weights,
                                      physics_scale=1.0, trials=args.ref_trials, info=info)
        infos.append(info)
        return out

    ref_s_sub, ref_times, (_, ref_cost) = _median_time(ref_run, args.ref_repeats)
    ref_s = ref_s_sub * N / k
    # per-run time breakdown; the 3-trial estimate adds the measured solve + cost time of
    # one trial twice more (per run, then the median)
    keys = sorted({name for info in infos for name in info["time_s"]})
    breakdown = {name: statistics.median(info["time_s"].get(name, 0.0) for info in infos) for name in keys}
    est3_runs = []
    for total, info in zip(ref_times, infos):
        tb = info["time_s"]
        trial = (tb.get("solve", 0.0) + tb.get("cost", 0.0)) / args.ref_trials
        est3_runs.append(total + (3 - args.ref_trials) * trial)
    est3 = statistics.median(est3_runs) * N / k
    fd_share = statistics.median(info["time_s"].get("mjd_inverseFD", 0.0) / total
                                 for total, info in zip(ref_times, infos))

    # damped trials the timed iteration ran: a task accepted at trial k (from 0) leaves
    # μ 4^k μ / 3, a rejected one ran all 3; the batch's while_loop runs its slowest task's
    mu_ratio = np.asarray(new_state.mu) / np.asarray(state.mu)
    per_task = np.where(np.asarray(new_state.accepted), np.rint(np.log(3.0 * mu_ratio) / np.log(4.0)) + 1, 3)
    trials_run = int(per_task.max())

    # agreement of the new cost where JAX took its first trial (same μ, same step)
    first = per_task[sub] == 1
    jax_cost = np.asarray(new_state.cost)[sub]
    agree = (float(np.max(np.abs(ref_cost[first] - jax_cost[first]) / np.abs(jax_cost[first])))
             if first.any() else None)

    row = {
        "N": N, "T": T,
        "jax_init_compile_and_run_s": round(init_s, 3),
        "jax_lower_s": round(lower_s, 3),
        "jax_compile_s": round(compile_s, 3),
        "jax_lower_plus_compile_s": round(lower_s + compile_s, 3),
        "jax_compile_cache": cache_note,
        "jax_iteration_ms": jax_s * 1e3,
        "jax_iteration_ms_all": [t * 1e3 for t in jax_times],
        "reference_iteration_ms": ref_s * 1e3,
        "reference_iteration_ms_all": [t * 1e3 * N / k for t in ref_times],
        "reference_tasks_timed": k,
        "reference_scaled_from_subset": k < N,
        "reference_trials": args.ref_trials,
        "reference_3trials_est_ms": est3 * 1e3,
        "reference_breakdown_ms_per_task": {name: v * 1e3 / k for name, v in breakdown.items()},
        "reference_mjd_inverseFD_share": fd_share,
        "ratio_reference_over_jax": ref_s / jax_s,
        # the paper's way of getting the dynamics derivatives: mjd_inverseFD at every step
        # of the N tasks (pure C time, scaled like the reference); the target is <= 2.8
        "reference_mjd_inverseFD_ms": breakdown.get("mjd_inverseFD", 0.0) * 1e3 * N / k,
        "ratio_jax_over_mjd_inverseFD": (jax_s / (breakdown["mjd_inverseFD"] * N / k)
                                         if breakdown.get("mjd_inverseFD") else None),
        "ratio_reference3_over_jax": est3 / jax_s,
        "jax_us_per_task_step": jax_s * 1e6 / (N * T),
        "reference_us_per_task_step": ref_s * 1e6 / (N * T),
        "jax_trials": 3,
        "jax_trials_run": trials_run,
        "new_cost_rel_diff_first_trial_tasks": agree,
        "n_first_trial_tasks_compared": int(first.sum()),
    }
    return row


def _table(rows):
    head = ("| N | T | JAX lower + compile (s) | JAX iter (ms) | JAX trials run | ref iter (ms) | ref/JAX | ref 3-trial est / JAX "
            "| mjd_inverseFD (ms) | JAX / mjd_inverseFD | JAX µs/task·step | ref µs/task·step |")
    sep = "|" + "---|" * 12
    lines = [head, sep]
    for r in rows:
        star = "*" if r["reference_scaled_from_subset"] else ""
        lines.append(
            f"| {r['N']} | {r['T']} | {r['jax_lower_s']:.1f} + {r['jax_compile_s']:.1f} | {r['jax_iteration_ms']:.2f} | "
            f"{r['jax_trials_run']} | {r['reference_iteration_ms']:.1f}{star} | {r['ratio_reference_over_jax']:.1f} | "
            f"{r['ratio_reference3_over_jax']:.1f} | {r['reference_mjd_inverseFD_ms']:.1f}{star} | "
            f"{(r['ratio_jax_over_mjd_inverseFD'] or float('nan')):.2f} | {r['jax_us_per_task_step']:.1f} | "
            f"{r['reference_us_per_task_step']:.1f}{star} |")
    return "\n".join(lines)


def interleaved_ratio(short, long, rounds):
    """time(long) / time(short) from `rounds` pairs of calls in turn (each pair's ratio,
    then their median): both see the machine in the same state, which medians of two
    runs one after the other do not (the T = 40 iteration alone ranged 165–252 ms between
    processes, experiments §39)."""
    from timing import in_turn_times

    times = in_turn_times({"short": short, "long": long}, rounds)
    t_short, t_long = times["short"], times["long"]
    ratios = [b / a for a, b in zip(t_short, t_long)]
    return {"median_of_pair_ratios": statistics.median(ratios), "rounds": rounds,
            "short_ms_median": statistics.median(t_short) * 1e3, "long_ms_median": statistics.median(t_long) * 1e3}


def _linear_check(rows, N=32, interleaved=None):
    by = {(r["N"], r["T"]): r for r in rows}
    if (N, 40) in by and (N, 80) in by:
        a, b = by[(N, 40)], by[(N, 80)]
        return {"N": N, "jax_T80_over_T40_interleaved": interleaved,
                "jax_T80_over_T40": b["jax_iteration_ms"] / a["jax_iteration_ms"],
                "reference_T80_over_T40": b["reference_iteration_ms"] / a["reference_iteration_ms"],
                "jax_trials_run_T40_T80": [a["jax_trials_run"], b["jax_trials_run"]],
                "ideal": 2.0, "ideal_steps_81_over_41": 81 / 41}
    return None


def main(argv=None):
    ap = argparse.ArgumentParser(description="Time one batched LM iteration: JAX vs C+FD reference.")
    ap.add_argument("--character", default="biped")
    ap.add_argument("--grid", choices=sorted(GRIDS), default="full")
    ap.add_argument("--repeats", type=int, default=5, help="timed JAX runs per (N, T) (median)")
    ap.add_argument("--ref-repeats", type=int, default=3, help="timed reference runs per (N, T) (median)")
    ap.add_argument("--ref-max-tasks", type=int, default=8,
                    help="for N >= 32, time the reference on this many tasks and scale by N/tasks")
    ap.add_argument("--ref-trials", type=int, default=1, help="LM trials in the reference (JAX: 3)")
    ap.add_argument("--warmup-iterations", type=int, default=3,
                    help="LM iterations from the standing start before timing")
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--no-cache", action="store_true", help="disable the persistent compilation cache")
    ap.add_argument("--ref-blas-threads", type=int, default=1,
                    help="BLAS/LAPACK threads for the reference's NumPy/SciPy (set before NumPy loads; "
                         "multi-threaded OpenBLAS on small matrices is many times slower on a shared machine)")
    args = ap.parse_args(argv)
    if "numpy" in sys.modules:
        print("warning: numpy already imported; --ref-blas-threads may not take effect", file=sys.stderr)
    for k in _BLAS_ENV:
        os.environ[k] = str(args.ref_blas_threads)
    global jax
    import jax as _jax
    jax = _jax
    for name in ("repeats", "ref_repeats", "ref_max_tasks", "ref_trials"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1")

    cache_dir = _configure(not args.no_cache)
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
    from cio_jax.model.character import load_character
    from cio_jax.model.characters import spec_by_name

    ch = load_character(spec_by_name(args.character))
    Ns, Ts = GRIDS[args.grid]
    if args.grid == "accelerator" and jax.default_backend() == "cpu":
        print("bench_iteration: --grid accelerator on the CPU (no GPU found): N = 1024 takes long", flush=True)
    machine = _machine()
    def write(rows, complete, interleaved=None):
        lin = _linear_check(rows, interleaved=interleaved)
        result = {
            "benchmark": "one batched LM iteration (float64)",
            "character": args.character,
            "grid": args.grid,
            "complete": complete,
            "repeats": args.repeats,
            "ref_repeats": args.ref_repeats,
            "warmup_iterations": args.warmup_iterations,
            "jax": "problem.batched_iterate = jit(vmap(solver.iterate)), trials=3; compiled via .lower().compile()",
            "reference": ("benchmarks/reference_c_fd.py: mj_inverse + mjd_inverseFD + finite differences, "
                          f"scipy cholesky_banded, Python loop over tasks and windows, trials={args.ref_trials}"),
            "per_task_step": "time / (N * T)",
            "reference_threads": f"single Python thread, BLAS threads = {args.ref_blas_threads}",
            "persistent_cache_dir": cache_dir,
            "machine": machine,
            "rows": rows,
            "linear_in_T_check": lin,
            "total_wall_s": time.perf_counter() - t_start,
            "notes": [
                "reference times marked * are measured on the first ref_max_tasks tasks and scaled "
                "linearly by N / tasks (the reference is a sequential loop over tasks)",
                "JAX iterate runs up to 3 damped trials (a while_loop, while any task is rejected: "
                "jax_trials_run says how many the timed state ran); the "
                "reference does ref_trials; reference_3trials_est_ms adds the measured solve+cost "
                "time twice more",
                "jax_lower_s is tracing + lowering (never cached); jax_compile_s is XLA's compile, a "
                "cache load when the persistent cache is warm (see jax_compile_cache)",
                "the reference runs the tasks one after another in one thread; XLA uses all cores. A "
                "task-parallel C implementation could divide the reference time by up to nproc",
                "the reference is Python driving MuJoCo C: see reference_breakdown_ms_per_task and "
                "reference_mjd_inverseFD_share for how much of it is C",
            ],
        }
        out = pathlib.Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "iteration.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
        table = _table(rows)
        md = [f"# One LM iteration, {args.character}, float64 ({args.grid} grid)", "",
              f"Machine: {machine['cpu']} × {machine['nproc']} ({machine['platform']}), "
              f"jax {machine['jax']} on {machine['jax_backend']}, mujoco {machine['mujoco']}; "
              "load average at start " + (", ".join(f"{x:.2f}" for x in machine["loadavg_at_start"])
                                          if machine["loadavg_at_start"] else "n/a") + " (1, 5, 15 min).", "",
              f"JAX: median of {args.repeats} runs of the compiled jit(vmap(iterate)) (up to 3 trials; the "
              "column says how many the timed state ran). "
              f"Reference: median of {args.ref_repeats} runs of the C+FD iteration (trials={args.ref_trials}); "
              "* = timed on a subset of tasks and scaled linearly. Per task·step = time / (N T).", "",
              table, ""]
        if lin:
            if interleaved:
                md.append(f"Linear in T, interleaved (N = {lin['N']}, {interleaved['rounds']} pairs of calls in turn): "
                          f"time(T=80)/time(T=40) = {interleaved['median_of_pair_ratios']:.2f} (JAX; the pairs' median; "
                          f"{interleaved['short_ms_median']:.1f} and {interleaved['long_ms_median']:.1f} ms).")
            md.append(f"Linear in T (N = {lin['N']}): time(T=80)/time(T=40) = {lin['jax_T80_over_T40']:.2f} (JAX), "
                      f"{lin['reference_T80_over_T40']:.2f} (reference); ideal 2 (81/41 = 1.98 in steps); JAX's damped "
                      f"trials run at T = 40 and 80: {lin['jax_trials_run_T40_T80']} (up to 3).")
            md.append("")
        (out / "iteration.md").write_text("\n".join(md))
        return lin, table, md

    rows = []
    t_start = time.perf_counter()
    # the linear-in-T pair (N = 32, T = 40 and 80) first, then T = 40, then the rest, so a
    # run cut short still answers the main questions (results are written after each case)
    cases = sorted(((N, T) for T in Ts for N in Ns),
                   key=lambda c: (not (c[0] == 32 and c[1] in (40, 80)), c[1] != 40, c[1], c[0]))
    keep = {}
    for N, T in cases:
        row = run_case(ch, N, T, args, cache_dir, keep)
        rows.append(row)
        scaled = f" (scaled from {row['reference_tasks_timed']} tasks)" if row["reference_scaled_from_subset"] else ""
        print(f"N={N:3d} T={T:3d}: lower {row['jax_lower_s']:.1f} s + compile {row['jax_compile_s']:.1f} s "
              f"({row['jax_compile_cache']}), "
              f"JAX {row['jax_iteration_ms']:.2f} ms, reference {row['reference_iteration_ms']:.1f} ms"
              f"{scaled}"
              f", ratio {row['ratio_reference_over_jax']:.1f}", flush=True)
        write(rows, False)  # keep partial results if the run is cut short
    interleaved = None
    if (32, 40) in keep and (32, 80) in keep:
        interleaved = interleaved_ratio(keep[(32, 40)], keep[(32, 80)], 2 * args.repeats)
    lin, table, md = write(rows, True, interleaved)
    print()
    print(table)
    if lin:
        print("\n".join(md[-3 if interleaved else -2:-1]))
    print(f"\nwrote {args.out}/iteration.json and {args.out}/iteration.md")


if __name__ == "__main__":
    main()
