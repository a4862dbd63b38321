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
