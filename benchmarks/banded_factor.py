"""Time the banded Cholesky and its solve at the biped's sizes, split over the devices.

A random symmetric positive-definite band of K = 41 block rows of 42 × 42 blocks, bandwidth
2 (the biped's LM Hessian at T = 40), for N tasks (`--tasks`, default 32) through
`devices.over_tasks`, as the solver runs it. Three programs, compile time apart, then
`--repeats` rounds that call each once in turn (interleaved, so the machine's drift hits
all alike), medians ended by `jax.block_until_ready`:

    cholesky            `banded.cholesky` (each row's off-diagonal blocks as products with
                        the carried inverses of the previous diagonal blocks)
    cholesky_by_solves  the factorisation before it, kept here as the baseline: the previous
                        rows stacked in the carry, each off-diagonal block a triangular
                        solve (`banded.triangular_solve`, a loop over the block's rows)
    solve               `banded.solve` on the factor (forward and backward substitution)

and the largest difference of the two factors.

    python benchmarks/banded_factor.py
    CIO_JAX_HOST_DEVICES=2 python benchmarks/banded_factor.py   # split over 2 host devices
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def cholesky_by_solves(a):
    """The baseline: `banded.cholesky` as it was at 4d734fc (same maths, same storage)."""
    import jax.lax as lax
    import jax.numpy as jnp

    from cio_jax.linalg import banded

    blocks = banded._mask(a.blocks)
    K, bp1, n, _ = blocks.shape
    b = bp1 - 1
    init_row = jnp.zeros((bp1, n, n), blocks.dtype).at[0].set(jnp.eye(n, dtype=blocks.dtype))
    init = jnp.broadcast_to(init_row, (b, bp1, n, n))

    def step(prev, a_row):
        row = [None] * bp1
        for d in range(b, 0, -1):
            prev_row = prev[d - 1]
            acc = a_row[d]
            for e in range(d + 1, bp1):
                acc = acc - row[e] @ prev_row[e - d].T
            row[d] = banded.triangular_solve(prev_row[0], acc.T).T
        acc = a_row[0]
        for e in range(1, bp1):
            acc = acc - row[e] @ row[e].T
        row[0] = banded.dense_cholesky(acc)
        row = jnp.stack(row)
        return jnp.concatenate([row[None], prev], axis=0)[:b], row

    return banded.BandedCholesky(lax.scan(step, init, blocks)[1])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", type=int, default=32)
    ap.add_argument("--blocks", type=int, default=41)
    ap.add_argument("--size", type=int, default=42)
    ap.add_argument("--repeats", type=int, default=10)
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
    programs = {
        "cholesky": devices.over_tasks(lambda blocks: banded.cholesky(banded.BandedMatrix(blocks)).blocks),
        "cholesky_by_solves": devices.over_tasks(lambda blocks: cholesky_by_solves(banded.BandedMatrix(blocks)).blocks),
        "solve": devices.over_tasks(lambda l, r: banded.solve(banded.BandedCholesky(l), r)),
    }
    out = {"tasks": args.tasks, "blocks": k, "block_size": n, "devices": len(jax.devices()), "repeats": args.repeats}
    compiled, inputs = {}, {"cholesky": (a,), "cholesky_by_solves": (a,)}
    for name, fn in programs.items():
        if name == "solve":
            inputs[name] = (compiled["cholesky"](a), rhs)
        t0 = time.perf_counter()
        compiled[name] = jax.jit(fn).lower(*inputs[name]).compile()
        out[f"{name}_compile_s"] = round(time.perf_counter() - t0, 2)
        jax.block_until_ready(compiled[name](*inputs[name]))
    times = {name: [] for name in programs}
    for _ in range(args.repeats):
        for name, fn in compiled.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*inputs[name]))
            times[name].append(time.perf_counter() - t0)
    for name, ts in times.items():
        out[f"{name}_ms"] = round(1e3 * statistics.median(ts), 1)
    out["factor_max_difference"] = float(jnp.max(jnp.abs(compiled["cholesky"](a) - compiled["cholesky_by_solves"](a))))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
