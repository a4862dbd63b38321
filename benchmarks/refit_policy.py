"""Refit a trained checkpoint's policy on its own final trajectories, longer, and test it.

Separates the two ways a policy can fail: if more regression on the same samples makes
the policy follow its *training* tasks but not held-out ones, the data (how many goals,
how diverse) is what limits, not the fit. Prints the noiseless training error, the
training-task check (cio-eval's `training_tasks`) and held-out test rollouts (cio-eval's
cases for `--seed`, 100 steps, the goal jumping at step 40).

    python benchmarks/refit_policy.py runs/train_swimmer_n32/checkpoint.pkl --epochs 200 --lr 1e-4 --draws 4

`--mirror y z` also fits every sample's mirrored copies (symmetry.py): with `--fresh`, it
measures what the augmentation alone does for held-out goals on a fixed set of trajectories.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from omegaconf import OmegaConf

from cio_jax.cli.common import configure_jax


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--epochs", type=int, default=200, help="epochs of Adam over the samples")
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--draws", type=int, default=4, help="sensor-noise draws per sample (targets a + a_s ε)")
    ap.add_argument("--sigma", type=float, default=0.01, help="σ_ε of those draws")
    ap.add_argument("--fresh", action="store_true", help="start from a new network instead of the trained one")
    ap.add_argument("--seed", type=int, default=1, help="test cases (cio-eval's seed)")
    ap.add_argument("--mirror", nargs="*", default=[], help="mirror planes whose copies are fitted too")
    args = ap.parse_args()
    configure_jax(True, "~/.cache/cio_jax/jit")
    import jax
    import jax.numpy as jnp
    import optax

    from cio_jax import checkpoint, coupling, evaluate, outer, policy as policy_lib, regression, symmetry
    from cio_jax.cli.train import build_setup

    _, meta = checkpoint.load(args.checkpoint)
    setup, ecfg = build_setup(OmegaConf.create(meta["config"]))
    state, _ = checkpoint.load_like(args.checkpoint, outer.init_state(setup, jax.random.PRNGKey(0)))
    ch, cfg = setup.ch, setup.config
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), cfg.alpha)
    s, a = jax.vmap(lambda xi, p: coupling.state_action(ch, xi, p), in_axes=(0, outer.PARAM_AXES))(state.x, params)
    clean = regression.Samples(s.reshape(-1, s.shape[-1]), a.reshape(-1, a.shape[-1]))
    pol = state.policy
    group = symmetry.mirror_group(ch, args.mirror, cfg.n_memory)
    if args.fresh:
        norm = policy_lib.normalizer(*symmetry.augment(group, clean.inputs, clean.targets), cfg.policy.std_floor,
                                     pol.norm.a_mean.dtype)
        pol = policy_lib.init(cfg.policy, jax.random.PRNGKey(5), s.shape[-1], a.shape[-1], norm)
    print(f"{clean.inputs.shape[0]} samples (x{1 + len(group)} with mirrored copies); start error {float(regression.error(cfg.policy, pol, clean)):.4f}")

    rcfg = regression.RegressionConfig(learning_rate=args.lr, batch_size=64, epochs=10)
    gains = state.gains if cfg.use_gains else jnp.zeros_like(state.gains)

    @jax.jit
    def ten_epochs(pol, opt_state, key):
        k_noise, k_pass = jax.random.split(key)
        eps = args.sigma * jax.random.normal(k_noise, (args.draws,) + s.shape, s.dtype)
        drawn = [regression.noisy_samples(s, a, e, gains) for e in eps]
        samples = regression.Samples(*symmetry.augment(group, jnp.concatenate([d.inputs for d in drawn]),
                                                       jnp.concatenate([d.targets for d in drawn])))
        r = regression.regression_pass(cfg.policy, rcfg, pol, opt_state, samples, k_pass, 1.0, 0.0)
        return r.policy, r.opt_state

    opt_state = optax.adam(args.lr).init(pol.net)
    t0 = time.perf_counter()
    for k in range(max(args.epochs // 10, 1)):
        pol, opt_state = ten_epochs(pol, opt_state, jax.random.PRNGKey(k))
    err = float(regression.error(cfg.policy, pol, clean))
    print(f"after {args.epochs} epochs ({time.perf_counter() - t0:.0f} s): error {err:.4f}")

    check = evaluate.training_task_check(setup, ecfg, state._replace(policy=pol))
    drift = [float(np.median(check.policy_drift[:, k])) for k in (5, 10, 20, 40) if k < check.policy_drift.shape[1]]
    print(f"training tasks: policy final distance median {np.median(check.policy_final_distance):.3f} m, "
          f"within 0.2 m {np.mean(check.policy_final_distance <= 0.2):.2f}, drift 5/10/20/40 {np.round(drift, 3)}")
    cases = evaluate.make_test_cases(ch, jax.random.fold_in(jax.random.PRNGKey(args.seed), 7919), 50, 100, 40,
                                     meta["config"]["distance"], meta["config"]["max_heading_offset_deg"], 0.02)
    ro = evaluate.rollout_function(ch, cfg.policy, ecfg, cfg.n_memory)(pol, setup.weights, cases.q_init,
                                                                        cases.goals, cases.headings)
    rm = evaluate.rollout_metrics(ch, ro, cases)
    print(f"test: success {rm.success.mean():.2f}, final distance median {np.median(rm.final_goal_distance):.3f} m, "
          f"first goal at the jump: median {np.median(rm.first_goal_distance):.3f} m, "
          f"within 0.2 m {np.mean(rm.first_goal_distance <= 0.2):.2f}")


if __name__ == "__main__":
    main()
