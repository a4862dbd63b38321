"""Where one batched Levenberg–Marquardt iteration spends its time.

For `--character`, N = `--tasks` tasks of cio-optimize's experiment (its weights), T =
`--horizon`: the state after `--warmup` LM iterations from standing (physics scale 1), then
each piece of an iteration jitted alone over the N tasks, split over the devices as the
solver is (`devices.over_tasks`), compile time apart, median of `--repeats` calls ended by
`jax.block_until_ready`:

    jacobian:<term>  residuals and Jacobians of one term on all its windows (`term_jacobian`)
    assembly         gradient Jᵀr and banded JᵀJ from them (`assemble`)
    cholesky         banded Cholesky of the damped JᵀJ + μD
    solve            the two banded triangular solves
    cost             one cost evaluation at the trial point (a damping trial's)
    iterate          the whole iteration (`solver.iterate`: 1 to 3 trials)

and `trials_mean`: how many damping trials the iteration ran (the batch runs a trial while
any of its tasks is still rejected). With `--against-baseline`, the whole iteration at the
profiled state also with `banded_factor.cholesky_by_solves` (the factorisation before
carried inverses) in place of `banded.cholesky`, the two called in turn `--repeats` × 2
times (medians). Writes `<out>/profile_iteration_<character>.json`.

    python benchmarks/profile_iteration.py --character biped --tasks 32
    CIO_JAX_HOST_DEVICES=2 python benchmarks/profile_iteration.py ...   # split over 2 host devices
"""

from __future__ import annotations

import argparse
import json
import pathlib

from timing import timed


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--character", default="biped", choices=("biped", "swimmer"))
    ap.add_argument("--tasks", type=int, default=32)
    ap.add_argument("--horizon", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=10, help="LM iterations before the profile")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--against-baseline", action="store_true",
                    help="also time the iteration with the baseline factorisation, interleaved")
    args = ap.parse_args()

    import cio_jax  # noqa: F401  (XLA flags: host devices) before JAX starts
    from cio_jax.config.build import build_weights, compose
    from cio_jax.config.runtime import configure_jax

    cfg = compose("optimize", [f"experiment={args.character}"])
    configure_jax(cfg.x64, None)
    import jax
    import jax.numpy as jnp

    from cio_jax import devices, solver
    from cio_jax.cio import problem, tasks
    from cio_jax.cio.costs import CostParams
    from cio_jax.linalg import banded
    from cio_jax.model.character import load_character
    from cio_jax.model.characters import spec_by_name

    ch = load_character(spec_by_name(args.character))
    weights = build_weights(cfg.weights)
    task_data = tasks.sample_tasks(ch, jax.random.PRNGKey(0), args.tasks, cfg.distance, cfg.max_heading_offset_deg)
    prob = problem.make_problem(ch, args.horizon)
    dtype = task_data.goal.dtype
    one = jnp.asarray(1.0, dtype)
    x0 = problem.initial_trajectories(ch, task_data, args.horizon)
    state = problem.batched_init(prob)(x0, task_data, weights, one, jnp.asarray(cfg.mu0, dtype))
    print(f"{args.character}: N={args.tasks}, T={args.horizon}, tangent n={prob.tangent_size}, "
          f"{len(jax.devices())} device(s)", flush=True)

    rows = {}
    rows["iterate"], step = timed("iterate", problem.batched_iterate(prob), (state, task_data, weights, one),
                                  args.repeats)
    for _ in range(args.warmup):
        state = step(state, task_data, weights, one)

    def over(fn):
        return devices.over_tasks(fn, in_axes=(0, 0, 0))

    def params_of(task):
        return CostParams(task, weights, one)

    lin_fn = over(lambda x, task, mu: solver.linearize(prob, x, params_of(task)))
    lin = jax.jit(lin_fn)(state.x, task_data, state.mu)
    for term in prob.terms:
        rows[f"jacobian:{term.name}"], _ = timed(
            f"jacobian:{term.name}", over(lambda x, task, mu, term=term: solver.term_jacobian(prob, term, x, params_of(task))),
            (state.x, task_data, state.mu), args.repeats)
    jacs = jax.jit(over(lambda x, task, mu: [solver.term_jacobian(prob, t, x, params_of(task)) for t in prob.terms]))(
        state.x, task_data, state.mu)
    rows["assembly"], _ = timed("assembly", devices.over_tasks(lambda j: solver.assemble(prob, j)), (jacs,),
                                args.repeats)
    rows["linearize"], _ = timed("linearize", lin_fn, (state.x, task_data, state.mu), args.repeats)

    def factor(lin, mu):
        return banded.cholesky(solver.damped(lin.hessian, mu))

    rows["cholesky"], _ = timed("cholesky", devices.over_tasks(factor), (lin, state.mu), args.repeats)
    fac = jax.jit(devices.over_tasks(factor))(lin, state.mu)
    rows["solve"], _ = timed("solve", devices.over_tasks(lambda f, g: banded.solve(f, g)), (fac, lin.gradient),
                             args.repeats)
    delta = jax.jit(devices.over_tasks(lambda f, g: -banded.solve(f, g)))(fac, lin.gradient)
    x_new = jax.jit(devices.over_tasks(lambda x, d: solver.retract_all(prob, x, d)))(state.x, delta)
    rows["cost"], _ = timed("cost", over(lambda x, task, mu: solver.cost(prob, x, params_of(task))),
                            (x_new, task_data, state.mu), args.repeats)

    # damping trials the batch ran: up to the first trial every task accepted
    def trial_costs(x, task, mu, li):
        def at(k):
            step_k = -banded.solve(factor(li, mu * 4.0**k), li.gradient)
            return solver.cost(prob, solver.retract_all(prob, x, step_k), params_of(task))
        return jax.vmap(at)(jnp.arange(3, dtype=dtype))

    trial_costs = jax.jit(devices.over_tasks(trial_costs))(state.x, task_data, state.mu, lin)
    accepted = trial_costs < lin.cost[:, None]
    first = jnp.where(accepted.any(axis=1), jnp.argmax(accepted, axis=1) + 1, 3)
    trials = int(first.max())

    pieces = [k for k in rows if k.startswith("jacobian:")] + ["assembly"]
    per_trial = rows["cholesky"]["median_s"] + rows["solve"]["median_s"] + rows["cost"]["median_s"]
    out = {
        "character": args.character, "tasks": args.tasks, "horizon": args.horizon,
        "tangent_size": prob.tangent_size, "devices": len(jax.devices()), "warmup_iterations": args.warmup,
        "trials_this_iteration": trials,
        "sum_of_pieces_s": sum(rows[k]["median_s"] for k in pieces) + trials * per_trial,
        "pieces": rows,
    }
    for row in rows.values():
        row["fraction_of_iterate"] = row["median_s"] / rows["iterate"]["median_s"]
    if args.against_baseline:
        out["against_baseline"] = _against_baseline(prob, problem, banded, state, task_data, weights, one,
                                                    2 * args.repeats)
    path = pathlib.Path(args.out) / f"profile_iteration_{args.character}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: v for k, v in out.items() if k != "pieces"}, indent=2))


def _against_baseline(prob, problem, banded, state, task_data, weights, one, rounds):
    """Medians (ms) of the iteration at `state` with `banded.cholesky` and with the baseline
    factorisation, compiled apart and called in turn."""
    import statistics
    import time

    import jax
    from banded_factor import cholesky_by_solves

    head = banded.cholesky
    compiled = {}
    for name, factor in (("head", head), ("baseline", cholesky_by_solves)):
        banded.cholesky = factor  # read when the iteration is traced, just below
        try:
            compiled[name] = jax.jit(problem.batched_iterate(prob)).lower(state, task_data, weights, one).compile()
        finally:
            banded.cholesky = head
    times = {name: [] for name in compiled}
    for _ in range(rounds):
        for name, fn in compiled.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(state, task_data, weights, one))
            times[name].append(time.perf_counter() - t0)
    result = {f"iterate_{name}_ms": 1e3 * statistics.median(ts) for name, ts in times.items()}
    print(f"iterate, interleaved × {rounds}: HEAD {result['iterate_head_ms']:.1f} ms, "
          f"baseline factorisation {result['iterate_baseline_ms']:.1f} ms", flush=True)
    return result


if __name__ == "__main__":
    main()
