"""The imitation phase's rollouts batched two ways: one vmap over all segments, or the
solver's task chunks (`devices.over_tasks` with the re-planning problem's working set),
timed in turn in one process (issue 28 items 3–4; the phase is most of a biped run).

Every rollout of the phase (re-planning acting, its kicked starts, the policy acting
with coupled re-plans labelling) runs `imitation.iterations` LM iterations of a re-plan
at each of the T control steps of every segment. Under one vmap the damping-trial loop
of each LM iteration runs while any segment's trial is rejected, and every intermediate
is N segments wide; in chunks of one each segment runs its own trials.

Prints compile and run times of both, the speed-up, and the largest difference between
their labels and costs, overall and by control step (the same arithmetic up to the
batch's rounding, which the closed loop can amplify: a damping trial accepted in one and
rejected in the other).

With several host devices (CIO_JAX_HOST_DEVICES=2) it also times the chunks split over
them (`devices.over_tasks`), against the same chunks on one device, in the same turns.

    python benchmarks/imitation_batching.py runs/biped_default_c1/checkpoint.msgpack --iterations 2
    CIO_JAX_HOST_DEVICES=2 python benchmarks/imitation_batching.py runs/biped_default_c1/checkpoint.msgpack
"""

from __future__ import annotations

import functools
import time

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output
import timing


def main() -> None:
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--iterations", type=int, default=None, help="LM iterations per re-plan (default: the run's)")
    ap.add_argument("--rounds", type=int, default=3, help="calls of each in turn, after one warm-up round")
    ap.add_argument("--skip-vmap", action="store_true", help="time the chunks only (and their split)")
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
    chunk = devices.task_chunk(working_set)
    inputs = jax.device_put((seg.x, seg.params, pol), jax.devices()[0])
    programs = {"one vmap": (jax.vmap(one, in_axes=axes), inputs),
                "chunks": (devices._in_chunks(jax.vmap(one, in_axes=axes), axes, chunk), inputs)}
    if args.skip_vmap:
        del programs["one vmap"]
    if len(jax.devices()) > 1:  # CIO_JAX_HOST_DEVICES=2: the chunks also split over the devices
        programs["chunks, split"] = (devices.over_tasks(one, in_axes=axes, working_set=working_set),
                                     devices.place(inputs))
    compiled, result = {}, {"iterations": config.iterations, "segments": int(seg.x.q.shape[0]),
                            "chunk": chunk, "devices": len(jax.devices()),
                            "working_set_bytes": working_set, "policy_acts": bool(args.policy)}
    for name, (fn, program_inputs) in programs.items():
        t0 = time.perf_counter()
        compiled[name] = jax.jit(fn).lower(*program_inputs).compile()
        result[f"compile_s {name}"] = round(time.perf_counter() - t0, 1)
        print(f"{name}: compiled in {result[f'compile_s {name}']} s", flush=True)
    outs = {}  # every call keeps its result: the warm-up round's are compared below

    def call(name, f, a):
        outs[name] = jax.block_until_ready(f(*a))

    times = timing.in_turn({name: functools.partial(call, name, f, programs[name][1]) for name, f in compiled.items()},
                           args.rounds)
    for name, t in times.items():
        result[f"run_s {name}"] = round(t, 3)
        print(f"{name}: {t:.3f} s (median of {args.rounds}, in turn)")
    if "one vmap" in times:
        result["speedup"] = round(times["one vmap"] / times["chunks"], 3)
    if "chunks, split" in times:
        result["split_speedup"] = round(times["chunks"] / times["chunks, split"], 3)
        print(f"the split over {len(jax.devices())} devices: {result['split_speedup']}x the chunks on one")
    a, b = outs["one vmap" if "one vmap" in outs else "chunks, split"], outs["chunks"]
    result["max_label_difference"] = float(np.nanmax(np.abs(np.asarray(a.labels) - np.asarray(b.labels))))
    result["max_relative_cost_difference"] = float(np.nanmax(np.abs(np.asarray(a.cost) - np.asarray(b.cost))
                                                             / np.abs(np.asarray(a.cost))))
    by_step = np.nanmax(np.abs(np.asarray(a.labels) - np.asarray(b.labels)), axis=(0, 2))  # [T]
    result["max_label_difference_by_step"] = [float(v) for v in by_step]
    print("largest label difference at steps 0, 1, 5, 10, 20, last: "
          + ", ".join(f"{by_step[t]:.1e}" for t in (0, 1, 5, 10, 20, len(by_step) - 1)))
    print(f"speed-up {result.get('speedup')}x; largest label difference {result['max_label_difference']:.2e}, "
          f"relative cost difference {result['max_relative_cost_difference']:.2e}")
    run_analysis.write(args, "imitation_batching.json", result)


if __name__ == "__main__":
    main()
