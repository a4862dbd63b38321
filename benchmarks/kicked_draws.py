"""More kicked draws of re-planning acting on a walker run's training segments, cached for
`phase_refit.py --more-kicked` (issue 27 item 5; docs/experiments.md §44).

`imitation.Segments.kicked_rollouts` with `--draws` starts per segment whose root horizontal
velocity is changed by `--kick` (default the run's `imitation.kick`) in directions drawn from `--key` (not the
phase's own key, so the directions are new), in the solver's task chunks as the phase runs
them. Writes an .npz of `imitation.Rollouts` [K, N, …] and the kicks [K, N, 2].

    python benchmarks/kicked_draws.py runs/biped_ib/checkpoint.msgpack --draws 8 --out runs/biped_ib/kicked_extra8.npz
"""

from __future__ import annotations

import dataclasses
import time

import run_analysis


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--draws", type=int, default=8)
    ap.add_argument("--key", type=int, default=1234, help="PRNG key of the kick directions")
    ap.add_argument("--kick", type=float, default=None, help="m/s (default: the run's imitation.kick)")
    args = ap.parse_args()
    if not args.out:
        raise SystemExit("--out: the .npz to write")
    cfg, setup, ecfg, state, _ = run_analysis.load(args)
    import jax
    import numpy as np

    from cio_jax.config.build import imitation_config
    from cio_jax.execution import imitation

    config = imitation_config(cfg)
    config = dataclasses.replace(config, kicked=args.draws, kick=config.kick if args.kick is None else args.kick)
    segments = imitation.Segments(setup, state, ecfg, config)
    key = jax.random.PRNGKey(args.key)
    t0 = time.perf_counter()
    roll = segments.kicked_rollouts(key)
    print(f"{args.draws} draws in {time.perf_counter() - t0:.0f} s, {int(roll.kept.sum())} of {roll.kept.size} "
          "labels kept", flush=True)
    kicks = imitation.random_kicks(key, config.kick, args.draws, state.x.q.shape[0], state.x.q.dtype)
    np.savez(args.out, kicks=np.asarray(kicks), **roll._asdict())
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
