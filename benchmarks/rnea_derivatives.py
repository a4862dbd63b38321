"""The dynamics term's Jacobian with analytic RNEA derivatives against forward mode.

`physics.step_features`' custom JVP forms ∂τ/∂q, ∂τ/∂q̇ (and the contact points' position
and velocity derivatives in q) analytically (`rnea_derivatives`, `feature_derivatives`).
The old rule pushed nq + nv forward-mode directions through the whole pass
(`jax.jacfwd` of `physics._features` in q and in q̇); it lives on here, as the oracle and
the baseline. For each character, N = `--tasks` tasks of cio-optimize's experiment,
T = `--horizon`, trajectories from the standing initialisation moved by a small random
tangent (the values do not change the work): `solver.term_jacobian` of the dynamics term
over the N tasks (`devices.over_tasks`, in the solver's chunks), old rule then new, compile time apart, medians of
`--repeats` calls after one warm-up, each ended by `jax.block_until_ready`; then both again
alternating call by call (`--repeats` pairs: on a shared machine the load then falls on
both alike), and the largest difference of the two Jacobians relative to their largest
entry. A third rule whose tangents are zeros gives the floor: the cost of the term's
forward mode through the retraction, the velocity differences and the cost terms, which
no derivative of the physics can remove; above it is the physics derivatives' own cost.

    python benchmarks/rnea_derivatives.py --characters biped swimmer --tasks 32 --horizon 40
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import statistics
import time

from timing import timed


def jacfwd_step_features():
    """`physics.step_features` with the pre-analytic custom JVP: jacfwd in q and in q̇."""
    import functools

    import jax
    import jax.numpy as jnp
    from jax.custom_derivatives import SymbolicZero

    from cio_jax.model import physics, rnea_derivatives

    @functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
    def step_features(ch, q, qvel, qacc, f, v_next):
        return physics._features(ch, q, qvel, qacc, f, v_next)

    def jvp(ch, primals, tangents):
        q, qvel, qacc, f, v_next = primals
        dq, dqvel, dqacc, df, dv_next = tangents
        active = [not isinstance(t, SymbolicZero) for t in tangents]
        tau, pos, kin = physics._tau(ch, q, qvel, qacc, f)
        out = (tau, pos, physics._contact_velocities(ch, kin, pos, v_next))
        dtau, dpos, dvel = (jnp.zeros_like(o) for o in out)
        if active[0]:
            jac_q = jax.jacfwd(lambda x: physics._features(ch, x, qvel, qacc, f, v_next))(q)
            dtau, dpos, dvel = dtau + jac_q[0] @ dq, dpos + jac_q[1] @ dq, dvel + jac_q[2] @ dq
        if active[1]:
            dtau = dtau + jax.jacfwd(lambda x: physics._features(ch, q, x, qacc, f, v_next)[0])(qvel) @ dqvel
        if active[2]:
            dtau = dtau + rnea_derivatives.mass_matrix(ch, kin) @ dqacc
        if ch.n_contacts and (active[3] or active[4]):
            jac = physics.contact_jacobians(ch, kin, pos)
            if active[3]:
                dtau = dtau - jnp.einsum("cvk,ck->v", jac, df)
            if active[4]:
                dvel = dvel + jnp.einsum("cvk,v->ck", jac, dv_next)
        return out, (dtau, dpos, dvel)

    step_features.defjvp(jvp, symbolic_zeros=True)
    return step_features


def zero_step_features():
    """`physics.step_features` whose tangents are zeros (kept live by the tangent of q): the
    floor, what the term's Jacobian costs without any physics derivative."""
    import functools

    import jax
    import jax.numpy as jnp

    from cio_jax.model import physics

    @functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
    def step_features(ch, q, qvel, qacc, f, v_next):
        return physics._features(ch, q, qvel, qacc, f, v_next)

    def jvp(ch, primals, tangents):
        out = physics._features(ch, *primals)
        return out, tuple(jnp.zeros_like(o) + 0.0 * jnp.sum(tangents[0]) for o in out)

    step_features.defjvp(jvp)
    return step_features


@contextlib.contextmanager
def rule(replacement):
    """`physics.step_features` replaced by `replacement` while tracing inside."""
    from cio_jax.model import physics

    new = physics.step_features
    physics.step_features = replacement
    try:
        yield
    finally:
        physics.step_features = new


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--characters", nargs="+", default=["biped", "swimmer"])
    ap.add_argument("--tasks", type=int, default=32)
    ap.add_argument("--horizon", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="benchmarks/results/rnea_derivatives.json")
    args = ap.parse_args()

    import cio_jax  # noqa: F401  (XLA flags: host devices) before JAX starts
    from cio_jax.config.build import build_weights, compose
    from cio_jax.config.runtime import configure_jax

    configure_jax(compose("optimize", ["experiment=biped"]).x64, None)
    import jax
    import jax.numpy as jnp

    from cio_jax import devices, solver
    from cio_jax.cio import problem, tasks
    from cio_jax.cio.costs import CostParams
    from cio_jax.model.character import load_character
    from cio_jax.model.characters import spec_by_name

    results = {"tasks": args.tasks, "horizon": args.horizon, "repeats": args.repeats, "characters": {}}
    for name in args.characters:
        cfg = compose("optimize", [f"experiment={name}"])
        ch = load_character(spec_by_name(name))
        weights = build_weights(cfg.weights)
        task_data = tasks.sample_tasks(ch, jax.random.PRNGKey(0), args.tasks, cfg.distance, cfg.max_heading_offset_deg)
        prob = problem.make_problem(ch, args.horizon)
        x = problem.initial_trajectories(ch, task_data, args.horizon)
        dtype = task_data.goal.dtype
        delta = 0.05 * jax.random.normal(jax.random.PRNGKey(1), (args.tasks, args.horizon + 1, prob.tangent_size), dtype)
        x = jax.jit(devices.over_tasks(lambda xx, d: solver.retract_all(prob, xx, d)))(x, delta)
        term = next(t for t in prob.terms if t.name == "dynamics")
        one = jnp.asarray(1.0, dtype)

        def jacobian():  # a new function for each rule: jit caches traces by function
            return devices.over_tasks(lambda xx, task: solver.term_jacobian(prob, term, xx, CostParams(task, weights, one)),
                                      working_set=solver.task_working_set(prob))  # chunked as the solver is

        print(f"{name}: N={args.tasks}, T={args.horizon}, nq={ch.nq}, nv={ch.nv}, {len(term.starts)} windows "
              f"per task, {len(jax.devices())} device(s)", flush=True)
        with rule(jacfwd_step_features()):
            old, old_fn = timed("dynamics jacobian, jacfwd", jacobian(), (x, task_data), args.repeats)
        new, new_fn = timed("dynamics jacobian, analytic", jacobian(), (x, task_data), args.repeats)
        with rule(zero_step_features()):
            floor, floor_fn = timed("  floor: no physics derivatives", jacobian(), (x, task_data), args.repeats)
        # then all again, alternating call by call, so that a shared machine's load falls on each alike
        times = {"jacfwd": [], "analytic": [], "floor": []}
        for _ in range(args.repeats):
            for key, compiled in (("jacfwd", old_fn), ("analytic", new_fn), ("floor", floor_fn)):
                t0 = time.perf_counter()
                jax.block_until_ready(compiled(x, task_data))
                times[key].append(time.perf_counter() - t0)
        for key, row in (("jacfwd", old), ("analytic", new), ("floor", floor)):
            row["alternating_median_s"] = statistics.median(times[key])
        j_old, j_new = old_fn(x, task_data)[1], new_fn(x, task_data)[1]
        diff = float(jnp.max(jnp.abs(j_old - j_new)) / jnp.max(jnp.abs(j_old)))
        physics_old = old["alternating_median_s"] - floor["alternating_median_s"]
        physics_new = new["alternating_median_s"] - floor["alternating_median_s"]
        row = {"nq": ch.nq, "nv": ch.nv, "jacfwd": old, "analytic": new, "floor": floor,
               "speedup": old["median_s"] / new["median_s"],
               "speedup_alternating": old["alternating_median_s"] / new["alternating_median_s"],
               "speedup_of_the_physics_part": physics_old / physics_new,
               "max_relative_difference": diff}
        print(f"{name}: alternating medians {old['alternating_median_s'] * 1e3:.1f} ms (jacfwd) against "
              f"{new['alternating_median_s'] * 1e3:.1f} ms (analytic); speed-up {row['speedup']:.2f}x "
              f"(one after the other), {row['speedup_alternating']:.2f}x (alternating); the Jacobians differ "
              f"by {diff:.1e} of their largest entry", flush=True)
        print(f"{name}: floor {floor['alternating_median_s'] * 1e3:.1f} ms; above it the physics derivatives cost "
              f"{physics_old * 1e3:.1f} ms (jacfwd) against {physics_new * 1e3:.1f} ms (analytic): "
              f"{row['speedup_of_the_physics_part']:.2f}x", flush=True)
        results["characters"][name] = row
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
