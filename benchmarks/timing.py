"""Timing helper of the benchmarks: compile time apart, then the median of repeated calls."""

from __future__ import annotations

import statistics
import time


def timed(name, fn, inputs, repeats):
    """jit(fn) lowered and compiled on `inputs` (timed), one warm-up call, then the median
    of `repeats` calls, each ended by `jax.block_until_ready`; prints a line and returns
    ({"compile_s", "median_s"}, the compiled function)."""
    import jax

    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*inputs).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*inputs))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*inputs))
        times.append(time.perf_counter() - t0)
    row = {"compile_s": round(compile_s, 2), "median_s": statistics.median(times)}
    print(f"{name:22s} compile {compile_s:7.1f} s   run {row['median_s'] * 1e3:9.2f} ms (median of {repeats})",
          flush=True)
    return row, compiled


def in_turn_times(calls, rounds):
    """Each of `calls` ({name: f()}, each ended by `jax.block_until_ready`) called in turn
    `rounds` times, after one warm-up round: the load of a shared machine falls on every
    call alike. Returns {name: [seconds of each round]}."""
    for f in calls.values():
        f()
    times = {name: [] for name in calls}
    for _ in range(rounds):
        for name, f in calls.items():
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    return times


def in_turn(calls, rounds):
    """{name: median seconds} of `in_turn_times`."""
    return {name: statistics.median(ts) for name, ts in in_turn_times(calls, rounds).items()}
