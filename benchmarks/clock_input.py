"""Are the expert's labels a function of the sensed state, or of the state and the time
left in the segment? (issue 27 item 5)

The imitation phase's expert re-plans *the rest of the segment* at every control step
(`mpc.mpc_rollout`): its label a*^t at step t answers "reach the goal in T − t steps". The
network sees s^t only (pose, velocity, forces, memory and the goal relative to the root),
not how many steps are left. Along an unperturbed execution the state tells the time; off
it (a kicked start) the same state can belong to another time, and the label the network
needs differs. This benchmark fits the phase's clone twice on the same samples (the run's
cached `imitation_expert.npz`, or `--expert`), once on s^t and once on [s^t, τ^t] with
τ^t = (T − t) / T the fraction of the segment left, each from `--keys` initial keys, and
drives the segments with each (the clocked one fed its τ at every step) at the σ of
`--sigmas` (`fall_spread.spread`). If the clock lowers the falls under kicks, the labels'
time dependence is the link and the expert should plan a fixed horizon ahead (receding)
instead of to the segment's end; if not, the time to go is refuted.

    python benchmarks/clock_input.py runs/biped_def/checkpoint.msgpack --size 6x250
    python benchmarks/clock_input.py runs/biped_def/checkpoint.msgpack --size 6x250 --tube tube_expert_0.1x4.npz
"""

from __future__ import annotations

import pathlib

import fall_spread
import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def clocked_alone(setup, ecfg, xi, p, pconfig, pol):
    """`imitation.policy_alone` for a network whose last input is τ^t = (T − t) / T."""
    import jax
    import jax.numpy as jnp

    from cio_jax.execution import execute, mpc
    from cio_jax.joint import observation
    from cio_jax.joint import policy as policy_lib

    ch, T, task = setup.ch, xi.q.shape[0] - 1, p.cost.task
    start = mpc.segment_start(p)

    def body(state, t):
        s = observation.observe(ch, state.q, state.r, state.v_prev, state.f_prev, task.goal, task.heading)
        tau = ((T - t) / T).astype(s.dtype)
        a = policy_lib.apply(pconfig, pol, jnp.concatenate([s, tau[None]]))
        nxt, _ = execute.track_step(ch, ecfg, setup.weights, state, a, task.goal, task.heading)
        return nxt, nxt.q

    _, qs = jax.lax.scan(body, start, jnp.arange(T))
    return jnp.concatenate([xi.q[:1], qs])


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--expert", default="imitation_expert.npz",
                    help="the expert's rollouts next to the checkpoint (imitation.Rollouts, as tube_cloning caches)")
    ap.add_argument("--tube", default=None,
                    help="kicked expert samples next to the checkpoint added to both fits (tube_cloning's "
                         "tube_expert_*.npz; every label kept, so the rows are draws × N × T in order)")
    run_analysis.add_size_argument(ap)
    ap.add_argument("--keys", type=int, default=2, help="initial keys per input set (the fit-to-fit spread)")
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.05, 0.1])
    ap.add_argument("--seeds", type=int, default=8)
    args = ap.parse_args()
    cfg, setup, ecfg, state, _ = run_analysis.load(args)
    import time

    import jax
    import numpy as np

    from cio_jax.config.build import imitation_config
    from cio_jax.execution import imitation
    from cio_jax.joint import outer, regression

    icfg = imitation_config(cfg)
    roll = imitation.load_rollouts(pathlib.Path(args.checkpoint).parent / args.expert)
    N, T = roll.kept.shape
    tau = np.broadcast_to((T - np.arange(T)) / T, (N, T))
    plain = imitation.samples(roll)
    clocked = regression.Samples(np.concatenate([plain.inputs, tau[roll.kept][:, None]], axis=1), plain.targets)
    if args.tube:
        tube = regression.Samples(**dict(np.load(pathlib.Path(args.checkpoint).parent / args.tube)))
        draws, rest = divmod(tube.inputs.shape[0], N * T)
        if rest:
            raise SystemExit(f"--tube {args.tube}: {tube.inputs.shape[0]} samples is not draws × {N} × {T} "
                             "(some labels were dropped, so their steps are unknown)")
        tube_tau = np.tile(tau.reshape(-1), draws)[:, None]
        plain = regression.Samples(np.concatenate([plain.inputs, tube.inputs]),
                                   np.concatenate([plain.targets, tube.targets]))
        clocked = regression.Samples(np.concatenate([clocked.inputs, np.concatenate([tube.inputs, tube_tau], 1)]),
                                     plain.targets)
    setup, size = run_analysis.sized(setup, args.size)
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)
    dtype = state.policy.norm.a_mean.dtype
    result = {"checkpoint": args.checkpoint, "expert": args.expert, "tube": args.tube, "size": size,
              "samples": int(plain.inputs.shape[0]), "fits": []}
    for key in range(args.keys):
        for name, data, alone in (("s", plain, None), ("s and τ", clocked, clocked_alone)):
            t0 = time.perf_counter()
            k_init, k_fit = jax.random.split(jax.random.PRNGKey(7 + key))
            pol = imitation.new_policy(setup.config.policy, data, k_init, dtype)
            pol, err = imitation.fit(setup, icfg, pol, data, k_fit)
            print(f"inputs {name}, key {key}, {size}: {data.inputs.shape[0]} samples, train error {err:.4f}, "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
            rows = fall_spread.spread(setup, ecfg, state, params, args.sigmas, args.seeds, policy=pol,
                                      label=f"  {name}, key {key}: ", alone=alone)
            result["fits"].append({"inputs": name, "key": key, "train_error": err, "rows": rows})
    tube_tag = f"+{pathlib.Path(args.tube).stem}" if args.tube else ""
    run_analysis.write(args, f"clock_input_{pathlib.Path(args.expert).stem}{tube_tag}_{size}.json", result)


if __name__ == "__main__":
    main()
