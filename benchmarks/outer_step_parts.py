"""Where the time of one coupled outer step goes: the TO iterations, the feedback gains and
the regression pass, each jitted alone on the same inputs, against the whole compiled step.

The config is cio-train's (Hydra overrides as arguments after `--`). The state is the
initial one advanced past the warm-up (`iteration = warmup`, so α > 0 and the policy terms
are live); the numbers are the medians of `--repeats` calls ended by
`jax.block_until_ready`, each part's compile time reported apart.

    python benchmarks/outer_step_parts.py --repeats 5 -- experiment=swimmer

With `--variants`, only the whole outer step is timed, for the base overrides and for each
variant (a quoted list of further overrides), in the same process, with each variant's
median as a ratio to the base's:

    python benchmarks/outer_step_parts.py --repeats 5 --variants "experimental.goal_tangents=0.15" \
        "outer.order=simultaneous" -- experiment=swimmer

With `--chunks`, only the whole outer step is timed, once for each task chunk of
`devices.over_tasks` (CIO_JAX_TASK_CHUNK; 0: one vmap over all tasks), in the same process,
then all of them again called in turn (`median_in_turn_s`, `ratio_to_first_in_turn`):

    python benchmarks/outer_step_parts.py --repeats 3 --chunks 0 4 8 -- experiment=swimmer n_trials=32
"""

from __future__ import annotations

import argparse
import json
import pathlib

from timing import in_turn, timed


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None, help="JSON path (default: benchmarks/results/outer_step_parts.json, "
                                                "with --variants outer_step_variants.json)")
    ap.add_argument("--variants", nargs="+", default=None,
                    help="time only the whole step, for the base and each of these override lists")
    ap.add_argument("overrides", nargs="*", help="cio-train overrides, e.g. experiment=swimmer n_trials=16")
    ap.add_argument("--chunks", type=int, nargs="+", default=None,
                    help="time only the whole step, for each of these task chunks (0: no chunks)")
    args = ap.parse_args()
    if args.chunks:
        return compare_chunks(args, args.out or "benchmarks/results/outer_step_chunks.json")
    if args.variants:
        return compare_variants(args, args.out or "benchmarks/results/outer_step_variants.json")

    from cio_jax.joint import outer

    setup, state, params, key = coupled_inputs(list(args.overrides))

    parts = {
        "outer_step": lambda st, p, k: outer.outer_step(setup, st, k),
        "to_iterations": lambda st, p, k: outer.trajectory_optimisation(setup, st.x, st.mu, p),
        "gains": lambda st, p, k: outer.gains(setup, st, st.x, p, lambda: outer.factors(setup, st.x, p)),
        "regression": lambda st, p, k: outer.regress(setup, st, outer.samples(setup, st.x, p), p, st.gains, k),
    }
    rows = {name: timed(name, fn, (state, params, key), args.repeats)[0] for name, fn in parts.items()}
    total = rows["outer_step"]["median_s"]
    for name in ("to_iterations", "gains", "regression"):
        rows[name]["fraction_of_step"] = rows[name]["median_s"] / total
    out = {"overrides": list(args.overrides), "n_segments": int(state.mu.shape[0]),
           "samples_per_pass": int(state.mu.shape[0]) * setup.config.horizon, "parts": rows}
    write(args.out or "benchmarks/results/outer_step_parts.json", out)


def coupled_inputs(overrides):
    """(setup, state at iteration = warmup, task params, key) of cio-train's config."""
    from cio_jax.config.build import compose
    from cio_jax.config.runtime import configure_jax

    cfg = compose("train", overrides)
    configure_jax(cfg.x64, None)
    import jax
    import jax.numpy as jnp

    from cio_jax import devices
    from cio_jax.config.build import build_setup
    from cio_jax.joint import outer

    setup, _ = build_setup(cfg)
    state = outer.init_state(setup, jax.random.PRNGKey(0))
    state = state._replace(iteration=jnp.asarray(setup.config.warmup, jnp.int32))
    key = jax.random.PRNGKey(1)
    alpha = outer.coupling_weight(setup, state.iteration)
    params = jax.jit(lambda st, k: outer.task_params(setup, st, k, alpha))(state, key)
    return setup, *devices.place((state, params, key))


def compare_variants(args, out):
    from cio_jax.joint import outer

    rows = {}
    for variant in [""] + list(args.variants):
        overrides = list(args.overrides) + variant.split()
        setup, state, params, key = coupled_inputs(overrides)
        rows[variant or "base"] = timed(variant or "base", lambda st, k: outer.outer_step(setup, st, k),
                                        (state, key), args.repeats)[0]
    base = rows["base"]["median_s"]
    for row in rows.values():
        row["ratio_to_base"] = row["median_s"] / base
    write(out, {"overrides": list(args.overrides), "n_segments": int(state.mu.shape[0]), "variants": rows})


def compare_chunks(args, out):
    import os

    import jax

    from cio_jax import devices
    from cio_jax.joint import outer

    setup, state, params, key = coupled_inputs(list(args.overrides))
    rows, calls = {}, {}
    for chunk in args.chunks:
        os.environ[devices.ENV_TASK_CHUNK] = str(chunk)  # read when the step is traced
        rows[str(chunk)], compiled = timed(f"chunk {chunk}", lambda st, k: outer.outer_step(setup, st, k),
                                           (state, key), args.repeats)
        calls[str(chunk)] = lambda c=compiled: jax.block_until_ready(c(state, key))
    for name, median_s in in_turn(calls, args.repeats).items():
        rows[name]["median_in_turn_s"] = median_s
    base = rows[str(args.chunks[0])]
    for name, row in rows.items():
        row["ratio_to_first"] = row["median_s"] / base["median_s"]
        row["ratio_to_first_in_turn"] = row["median_in_turn_s"] / base["median_in_turn_s"]
        print(f"chunk {name}: {row['median_in_turn_s'] * 1e3:.1f} ms in turn, "
              f"{row['ratio_to_first_in_turn']:.3f} of chunk {args.chunks[0]}'s")
    write(out, {"overrides": list(args.overrides), "n_segments": int(state.mu.shape[0]), "chunks": rows})


def write(path, out):
    pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(path).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
