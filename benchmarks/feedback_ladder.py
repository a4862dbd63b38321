"""Does the feedback mechanism work, and which link fails? (issue 27, items 1 and 3)

On a trained run's final trajectories (its training segments' own starts and goals):

1. The mechanism, per group of the sensory state (pose, velocity, previous forces, memory):
   - `realised`: the share of a perturbation of s̄ that the paper's perturbed trajectory
     X̃(s̄) realises, diag(s_X X̃_s̄) averaged over the group (1 = all of it);
   - `vs re-planning`: finite-difference re-planning gains — the optimiser pinned at the
     perturbed state of step t (`replanning.py`), the rest of the segment re-optimised,
     its first action differenced (central, ±h, one random unit direction per group) —
     against each gain formula: relative error ‖a_s e − Δa‖ / ‖Δa‖, and ‖Δa‖ itself;
   - `deviation`: along the policy's own closed-loop executions, how far its input s
     leaves the trajectory's s̄, per group, in units of the training noise σ_ε (RMS over
     the group's components, median over segments) and of the normaliser's σ_s.
2. The ladder, from the strongest feedback to none, each without and with a lateral kick
   of the root velocity (`--kick` m/s at step `--kick-step`): re-planning at every control
   step (MPC), the linear law ā + a_s (s − s̄) with the re-planning gains, with the gains
   the training stored, open loop. Falls, median drift after 5 / 10 / 20 / 40 steps,
   median final distance to the goal.

    python benchmarks/feedback_ladder.py runs/lad_biped/checkpoint.msgpack
"""

from __future__ import annotations

import time

import run_analysis  # benchmarks/: shared checkpoint loading and JSON output


def main():
    ap = run_analysis.parser(__doc__)
    ap.add_argument("--kick", type=float, default=0.3, help="lateral root-velocity kick, m/s")
    ap.add_argument("--kick-step", type=int, default=10)
    ap.add_argument("--mpc-iterations", type=int, nargs="+", default=[3], help="LM iterations per control step (one row each)")
    ap.add_argument("--segments", type=int, default=None, help="only the first K training segments")
    ap.add_argument("--ladder-only", action="store_true", help="skip the mechanism measurements (part 1)")
    ap.add_argument("--fd-tasks", type=int, default=4)
    ap.add_argument("--fd-steps", type=int, nargs="+", default=[5, 20])
    ap.add_argument("--fd-h", type=float, default=1e-4)
    ap.add_argument("--fd-iterations", type=int, default=40, help="LM iterations of each perturbed re-solve")
    ap.add_argument("--base-iterations", type=int, default=100, help="LM iterations of the unperturbed re-solve")
    ap.add_argument("--lam", type=float, default=1e10, help="λ of the paper's gains in their hard limit")
    ap.add_argument("--fall-ratio", type=float, default=0.7)
    ap.add_argument("--skip-mpc", action="store_true")
    args = ap.parse_args()

    _, setup, ecfg, state, _ = run_analysis.load(args)  # JAX configured before it is imported
    import jax
    import jax.numpy as jnp
    import numpy as np

    from cio_jax.evaluation import evaluate
    from cio_jax.execution import execute, mpc
    from cio_jax.joint import coupling, observation, outer, replanning
    from cio_jax.joint import gains as gains_lib
    from cio_jax.model import trajectory

    ch, cfg = setup.ch, setup.config
    T, n_mem = cfg.horizon, cfg.n_memory
    walker = ch.spec.goal_space == "horizontal"
    ds, da = setup.sizes
    axes = 2 if walker else 3
    groups = {"pose": np.arange(0, 9 + ch.nq - 7), "memory": 9 + ch.nq - 7 + np.arange(n_mem),
              "velocity": 9 + ch.nq - 7 + n_mem + np.arange(ch.nv)}
    groups["forces"] = np.arange(groups["velocity"][-1] + 1, ds)
    groups = {k: v for k, v in groups.items() if v.size}
    pinned, free = replanning.make_problem(ch, T, n_mem)
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), cfg.alpha)
    axes_p = outer.PARAM_AXES
    state, params = run_analysis.first_segments(state, params, args.segments)
    x = state.x
    N = x.q.shape[0]
    s_bar, a_bar = jax.vmap(lambda xi, p: coupling.state_action(ch, xi, p), in_axes=(0, axes_p))(x, params)
    result = {"checkpoint": args.checkpoint, "n_segments": N, "horizon": T, "sensor_noise": cfg.sensor_noise,
              "lam_training": cfg.lam}

    # ---------------------------------------------------------------- the gains
    t0 = time.perf_counter()

    def replan_gains(xi, p):
        return replanning.replanning_gains(free, ch, xi, replanning.pin_params(p, xi, 0))

    g_replan = jax.jit(jax.vmap(replan_gains, in_axes=(0, axes_p)))(x, params)
    def _gains_at(lam):
        f = outer.factors(setup, x, params)
        one = lambda xi, p, fi: gains_lib.feedback_gains(setup.problem, ch, xi, p, fi, lam)  # noqa: E731
        return jax.jit(jax.vmap(one, in_axes=(0, axes_p, 0)))(x, params, f)

    g_hard = _gains_at(args.lam)
    g_paper = _gains_at(cfg.lam)
    formulas = {"stored (training)": state.gains, f"paper λ={cfg.lam:g}": g_paper,
                f"paper λ={args.lam:g}": g_hard, "re-planning": g_replan}
    rms = {k: float(jnp.sqrt(jnp.mean(v**2))) for k, v in formulas.items()}
    print(f"gains in {time.perf_counter() - t0:.0f} s; RMS " + ", ".join(f"{k} {v:.3g}" for k, v in rms.items()),
          flush=True)
    result["gain_rms"] = rms

    tasks = params.cost.task
    if not args.ladder_only:
        # realised share of a perturbation (paper's formula at the training λ)
        fac = outer.factors(setup, x, params)

        def realised(xi, p, f):
            z_band = gains_lib.banded.inverse_band(f)
            rest = np.arange(T - 1)
            windows = jax.tree.map(lambda a: a[rest[:, None] + np.arange(3)[None, :]], xi)
            jacs = jax.vmap(lambda w, st: gains_lib._state_action_jacobians(setup.problem, ch, w, st, p, False))(
                windows, jnp.asarray(rest))

            def one(jac, st):
                z = gains_lib.local_inverse(z_band, st + jnp.arange(3))
                s_x = jac[:ds].reshape(ds, -1)
                b = z @ s_x.T
                sz = s_x @ b
                return jnp.diagonal(sz @ jnp.linalg.inv(sz + jnp.eye(ds) / cfg.lam))

            return jax.vmap(one)(jacs, jnp.asarray(rest))

        share = np.asarray(jax.jit(jax.vmap(realised, in_axes=(0, axes_p, 0)))(x, params, fac))  # [N, T-1, ds]
        result["realised"] = {g: float(np.median(share[..., idx])) for g, idx in groups.items()}
        print("realised share of a perturbation of s̄ (paper, λ = training): "
              + ", ".join(f"{g} {v:.3g}" for g, v in result["realised"].items()), flush=True)

        # ---------------------------------------------------------------- FD re-planning
        rng = np.random.default_rng(0)
        tasks_fd = np.arange(min(args.fd_tasks, N))
        steps_fd = [t for t in args.fd_steps if 1 <= t < T]
        pairs = [(i, t) for i in tasks_fd for t in steps_fd]
        take = lambda tree, i: jax.tree.map(lambda a: a[i], tree)  # noqa: E731
        rows_fd = np.array([i for i, _ in pairs])
        p_pairs = jax.tree.map(lambda ax, sub: sub if ax is None else take(sub, rows_fd), axes_p, params,
                               is_leaf=lambda v: v is None)
        x_pairs = take(x, rows_fd)
        t_pairs = jnp.asarray([t for _, t in pairs])

        def base(xi, p, t):
            return replanning.replan(pinned, xi, replanning.pin_params(p, xi, t), t, args.base_iterations).x

        t0 = time.perf_counter()
        x_star = jax.jit(jax.vmap(base, in_axes=(0, axes_p, 0)))(x_pairs, p_pairs, t_pairs)
        print(f"{len(pairs)} unperturbed re-plans in {time.perf_counter() - t0:.0f} s", flush=True)

        def pinned_jacobian(xi, p, t):  # s^t on (x^{t−1}, x^t) [ds, 2n]
            w = jax.tree.map(lambda a: jax.lax.dynamic_slice_in_dim(a, t - 1, 3), xi)
            jac = replanning._window_jacobian(free, ch, w, t - 1, p, False)
            return jac[:ds, :2].reshape(ds, -1)

        n = free.tangent_size
        dirs = []
        for _ in pairs:
            for idx in groups.values():
                e = np.zeros(ds)
                e[idx] = rng.normal(size=idx.size)
                dirs.append(e / np.linalg.norm(e))
        dirs = jnp.asarray(np.array(dirs).reshape(len(pairs), len(groups), ds))

        def perturbed_action(xs, p, t, e, sign):
            m = jnp.linalg.pinv(pinned_jacobian(xs, p, t))
            d = sign * args.fd_h * (m @ e)
            steps = [trajectory.retract(ch, take(xs, t - 1), d[:n]), trajectory.retract(ch, take(xs, t), d[n:])]
            tgt = jax.tree.map(lambda a, b, c: a.at[t - 1].set(b).at[t].set(c), xs, *steps)
            st = replanning.replan(pinned, tgt, replanning.pin_params(p, tgt, t), t, args.fd_iterations)
            return replanning.action_at(ch, st.x, t, p.cost.task.heading)

        def fd(xs, p, t, es):
            one = lambda e: (perturbed_action(xs, p, t, e, 1.0) - perturbed_action(xs, p, t, e, -1.0)) / (2 * args.fd_h)  # noqa: E731
            return jax.vmap(one)(es)

        t0 = time.perf_counter()
        d_fd = np.asarray(jax.jit(jax.vmap(fd, in_axes=(0, axes_p, 0, 0)))(x_star, p_pairs, t_pairs, dirs))
        print(f"finite-difference re-planning in {time.perf_counter() - t0:.0f} s", flush=True)
        g_at_star = jax.jit(jax.vmap(replan_gains, in_axes=(0, axes_p)))(x_star, p_pairs)
        compare = dict(formulas)
        compare["re-planning at the re-planned optimum"] = None
        result["vs_replanning"] = {}
        for name, g in compare.items():
            if g is None:
                g_t = np.asarray(g_at_star)[np.arange(len(pairs)), np.asarray(t_pairs)]
            else:
                g_t = np.asarray(g)[tasks_fd.repeat(len(steps_fd)), np.asarray(t_pairs)]  # [P, da, ds]
            pred = np.einsum("pad,pgd->pga", g_t, np.asarray(dirs))
            err = np.linalg.norm(pred - d_fd, axis=-1) / np.linalg.norm(d_fd, axis=-1)
            result["vs_replanning"][name] = {g: float(np.median(err[:, k])) for k, g in enumerate(groups)}
        result["replanning_response"] = {g: float(np.median(np.linalg.norm(d_fd[:, k], axis=-1)))
                                         for k, g in enumerate(groups)}
        print(f"against finite-difference re-planning ({len(pairs)} (segment, step) pairs, median relative error; "
              "‖Δa‖ per unit ‖δs‖: " + ", ".join(f"{g} {v:.3g}" for g, v in result["replanning_response"].items()) + ")")
        for name, row in result["vs_replanning"].items():
            print(f"  {name:>40}: " + ", ".join(f"{g} {v:.3f}" for g, v in row.items()), flush=True)

        # ---------------------------------------------------------------- deviation of the policy's input

        def policy_states(xi, v_prev, f_prev, goal, heading):
            st0 = execute.ExecState(q=xi.q[0], v_prev=v_prev, f_prev=f_prev, r=xi.r[0])
            vis = execute.visited_states(ch, cfg.policy, ecfg, setup.weights, state.policy, st0,
                                         jnp.tile(goal, (T, 1)), jnp.full((T,), heading))
            return jax.vmap(lambda q, r, v, f: observation.observe(ch, q, r, v, f, goal, heading))(
                vis.q[:T], vis.r[:T], vis.v_prev[:T], vis.f_prev[:T])

        s_pol = np.asarray(jax.jit(jax.vmap(policy_states))(x, params.ptask.v_prev, params.ptask.f_prev,
                                                             tasks.goal, tasks.heading))
        dev = s_pol - np.asarray(s_bar)
        norm_std = np.asarray(state.policy.norm.s_std)
        at = [k for k in (1, 5, 10, 20, 39) if k < T]
        rms_dev = lambda idx, k, unit: float(np.median(np.sqrt(np.mean((dev[:, k, idx] / unit) ** 2, -1))))  # noqa: E731
        result["deviation_noise_units"] = {g: {str(k): rms_dev(idx, k, cfg.sensor_noise) for k in at}
                                           for g, idx in groups.items()}
        result["deviation_normalised"] = {g: {str(k): rms_dev(idx, k, norm_std[idx]) for k in at}
                                          for g, idx in groups.items()}
        result["noise_normalised"] = {g: float(np.sqrt(np.mean((cfg.sensor_noise / norm_std[idx]) ** 2)))
                                      for g, idx in groups.items()}
        print(f"the policy's input off s̄ at steps {at} (units of σ_ε = {cfg.sensor_noise:g} / of the normaliser's σ_s):")
        for g in groups:
            a_ = " / ".join(f"{result['deviation_noise_units'][g][str(k)]:.3g}" for k in at)
            b_ = " / ".join(f"{result['deviation_normalised'][g][str(k)]:.3g}" for k in at)
            print(f"  {g:>8}: {a_}   |   {b_}   (σ_ε = {result['noise_normalised'][g]:.2g} σ_s)", flush=True)

    # ---------------------------------------------------------------- the ladder
    travel = np.asarray(tasks.goal) - evaluate.root_positions(ch, np.asarray(x.q[:, :1]))[:, 0]
    lateral = np.stack([-travel[:, 1], travel[:, 0], np.zeros(N)], 1)
    lateral /= np.linalg.norm(lateral, axis=1, keepdims=True) + 1e-12
    root = int(ch.root_dofs[0])
    kicks = np.zeros((N, ch.nv))
    kicks[:, root:root + 3] = args.kick * lateral

    def summarise(q):
        roots = evaluate.root_positions(ch, np.asarray(q))
        ref = evaluate.root_positions(ch, np.asarray(x.q))
        drift = np.linalg.norm(roots[..., :axes] - ref[..., :axes], axis=2)
        final = np.linalg.norm(roots[:, -1, :axes] - np.asarray(tasks.goal)[:, :axes], axis=1)
        row = {"drift_median": {str(k): float(np.median(drift[:, k])) for k in (5, 10, 20, 40) if k <= T},
               "final_distance_median": float(np.median(final)),
               "within_0.2m": float(np.mean(final <= 0.2))}
        if walker:
            row["fall_rate"] = float(np.mean(roots[..., 2].min(axis=1) / ch.standing_height < args.fall_ratio))
        return row

    def replay_all(gains, kick):
        def one(xi, v_prev, f_prev, goal, heading, sb, ab, g, kv):
            st0 = execute.ExecState(q=xi.q[0], v_prev=v_prev, f_prev=f_prev, r=xi.r[0])
            fb = None if g is None else (sb, g)
            k = None if kv is None else (jnp.asarray(args.kick_step), kv)
            return execute.replay(ch, ecfg, setup.weights, st0, ab, goal, heading, feedback=fb, kick=k).q
        axes_v = (0, 0, 0, 0, 0, 0, 0, None if gains is None else 0, None if kick is None else 0)
        return jax.jit(jax.vmap(one, in_axes=axes_v))(x, params.ptask.v_prev, params.ptask.f_prev, tasks.goal,
                                                       tasks.heading, s_bar, a_bar, gains, kick)

    def mpc_all(kick, iterations):
        def one(xi, p, kv):
            k = None if kv is None else (jnp.asarray(args.kick_step), kv)
            return mpc.mpc_rollout(pinned, ch, ecfg, setup.weights, xi, p, iterations, kick=k).q
        return jax.jit(jax.vmap(one, in_axes=(0, axes_p, None if kick is None else 0)))(x, params, kick)

    result["ladder"] = {}
    rows = ([] if args.skip_mpc else [(f"re-planning every step ({k} LM it.)", k) for k in args.mpc_iterations]) + [
        ("linear law, re-planning gains", g_replan), (f"linear law, paper λ={args.lam:g}", g_hard),
        ("linear law, stored gains", state.gains), ("open loop", None)]
    for disturbed in (False, True):
        kick = jnp.asarray(kicks) if disturbed else None
        label = f"kick {args.kick:g} m/s at step {args.kick_step}" if disturbed else "undisturbed"
        print(f"ladder, {label}: falls, drift after 5/10/20/40 steps (m), final distance (m), share within 0.2 m")
        for name, g in rows:
            t0 = time.perf_counter()
            q = mpc_all(kick, g) if isinstance(g, int) else replay_all(g, kick)
            row = summarise(q)
            row["seconds"] = time.perf_counter() - t0
            result["ladder"][f"{label}: {name}"] = row
            falls = f"falls {row['fall_rate']:.2f}, " if walker else ""
            drift = " / ".join(f"{v:.3f}" for v in row["drift_median"].values())
            print(f"  {name:>40}: {falls}drift {drift}, final {row['final_distance_median']:.3f}, "
                  f"within {row['within_0.2m']:.2f}  ({row['seconds']:.0f} s)", flush=True)
    run_analysis.write(args, "feedback_ladder.json", result)


if __name__ == "__main__":
    main()
