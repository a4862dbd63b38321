"""What a residual term's Jacobian costs against its residual alone, and against the number of
forward-mode directions pushed through it.

On the coupled outer step's inputs (`outer_step_parts.coupled_inputs`: cio-train's config,
the state past the warm-up, so the policy terms are live), for every term of the augmented
problem over all N tasks: the residual pass alone, the Jacobian (`solver.term_jacobian`,
forward mode over the term's live tangent entries) and their ratio. Then, for the term
named by `--term` (default: the dynamics), the Jacobian restricted to the first k of its
directions for each k of `--directions`: how the cost grows with the number of directions.
If it grows slowly, the pass is bound by the number of small operations, not by the
arithmetic of each direction, and derivatives that need fewer directions (analytic RNEA
derivatives, about two passes' worth) cannot be much cheaper than pushing all of them.
Finally the parts of the dynamics' custom JVP (`physics.step_features`) on the states of
every window: the primal pass, the Jacobian in q (nq directions through the whole pass),
in q̇ (nv directions), the mass matrix, and the whole JVP.

    python benchmarks/jacobian_directions.py --repeats 5 -- experiment=swimmer
"""

from __future__ import annotations

import argparse

import numpy as np
from outer_step_parts import coupled_inputs, write
from timing import timed


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--term", default="dynamics")
    ap.add_argument("--directions", type=int, nargs="+", default=[1, 2, 4, 8, 16, 0],
                    help="directions pushed (0: all of the term's live directions)")
    ap.add_argument("--out", default="benchmarks/results/jacobian_directions.json")
    ap.add_argument("overrides", nargs="*", help="cio-train overrides, e.g. experiment=swimmer")
    args = ap.parse_args()

    setup, state, params, _ = coupled_inputs(list(args.overrides))
    import jax
    import jax.numpy as jnp

    from cio_jax.joint import outer
    from cio_jax.solver import least_squares as ls

    prob = setup.problem
    x = state.x

    def over_tasks(fn):
        return lambda xx, pp: jax.vmap(fn, in_axes=(0, outer.PARAM_AXES))(xx, pp)

    terms = {}
    for term in prob.terms:
        res = timed(f"{term.name} residual", over_tasks(lambda xi, p, t=term: ls._term_residuals(prob, t, xi, p)),
                    (x, params), args.repeats)[0]
        jac = timed(f"{term.name} jacobian", over_tasks(lambda xi, p, t=term: ls.term_jacobian(prob, t, xi, p)),
                    (x, params), args.repeats)[0]
        n_dir = int(sum(ls._live_lengths(term, prob.tangent_size))) if term.tangent_mask is None else \
            int(np.asarray(term.tangent_mask).sum())
        terms[term.name] = {"residual": res, "jacobian": jac, "directions": n_dir,
                            "ratio": jac["median_s"] / res["median_s"]}

    term = next(t for t in prob.terms if t.name == args.term)
    n, w = prob.tangent_size, term.width
    mask = np.ones((w, n), bool) if term.tangent_mask is None else np.asarray(term.tangent_mask, bool)
    active = np.flatnonzero(mask.reshape(-1))
    dtype = jax.tree.leaves(x)[0].dtype
    curve = []
    for k in args.directions:
        k = active.size if k == 0 else min(k, active.size)

        spread = np.full(w * n, k)  # reduced -> full tangent by a gather, as the solver does
        spread[active[:k]] = np.arange(k)

        def jac_k(xi, p, k=k, spread=spread):
            starts = np.asarray(term.starts, np.int32)
            windows = ls._windows(xi, starts, w)

            def one(window, s):
                def residual(reduced):
                    full = jnp.concatenate([reduced, jnp.zeros(1, dtype)])[spread].reshape(w, n)
                    moved = jax.vmap(prob.retract)(window, full)
                    return term.fn(moved, s, p)
                return jax.jacfwd(residual)(jnp.zeros(k, dtype))

            return jax.vmap(one)(windows, jnp.asarray(starts))

        row = timed(f"{term.name} {k:3d} directions", over_tasks(jac_k), (x, params), args.repeats)[0]
        curve.append({"directions": k, **row})
    parts = step_feature_parts(setup.ch, x, args.repeats)
    base = terms[args.term]["residual"]["median_s"]
    for row in curve:
        row["ratio_to_residual"] = row["median_s"] / base
    write(args.out, {"overrides": list(args.overrides), "n_segments": int(state.mu.shape[0]),
                     "terms": terms, "direction_curve": {"term": args.term, "rows": curve},
                     "step_features_jvp": parts})


def step_feature_parts(ch, x, repeats):
    """Times of the pieces of `physics.step_features`' JVP on every window's middle state."""
    import jax
    import jax.numpy as jnp

    from cio_jax.model import configuration, physics, rigid_body, rnea_derivatives

    q0, q1, q2 = x.q[:, :-2], x.q[:, 1:-1], x.q[:, 2:]
    diff = jax.vmap(jax.vmap(lambda a, b: configuration.difference(ch, a, b)))
    v_prev, v_next = diff(q0, q1) / ch.dt, diff(q1, q2) / ch.dt
    flat = lambda a: a.reshape(a.shape[0] * a.shape[1], *a.shape[2:])  # noqa: E731  (explicit: f may be empty)
    args = tuple(flat(a) for a in (q1, v_prev, (v_next - v_prev) / ch.dt, x.f[:, 1:-1], v_next))
    features = lambda *z: physics._features(ch, *z)  # noqa: E731
    pieces = {
        "primal": lambda q, v, a, f, w: features(q, v, a, f, w),
        "jacobian in q": lambda q, v, a, f, w: jax.jacfwd(lambda y: features(y, v, a, f, w))(q),
        "jacobian in qvel": lambda q, v, a, f, w: jax.jacfwd(lambda y: features(q, y, a, f, w)[0])(v),
        "mass matrix": lambda q, v, a, f, w: rnea_derivatives.mass_matrix(ch, rigid_body.kinematics(ch, q)),
        "whole jvp": lambda q, v, a, f, w: jax.jvp(lambda *z: physics.step_features(ch, *z),
                                                     (q, v, a, f, w), (q, v, a, f, w)),
    }
    return {name: timed(f"step_features {name}", lambda *z, fn=fn: jax.vmap(fn)(*z), args, repeats)[0]
            for name, fn in pieces.items()} | {"states": int(args[0].shape[0]), "nq": ch.nq, "nv": ch.nv,
                                               "dtype": str(jnp.asarray(args[0]).dtype)}


if __name__ == "__main__":
    main()
