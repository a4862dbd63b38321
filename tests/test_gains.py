"""Feedback gains (gains.py) on the tiny hopper's augmented problem (CIO + coupling to a
random policy + proximal), T = 6, one memory unit.

Oracles:
  * the Woodbury form on the local band of Z = C_XX⁻¹ equals the direct dense form
    λ a_X (C_XX + λ s_Xᵀ s_X)⁻¹ s_Xᵀ with the full dense Hessian and full-width s_X, a_X
    (jacfwd of the whole trajectory's s and a): same algebra, rounding only → 1e-7;
  * central finite differences of *re-solving* the augmented problem with the soft
    constraint λ/2 ‖s^t(X) − s̄‖² added as an extra solver term, s̄ = s^t(X*) ± h e_k:
    - one Gauss–Newton step from X* (the definition in METHOD.md): X̃ is affine in s̄ up
      to the curvature of a(X), so FD agrees to O(h²) → 1e-5 relative;
    - the full nonlinear re-solve (slow mark; X* converged 300 more iterations, each
      perturbed problem re-solved 100 iterations, h = 1e-3): the gains use the
      Gauss–Newton Hessian, which lacks the residual curvature Σ r ∇²r of the true
      Hessian (large here: the random policy leaves big coupling residuals) → measured
      20 % relative, bound 30 % (a zero gain would be 100 %).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax import solver
from cio_jax.cio import problem
from cio_jax.cio.costs import CostParams, CostWeights
from cio_jax.joint import coupling, gains, observation, policy
from cio_jax.linalg import banded
from cio_jax.model import trajectory

T, NR, LAM, H = 6, 1, 1e2, 1e-4
T_CHECK = 3  # the time step whose gains are checked against re-solves


def _with_sbar(prob, ch):
    """prob + √(w λ) (s^t − s̄) at t = T_CHECK; params become (CouplingParams, s̄, w)."""
    terms = [dataclasses.replace(t, fn=lambda w, s, p, fn=t.fn: fn(w, s, p[0])) for t in prob.terms]

    def sbar_fn(w, s, p):
        cp, sbar, weight = p
        st, _ = observation.window_state_action(ch, w, coupling.context(cp), False)
        return jnp.sqrt(weight * LAM) * (st - sbar)

    terms.append(solver.WindowTerm("sbar", 3, (T_CHECK - 1,), sbar_fn))
    return dataclasses.replace(prob, terms=tuple(terms))


@pytest.fixture(scope="module")
def setup(hopper):
    ch = hopper
    pcfg = policy.PolicyConfig(hidden=8, layers=2)
    base = problem.make_problem(ch, T, NR)
    prob = coupling.augmented_problem(base, ch, pcfg)
    ds, da = observation.sizes(ch, NR)
    from cio_jax.cio import tasks
    task = jax.tree.map(lambda a: a[0], tasks.sample_tasks(ch, jax.random.PRNGKey(0), 1, distance=0.3))
    pol = policy.init(pcfg, jax.random.PRNGKey(1), ds, da)
    x0 = trajectory.standing(ch, task.q_init, T, NR)
    cp = coupling.CouplingParams(
        cost=CostParams(task, CostWeights(), jnp.asarray(1.0)),
        ptask=coupling.PolicyTask(jnp.zeros(ch.nv), jnp.zeros((ch.n_contacts, 3)), jnp.zeros(NR)),
        policy=pol, noise=jnp.zeros((T, ds)), gains=jnp.zeros((T, da, ds)), reference=x0,
        alpha=jnp.asarray(10.0), eta=jnp.asarray(1e-2))
    prob_s = _with_sbar(prob, ch)

    @jax.jit
    def run(x, sbar, weight, n, mu0):
        p = (cp, sbar, weight)
        st = solver.init(prob_s, x, p, mu0)
        return jax.lax.fori_loop(0, n, lambda i, s: solver.iterate(prob_s, s, p), st).x

    zero_sbar = jnp.zeros(ds)
    x_star = run(x0, zero_sbar, 0.0, 40, 1e-2)
    S, n = prob.n_steps, prob.tangent_size

    @jax.jit
    def analysis(x):
        factor = solver.hessian_factor(prob, x, cp)
        a_s = gains.feedback_gains(prob, ch, x, cp, factor, LAM)
        hess = banded.to_dense(solver.linearize(prob, x, cp).hessian) + 1e-8 * jnp.eye(S * n)

        def sa(delta):
            return coupling.state_action(ch, jax.vmap(prob.retract)(x, delta.reshape(S, n)), cp)

        js, ja = jax.jacfwd(sa)(jnp.zeros(S * n))  # [T, ds, S n], [T, da, S n]
        s_star, _ = coupling.state_action(ch, x, cp)
        return a_s, hess, js, ja, s_star

    @jax.jit
    def one_newton_step(x, sbars):
        """a^t after one undamped Gauss–Newton step of the s̄-augmented problem from x."""
        def one(sbar):
            p = (cp, sbar, 1.0)
            lin = solver.linearize(prob_s, x, p)
            dense = banded.to_dense(lin.hessian)
            delta = -jnp.linalg.solve(dense, lin.gradient.reshape(-1)).reshape(S, n)
            return coupling.state_action(ch, jax.vmap(prob_s.retract)(x, delta), cp)[1][T_CHECK]
        return jax.vmap(one)(sbars)

    a_s, hess, js, ja, s_star = analysis(x_star)
    return dict(ch=ch, prob=prob, cp=cp, x=x_star, a_s=a_s, hess=hess, js=js, ja=ja, s_star=s_star,
                run=run, analysis=analysis, one_newton_step=one_newton_step, ds=ds, da=da)


def test_shapes(setup):
    assert setup["a_s"].shape == (T, setup["da"], setup["ds"])
    assert np.all(np.isfinite(setup["a_s"]))


def test_woodbury_equals_direct(setup):
    for t in range(T):
        direct = gains.direct_gain(setup["hess"], setup["js"][t], setup["ja"][t], LAM)
        np.testing.assert_allclose(setup["a_s"][t], direct, rtol=1e-7, atol=1e-7 * np.abs(direct).max())


COMPONENTS = (0, 2, 5, 9, 12, 20)  # root x, z; rotation; a joint; memory/velocity; a force


def _perturbed(setup):
    s_t = setup["s_star"][T_CHECK]
    eye = jnp.eye(setup["ds"])[jnp.asarray(COMPONENTS)] * H
    return jnp.concatenate([s_t + eye, s_t - eye])


def test_gains_match_one_newton_step_resolve(setup):
    a = setup["one_newton_step"](setup["x"], _perturbed(setup))
    k = len(COMPONENTS)
    fd = np.asarray((a[:k] - a[k:]) / (2 * H)).T
    ours = np.asarray(setup["a_s"][T_CHECK])[:, COMPONENTS]
    np.testing.assert_allclose(ours, fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


@pytest.mark.slow
def test_gains_match_full_resolve(setup):
    """Converge further first (the module's X* has 40 iterations), then FD of full re-solves."""
    ch, cp, run = setup["ch"], setup["cp"], setup["run"]
    x = run(setup["x"], jnp.zeros(setup["ds"]), 0.0, 300, 1e-2)
    a_s, _, _, _, s_star = setup["analysis"](x)
    s_t = s_star[T_CHECK]
    cols = []
    for k in COMPONENTS:
        e = jnp.zeros(setup["ds"]).at[k].set(1e-3)
        a_p = coupling.state_action(ch, run(x, s_t + e, 1.0, 100, 1e-6), cp)[1][T_CHECK]
        a_m = coupling.state_action(ch, run(x, s_t - e, 1.0, 100, 1e-6), cp)[1][T_CHECK]
        cols.append((a_p - a_m) / 2e-3)
    fd = np.stack(cols, axis=1)
    ours = np.asarray(a_s[T_CHECK])[:, COMPONENTS]
    rel = np.linalg.norm(ours - fd) / np.linalg.norm(fd)
    # measured 0.20 here (a zero gain would be 1.0): the Gauss–Newton/true-Hessian gap
    assert rel < 0.3, rel
