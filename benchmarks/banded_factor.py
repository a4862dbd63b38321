"""Time the banded Cholesky and its solve at the biped's sizes, split over the devices.

A random symmetric positive-definite band of K = 41 block rows of 42 × 42 blocks, bandwidth
2 (the biped's LM Hessian at T = 40), for N tasks (`--tasks`, default 32) through
`devices.over_tasks`, as the solver runs it: compile time apart, then the median of
`--repeats` calls ended by `jax.block_until_ready`.

    python benchmarks/banded_factor.py
    CIO_JAX_HOST_DEVICES=2 python benchmarks/banded_factor.py   # split over 2 host devices
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", type=int, default=32)
    ap.add_argument("--blocks", type=int, default=41)
    ap.add_argument("--size", type=int, default=42)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    import jax
    import jax.numpy as jnp

    import cio_jax  # noqa: F401  (host devices) before JAX starts
    from cio_jax import devices
    from cio_jax.linalg import banded

    jax.config.update("jax_enable_x64", True)
    n, k = args.size, args.blocks
    a = 0.01 * jax.random.normal(jax.random.PRNGKey(1), (args.tasks, k, 3, n, n))
    a = a.at[:, :, 0].set(jnp.einsum("tkij,tklj->tkil", a[:, :, 0], a[:, :, 0]) + 5 * jnp.eye(n))
    rhs = jnp.ones((args.tasks, k, n))
    factor = jax.jit(devices.over_tasks(lambda blocks: banded.cholesky(banded.BandedMatrix(blocks)).blocks))
    solve = jax.jit(devices.over_tasks(lambda l, r: banded.solve(banded.BandedCholesky(l), r)))

    out = {"tasks": args.tasks, "blocks": k, "block_size": n, "devices": len(jax.devices())}
    for name, fn, inputs in (("cholesky", factor, (a,)), ("solve", solve, None)):
        if inputs is None:
            inputs = (factor(a), rhs)
        t0 = time.perf_counter()
        compiled = fn.lower(*inputs).compile()
        out[f"{name}_compile_s"] = round(time.perf_counter() - t0, 2)
        jax.block_until_ready(compiled(*inputs))
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*inputs))
            times.append(time.perf_counter() - t0)
        out[f"{name}_ms"] = round(1e3 * statistics.median(times), 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
