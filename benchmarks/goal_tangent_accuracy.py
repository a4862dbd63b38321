"""How good are goal tangents (goal_tangents.py)? On a trained run's final trajectories:
each task moved to a goal δ away (random directions, sizes `--sizes` m) to first order,
X ⊕ X_g δ, against `--iterations` LM iterations of its problem re-solved for g + δ from X.

Reported per |δ|: the median final distance of the root to the moved goal (unmoved X,
linear, re-solved), and the median ‖a_lin − a_0 − (a_δ − a_0')‖ / ‖a_δ − a_0'‖ over tasks —
the linear action change against the re-solve's, where a_0' re-solves the unmoved goal
the same way (so drift of the re-solve that has nothing to do with δ cancels). Prints a
line per size and writes JSON.

    python benchmarks/goal_tangent_accuracy.py runs/train_swimmer_w500/checkpoint.msgpack
"""

from __future__ import annotations

import time

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--sizes", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.4])
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    _, setup, _, state, _ = run_analysis.load(args)  # JAX configured before it is imported
    import jax
    import jax.numpy as jnp
    import numpy as np

    from cio_jax import solver
    from cio_jax.evaluation import evaluate
    from cio_jax.experimental import goal_tangents
    from cio_jax.joint import coupling, outer

    ch, prob = setup.ch, setup.problem
    axes = outer.PARAM_AXES
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)
    n = state.mu.shape[0]

    @jax.jit
    def linear(delta):
        factors = jax.vmap(lambda x, p: solver.hessian_factor(prob, x, p), in_axes=(0, axes))(state.x, params)
        moved = lambda x, p, f, d: goal_tangents.moved_task(prob, x, p, f, d)  # noqa: E731
        return jax.vmap(moved, in_axes=(0, axes, 0, 0), out_axes=(0, axes))(state.x, params, factors, delta)

    @jax.jit
    def resolve(p_all):
        def one(x, p):
            st = solver.init(prob, x, p, 1e-2)
            st, _ = jax.lax.scan(lambda s, _: (solver.iterate(prob, s, p), None), st, None, length=args.iterations)
            return st.x
        return jax.vmap(one, in_axes=(0, axes))(state.x, p_all)

    def acts(x, p):
        return np.asarray(jax.vmap(lambda xi, pi: coupling.state_action(ch, xi, pi)[1], in_axes=(0, axes))(x, p))

    def final_distance(x, goal):
        return np.linalg.norm(evaluate.root_positions(ch, np.asarray(x.q))[:, -1] - goal, axis=1)

    a0 = acts(state.x, params)
    a0_resolved = acts(resolve(params), params)
    rng = np.random.default_rng(args.seed)
    rows = []
    for size in args.sizes:
        v = rng.standard_normal((n, 3))
        if ch.spec.goal_space == "horizontal":
            v[:, 2] = 0.0
        delta = jnp.asarray(size * v / np.linalg.norm(v, axis=1, keepdims=True))
        t0 = time.perf_counter()
        x_lin, p_moved = linear(delta)
        x_re = resolve(p_moved)
        a_lin, a_re = acts(x_lin, p_moved), acts(x_re, p_moved)
        goal = np.asarray(p_moved.cost.task.goal)
        ratio = (np.linalg.norm((a_lin - a0) - (a_re - a0_resolved), axis=(1, 2))
                 / np.linalg.norm(a_re - a0_resolved, axis=(1, 2)))
        row = {"size_m": size,
               "final_distance_median": {"unmoved": float(np.median(final_distance(state.x, goal))),
                                         "linear": float(np.median(final_distance(x_lin, goal))),
                                         "resolved": float(np.median(final_distance(x_re, goal)))},
               "action_change_error_ratio_median": float(np.median(ratio)),
               "linear_action_change_relative_median": float(np.median(
                   np.linalg.norm(a_lin - a0, axis=(1, 2)) / np.linalg.norm(a0, axis=(1, 2))))}
        rows.append(row)
        fd = row["final_distance_median"]
        print(f"|δ| = {size:.2f} m: final distance to g + δ, median: unmoved {fd['unmoved']:.3f}, linear "
              f"{fd['linear']:.3f}, re-solved {fd['resolved']:.3f} m; action change error / re-solved change "
              f"{row['action_change_error_ratio_median']:.2f}; |a_lin − a| / |a| "
              f"{row['linear_action_change_relative_median']:.3f} ({time.perf_counter() - t0:.0f} s)", flush=True)
    result = {"checkpoint": args.checkpoint, "iterations": args.iterations, "rows": rows}
    run_analysis.write(args, "goal_tangent_accuracy.json", result)


if __name__ == "__main__":
    main()
