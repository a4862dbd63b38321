"""How converged are re-planning's labels, against how much a kick changes them? (issue 27 item 5)

The imitation phase's labels are the first actions of re-plans of a few LM iterations
(`imitation.iterations`, 10 for the biped) warm-started from the previous plan, X̄ at step
0. Here every training segment's step 0 is re-planned from X̄ with K LM iterations, for
K in `--iterations`, from its own start and from `--draws` starts whose root horizontal
velocity is kicked by `--sigma` m/s (paired: the same segments, the same warm start).
Printed per K: the re-plan's cost (median), the label's distance to the last K's label
(its unconvergence), and the kick's response (kicked label − unkicked label at the same
K), as RMS per action component; then both per component at the last K, and the last K's
label against X̄'s own first action.

    python benchmarks/label_convergence.py runs/biped_def/checkpoint.msgpack     # 11 min alone
"""

from __future__ import annotations

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--sigma", type=float, default=0.1, help="m/s, the kicks of the start's root velocity")
    ap.add_argument("--draws", type=int, default=2, help="kicked starts per segment")
    ap.add_argument("--iterations", type=int, nargs="+", default=[10, 20, 40, 80, 320])
    args = ap.parse_args()
    _, setup, _, state, _ = run_analysis.load(args)
    import jax
    import jax.numpy as jnp
    import numpy as np

    from cio_jax import solver
    from cio_jax.execution import imitation
    from cio_jax.joint import outer, replanning

    ch, iters = setup.ch, sorted(args.iterations)
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)
    pinned, _ = replanning.make_problem(ch, setup.config.horizon, setup.config.n_memory)

    def one(xi, p, kick):
        p = imitation.kicked_start(ch, p, kick)
        pin = replanning.pin_params(p, xi, 0)
        st = solver.init(pinned, replanning.pinned_start(xi, pin.target, 0), pin, 1e-2)
        labels, costs, done = [], [], 0
        for k in iters:  # one LM state carried on: K = 10, 20, ... share their first iterations
            st = jax.lax.fori_loop(0, k - done, lambda _, s: solver.iterate(pinned, s, pin), st)
            done = k
            labels.append(replanning.action_at(ch, st.x, 0, p.cost.task.heading))
            costs.append(st.cost)
        return jnp.stack(labels), jnp.stack(costs)

    run = jax.jit(jax.vmap(jax.vmap(one, in_axes=(0, outer.PARAM_AXES, 0)), in_axes=(None, None, 0)))
    n = state.x.q.shape[0]
    kicks = imitation.random_kicks(jax.random.PRNGKey(5), args.sigma, args.draws, n, state.x.q.dtype)
    l0, c0 = (np.asarray(a) for a in run(state.x, params, 0 * kicks))  # [draws, N, K, da], [draws, N, K]
    l1, c1 = (np.asarray(a) for a in run(state.x, params, kicks))
    xbar = np.asarray(jax.vmap(lambda xi, h: replanning.action_at(ch, xi, 0, h))(state.x, params.cost.task.heading))

    def rms(d, axis=None):
        return np.sqrt(np.mean(d ** 2, axis=axis))

    rows = []
    for j, k in enumerate(iters):
        row = {"iterations": k, "cost_median": float(np.median(c0[:, :, j])),
               "cost_median_kicked": float(np.median(c1[:, :, j])),
               "unconvergence_rms": float(rms(l0[:, :, j] - l0[:, :, -1])),
               "unconvergence_rms_kicked": float(rms(l1[:, :, j] - l1[:, :, -1])),
               "kick_response_rms": float(rms(l1[:, :, j] - l0[:, :, j]))}
        rows.append(row)
        print(f"K = {k:4d}: cost median {row['cost_median']:.3f} (kicked {row['cost_median_kicked']:.3f}), "
              f"label − K = {iters[-1]}'s: RMS {row['unconvergence_rms']:.4f} (kicked "
              f"{row['unconvergence_rms_kicked']:.4f}); the kick's response {row['kick_response_rms']:.4f}", flush=True)
    per_kick = rms(l1[:, :, -1] - l0[:, :, -1], axis=(0, 1))
    per_first = rms(l0[:, :, 0] - l0[:, :, -1], axis=(0, 1))
    from_xbar = float(rms(l0[:, :, -1] - xbar[None]))
    print(f"the kick's response per component at K = {iters[-1]}: {np.round(per_kick, 3).tolist()}")
    print(f"K = {iters[0]}'s unconvergence per component: {np.round(per_first, 3).tolist()}")
    print(f"K = {iters[-1]}'s label against X̄'s own first action: RMS {from_xbar:.4f} per component")
    run_analysis.write(args, "label_convergence.json", {
        "checkpoint": args.checkpoint, "sigma": args.sigma, "draws": args.draws, "rows": rows,
        "kick_response_per_component": per_kick.tolist(), "unconvergence_per_component": per_first.tolist(),
        "label_from_xbar_rms": from_xbar})


if __name__ == "__main__":
    main()
