"""The imitation phase's rollouts batched two ways: one vmap over all segments, or the
solver's task chunks (`devices.over_tasks` with the re-planning problem's working set),
timed in turn in one process (issue 28 items 3–4; the phase is most of a biped run).

Every rollout of the phase (re-planning acting, its kicked starts, the policy acting
with coupled re-plans labelling) runs `imitation.iterations` LM iterations of a re-plan
at each of the T control steps of every segment. Under one vmap the damping-trial loop
of each LM iteration runs while any segment's trial is rejected, and every intermediate
is N segments wide; in chunks of one each segment runs its own trials.

Prints compile and run times of both, the speed-up, and the largest difference between
their labels and costs (the same arithmetic up to the batch's rounding).

    python benchmarks/imitation_batching.py runs/biped_default_c1/checkpoint.msgpack --iterations 2
"""

from __future__ import annotations

import time

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output
import timing


def main() -> None:
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--iterations", type=int, default=None, help="LM iterations per re-plan (default: the run's)")
    ap.add_argument("--rounds", type=int, default=3, help="calls of each in turn, after one warm-up round")
    ap.add_argument("--policy", action="store_true", help="the policy acts, coupled re-plans label (a DAgger round)")
    args = ap.parse_args()
    cfg, setup, ecfg, state, _ = run_analysis.load(args)
    import dataclasses

    import jax
    import numpy as np

    from cio_jax import devices, solver
    from cio_jax.config.build import imitation_config
    from cio_jax.execution import imitation
    from cio_jax.joint import outer

    config = imitation_config(cfg)
    if args.iterations:
        config = dataclasses.replace(config, iterations=args.iterations)
    seg = imitation.Segments(setup, state, ecfg, config)
    pconfig = setup.config.policy if args.policy else None
    pol = state.policy if args.policy else None
    one = lambda xi, p, po: seg._one(xi, p, pconfig, po)  # noqa: E731
    axes = (0, outer.PARAM_AXES, None)
    working_set = solver.task_working_set(seg.pinned)
    programs = {"one vmap": jax.vmap(one, in_axes=axes),
                "chunks": devices.over_tasks(one, in_axes=axes, working_set=working_set)}
    inputs = (seg.x, seg.params, pol)
    compiled, result = {}, {"iterations": config.iterations, "segments": int(seg.x.q.shape[0]),
                            "chunk": devices.task_chunk(working_set), "devices": len(jax.devices()),
                            "working_set_bytes": working_set, "policy_acts": bool(args.policy)}
    for name, fn in programs.items():
        t0 = time.perf_counter()
        compiled[name] = jax.jit(fn).lower(*inputs).compile()
        result[f"compile_s {name}"] = round(time.perf_counter() - t0, 1)
        print(f"{name}: compiled in {result[f'compile_s {name}']} s", flush=True)
    outs = {name: jax.block_until_ready(f(*inputs)) for name, f in compiled.items()}
    times = timing.in_turn({name: (lambda f=f: jax.block_until_ready(f(*inputs))) for name, f in compiled.items()},
                           args.rounds)
    for name, t in times.items():
        result[f"run_s {name}"] = round(t, 3)
        print(f"{name}: {t:.3f} s (median of {args.rounds}, in turn)")
    result["speedup"] = round(times["one vmap"] / times["chunks"], 3)
    a, b = outs["one vmap"], outs["chunks"]
    result["max_label_difference"] = float(np.nanmax(np.abs(np.asarray(a.labels) - np.asarray(b.labels))))
    result["max_relative_cost_difference"] = float(np.nanmax(np.abs(np.asarray(a.cost) - np.asarray(b.cost))
                                                             / np.abs(np.asarray(a.cost))))
    print(f"speed-up {result['speedup']}x; largest label difference {result['max_label_difference']:.2e}, "
          f"relative cost difference {result['max_relative_cost_difference']:.2e}")
    run_analysis.write(args, "imitation_batching.json", result)


if __name__ == "__main__":
    main()
