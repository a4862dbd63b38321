"""The banded Levenberg–Marquardt solver on the tiny hopper (nv = 8, C = 2, T = 4, S = 5,
tangent n = 14 per step, 70 in all).

Oracles:
  * central finite differences (FD) of `solver.cost` and of the stacked residual vector,
    through `problem.retract` in the tangent space (gradient and Gauss–Newton Hessian);
  * the dense JᵀJ and Jᵀr from `jax.jacfwd` of the stacked residual w.r.t. the full
    tangent [S·n], built here with our own windowing (not the solver's);
  * a dense Gauss–Newton step −(JᵀJ)⁻¹Jᵀr (numpy solve) against `solver.iterate`;
  * `jax.vmap(solver.solve)` against each task solved alone.
Compile time dominates: each jitted function is built once in a module fixture.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cio_jax import banded, problem, solver, tasks
from cio_jax.costs import CostParams, CostWeights
from cio_jax.trajectory import Trajectory

T = 4
ITERATIONS = 10
FD_EPS = 1e-6

# Which weights scale which term (costs.py); zeroing all others isolates one term's
# residual rows, Jacobian and cost without recompiling (weights are pytree leaves).
TERM_WEIGHTS = {
    "initial": {"initial"},
    "dynamics": {"root", "torque", "penetration", "complementarity", "friction", "slip", "acceleration"},
    "step": {"force", "limits", "height", "upright", "memory"},
    "final": {"goal", "heading", "final_velocity"},
}


def only(term: str) -> CostWeights:
    base = CostWeights()
    return dataclasses.replace(base, **{f.name: 0.0 for f in dataclasses.fields(base)
                                        if f.name not in TERM_WEIGHTS[term]})


def stacked_residual(prob, x, params, delta):
    """All residuals [m] at x ⊕ delta (delta [S, n]), concatenated term by term, windows
    cut here independently of solver._windows."""
    moved = jax.vmap(prob.retract)(x, delta)
    out = []
    for term in prob.terms:
        idx = np.asarray(term.starts)[:, None] + np.arange(term.width)[None, :]
        windows = jax.tree.map(lambda a: a[idx], moved)
        out.append(jax.vmap(lambda w: term.fn(w, params))(windows).reshape(-1))
    return jnp.concatenate(out)


def _random_point(ch, rng):
    """A trajectory away from every kink of the costs (contact heights, normal forces,
    friction cone, joint limits), so central FD with step 1e-6 sees a smooth function."""
    S, mg = T + 1, ch.total_mass * 9.81
    dq = 0.03 * rng.normal(size=(S, ch.nv))
    q = np.stack([_integrate(ch, ch.reference_qpos, d) for d in dq])
    f = mg / 2 * np.concatenate([0.5 * rng.normal(size=(S, ch.n_contacts, 2)),
                                 1 + 0.5 * rng.normal(size=(S, ch.n_contacts, 1))], axis=-1)
    # distance of every kink argument from zero (MuJoCo kinematics, not ours)
    d = mujoco.MjData(ch.mj_model)
    for qt in q[1:-1]:
        d.qpos[:] = qt
        mujoco.mj_kinematics(ch.mj_model, d)
        assert np.all(np.abs(d.site_xpos[:, 2]) > 1e-3)
    fn, ft = f[1:-1, :, 2], np.linalg.norm(f[1:-1, :, :2], axis=-1)
    assert np.all(np.abs(fn) > 1e-3 * mg) and np.all(np.abs(ft - ch.spec.friction * fn) > 1e-3 * mg)
    lim = ch.limited_range
    ql = q[:, ch.limited_qpos]
    assert np.all(np.abs(ql - lim[:, 0]) > 1e-3) and np.all(np.abs(ql - lim[:, 1]) > 1e-3)
    return Trajectory(q=jnp.asarray(q), f=jnp.asarray(f), r=jnp.zeros((S, 0)))


def _integrate(ch, q, dq):
    out = np.array(q)
    mujoco.mj_integratePos(ch.mj_model, out, dq, 1.0)
    return out


@pytest.fixture(scope="module")
def setup(hopper):
    ch = hopper
    prob = problem.make_problem(ch, T)
    tk = tasks.sample_tasks(ch, jax.random.PRNGKey(0), 3, distance=0.3)
    task0 = jax.tree.map(lambda a: a[0], tk)
    params = CostParams(task0, CostWeights(), jnp.asarray(0.5))  # exercise physics_scale
    x_rand = _random_point(ch, np.random.default_rng(0))
    S, n = prob.n_steps, prob.tangent_size

    linearize = jax.jit(lambda x, p: solver.linearize(prob, x, p))

    def probe(x, p, delta):  # everything the FD oracles need, at x ⊕ delta
        moved = solver.retract_all(prob, x, delta)
        return stacked_residual(prob, x, p, delta), solver.cost(prob, moved, p), solver.term_costs(prob, moved, p)

    probe_batch = jax.jit(jax.vmap(probe, in_axes=(None, None, 0)))
    jac_dense = jax.jit(lambda x, p: jax.jacfwd(lambda d: stacked_residual(prob, x, p, d))(jnp.zeros((S, n))))
    iterate = jax.jit(lambda s, p: solver.iterate(prob, s, p))
    return dict(ch=ch, prob=prob, tasks=tk, params=params, x_rand=x_rand, S=S, n=n,
                linearize=linearize, probe_batch=probe_batch, jac_dense=jac_dense, iterate=iterate)


def _probe_at(setup, x, params):
    """(r [m], cost) at x, through the same compiled batch as the FD (same batch size:
    a batch of 1 would compile again)."""
    S, n = setup["S"], setup["n"]
    r, c, _ = setup["probe_batch"](x, params, jnp.zeros((1 + 2 * S * n, S, n)))
    return np.asarray(r[0]), float(c[0])


def _fd(setup, x, params):
    """Central FD along every tangent coordinate: (r0 [m], cost0, term costs at 0,
    J_fd [m, S·n], dcost_fd [S·n])."""
    S, n = setup["S"], setup["n"]
    eye = np.eye(S * n).reshape(S * n, S, n) * FD_EPS
    deltas = jnp.asarray(np.concatenate([np.zeros((1, S, n)), eye, -eye]))
    r, c, tc = setup["probe_batch"](x, params, deltas)
    r, c = np.asarray(r), np.asarray(c)
    k = S * n
    jac = ((r[1:k + 1] - r[k + 1:]) / (2 * FD_EPS)).T
    grad = (c[1:k + 1] - c[k + 1:]) / (2 * FD_EPS)
    return r[0], c[0], {name: float(v[0]) for name, v in tc.items()}, jac, grad


def _rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


@pytest.fixture(scope="module")
def fd_all(setup):
    return _fd(setup, setup["x_rand"], setup["params"])


def test_cost_is_half_squared_stacked_residual(setup, fd_all):
    # Three independent sums of the same numbers: linearize's, cost's and ours (½‖r‖²),
    # and cost = Σ term_costs. Summation order only: 1e-12 relative.
    r0, c0, tc0, _, _ = fd_all
    lin = setup["linearize"](setup["x_rand"], setup["params"])
    np.testing.assert_allclose(c0, 0.5 * r0 @ r0, rtol=1e-12)
    np.testing.assert_allclose(float(lin.cost), c0, rtol=1e-12)
    np.testing.assert_allclose(sum(tc0.values()), c0, rtol=1e-12)
    assert set(tc0) == set(TERM_WEIGHTS)


@pytest.mark.parametrize("term", [None, *TERM_WEIGHTS])
def test_gradient_and_hessian_match_finite_differences(setup, fd_all, term):
    # Per term (other weights zeroed: the linearisation of that term alone) and for all
    # terms together. Central FD with ε = 1e-6 in float64: truncation O(ε²) ≈ 1e-12 and
    # rounding ≈ 1e-16·|C|/ε ≈ 1e-10·|C| per entry, so relative (norm) errors ~1e-8;
    # tolerances: gradient Jᵀr vs FD of solver.cost 1e-5 (the brief), Gauss–Newton
    # Hessian JᵀJ vs J_fdᵀ J_fd 1e-6. A wrong Jacobian entry or a too-tight tangent mask
    # is an O(1) relative error in at least one term.
    params = setup["params"]
    if term is None:
        r0, c0, tc0, jac_fd, grad_fd = fd_all
    else:
        params = params._replace(weights=only(term))
        r0, c0, tc0, jac_fd, grad_fd = _fd(setup, setup["x_rand"], params)
        # the weight mask isolates exactly this term
        assert tc0[term] > 0 and all(v == 0 for k, v in tc0.items() if k != term)
    lin = setup["linearize"](setup["x_rand"], params)
    grad = np.asarray(lin.gradient).reshape(-1)
    hess = np.asarray(banded.to_dense(lin.hessian))
    assert np.linalg.norm(grad) > 0
    assert _rel(grad, grad_fd) < 1e-5, _rel(grad, grad_fd)
    assert _rel(grad, jac_fd.T @ r0) < 1e-6
    assert _rel(hess, jac_fd.T @ jac_fd) < 1e-6, _rel(hess, jac_fd.T @ jac_fd)


@pytest.fixture(scope="module")
def dense(setup):
    """Dense J [m, S·n] (jax.jacfwd of our stacked residual) and r [m] at x_rand."""
    x, params = setup["x_rand"], setup["params"]
    S, n = setup["S"], setup["n"]
    jac = np.asarray(setup["jac_dense"](x, params)).reshape(-1, S * n)
    return jac, _probe_at(setup, x, params)[0]


def test_banded_hessian_equals_dense_jtj(setup, dense):
    # Both sides are exact forward-mode derivatives of the same residuals; only the
    # summation order of JᵀJ differs: 1e-10 relative (Frobenius), and entrywise within
    # 1e-10 of the largest entry. Blocks farther than the bandwidth 2 from the diagonal
    # are exactly zero in the dense JᵀJ (structural zeros of J: windows of ≤ 3 steps).
    jac, r = dense
    S, n = setup["S"], setup["n"]
    lin = setup["linearize"](setup["x_rand"], setup["params"])
    hess = np.asarray(banded.to_dense(lin.hessian))
    jtj = jac.T @ jac
    assert setup["prob"].bandwidth == 2
    assert _rel(hess, jtj) < 1e-10
    np.testing.assert_allclose(hess, jtj, rtol=0, atol=1e-10 * np.abs(jtj).max())
    blocks = jtj.reshape(S, n, S, n)
    for k in range(S):
        for j in range(S):
            if abs(k - j) > 2:
                assert np.all(blocks[k, :, j, :] == 0.0)
    np.testing.assert_allclose(np.asarray(lin.gradient).reshape(-1), jac.T @ r,
                               rtol=0, atol=1e-10 * np.abs(jac.T @ r).max())


def test_undamped_step_equals_dense_gauss_newton(setup, dense):
    # One LM iteration with μ = 1e-10 from x_rand against the dense Gauss–Newton step
    # δ = −(JᵀJ)⁻¹ Jᵀ r (numpy solve of the jacfwd normal equations). The damping shifts
    # δ by ~μ·‖(JᵀJ)⁻¹‖·‖δ‖; the rounding of both solves by ~cond(JᵀJ)·eps; the bound is
    # set from the measured condition number (asserted below): ‖Δδ‖ ≤ 1e-6·‖δ‖.
    jac, r = dense
    S, n = setup["S"], setup["n"]
    x, params = setup["x_rand"], setup["params"]
    jtj, jtr = jac.T @ jac, jac.T @ r
    cond = np.linalg.cond(jtj)
    assert cond < 1e9, cond
    delta = -np.linalg.solve(jtj, jtr).reshape(S, n)
    x_dense = solver.retract_all(setup["prob"], x, jnp.asarray(delta))
    c_dense = _probe_at(setup, x_dense, params)[1]

    state = solver.SolverState(x=x, cost=jnp.asarray(np.inf), mu=jnp.asarray(1e-10),
                               gradient_norm=jnp.asarray(np.inf), accepted=jnp.asarray(True))
    new = setup["iterate"](state, params)
    c0 = 0.5 * r @ r
    # LM accepts a step iff it lowers the cost; the dense step decides the same way.
    assert bool(new.accepted) == (c_dense < c0)
    if bool(new.accepted):
        # same trajectory: compare the tangent from x to each result
        ours = np.asarray(jax.vmap(lambda a, b: _tangent(setup, a, b))(x, new.x))
        assert _rel(ours, delta) < 1e-6, _rel(ours, delta)
        np.testing.assert_allclose(float(new.cost), c_dense, rtol=1e-8)
    else:
        np.testing.assert_array_equal(np.asarray(new.x.q), np.asarray(x.q))
        assert float(new.mu) == pytest.approx(4e-10)


def _tangent(setup, a, b):
    from cio_jax import configuration

    ch = setup["ch"]
    return jnp.concatenate([configuration.difference(ch, a.q, b.q), (b.f - a.f).reshape(-1), b.r - a.r])


@pytest.fixture(scope="module")
def solved(setup):
    """3 tasks from the standing start: vmap(solve), and each task alone (the same LM
    iterations, one task at a time, through the jitted `iterate`)."""
    ch, prob, tk = setup["ch"], setup["prob"], setup["tasks"]
    weights, scale = CostWeights(), jnp.asarray(1.0)
    x0 = problem.initial_trajectories(ch, tk, T)
    batched = jax.jit(jax.vmap(lambda x, t: solver.solve(prob, x, CostParams(t, weights, scale), ITERATIONS)))
    sol = batched(x0, tk)
    alone = []
    for i in range(3):
        params = CostParams(jax.tree.map(lambda a: a[i], tk), weights, scale)
        state = solver.SolverState(x=jax.tree.map(lambda a: a[i], x0), cost=jnp.asarray(np.inf),
                                   mu=jnp.asarray(1e-2), gradient_norm=jnp.asarray(np.inf),
                                   accepted=jnp.asarray(True))
        history = []
        for _ in range(ITERATIONS):
            state = setup["iterate"](state, params)
            history.append(float(state.cost))
        alone.append((state, np.array(history), params))
    return x0, sol, alone


def test_vmap_solve_equals_each_task_alone(setup, solved):
    # Batched and unbatched runs do the same float64 arithmetic up to XLA's batching of
    # reductions (~1e-15 relative); accept/reject decisions are far from ties here
    # (cost changes ≫ 1e-12), so trajectories agree to 1e-8 relative after 10 iterations.
    _, sol, alone = solved
    for i, (state, history, params) in enumerate(alone):
        np.testing.assert_allclose(sol.cost_history[i], history, rtol=1e-8)
        np.testing.assert_allclose(float(sol.cost[i]), float(state.cost), rtol=1e-8)
        for a, b in zip(jax.tree.leaves(jax.tree.map(lambda a: a[i], sol.x)), jax.tree.leaves(state.x)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-8, atol=1e-8)
        # the returned factor is that of JᵀJ + 1e-8 I at the solution (banded.cholesky of
        # our own linearisation there): 1e-8 relative to its largest entry
        lin = setup["linearize"](state.x, params)
        ref = banded.to_dense(banded.cholesky(banded.add_diagonal(lin.hessian, 1e-8)))
        got = banded.to_dense(jax.tree.map(lambda a: a[i], sol.hessian_factor))
        np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=0, atol=1e-8 * np.abs(ref).max())
    # the three tasks really are different problems
    assert len({round(float(c), 6) for c in sol.cost}) == 3


def test_cost_history_never_increases(solved):
    # LM only accepts decreasing steps. A rejected step records linearize's cost of the
    # unchanged x, computed by a different summation than cost() of the accepted one, so
    # equal costs may differ by rounding: allow increases of 1e-12 relative, no more.
    # And the solver makes progress: the final cost is below 90 % of the start.
    x0, sol, _ = solved
    for hist in np.asarray(sol.cost_history):
        assert np.all(np.diff(hist) <= 1e-12 * np.abs(hist[:-1])), hist
    for i in range(3):
        assert float(sol.cost[i]) == float(sol.cost_history[i, -1])
    assert np.all(np.asarray(sol.cost_history[:, -1]) < 0.9 * np.asarray(sol.cost_history[:, 0]))


@pytest.mark.parametrize("horizon", [1, 0, -3, 2.0, "4", None])
def test_make_problem_rejects_bad_horizon(hopper, horizon):
    with pytest.raises(ValueError, match=r"horizon: must be an integer >= 2 steps, got "):
        problem.make_problem(hopper, horizon)


def test_make_problem_structure(hopper):
    # The documented layout (problem.py): S = T + 1 steps, tangent nv + 3C + nr,
    # initial {0}, dynamics {0 … T−2}, step {0 … T}, final {T−1}; bandwidth 2. T = 2 is
    # the smallest horizon and must be accepted. No compile: structure only.
    for horizon in (2, 5):
        prob = problem.make_problem(hopper, horizon, n_memory=3)
        assert prob.n_steps == horizon + 1
        assert prob.tangent_size == hopper.nv + 3 * hopper.n_contacts + 3
        starts = {t.name: t.starts for t in prob.terms}
        assert starts == {"initial": (0,), "dynamics": tuple(range(horizon - 1)),
                          "step": tuple(range(horizon + 1)), "final": (horizon - 1,)}
        assert prob.bandwidth == 2
    with pytest.raises(ValueError, match=r"n_memory: must be an integer >= 0"):
        problem.make_problem(hopper, 4, n_memory=-1)
