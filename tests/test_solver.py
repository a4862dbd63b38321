"""The banded Levenberg–Marquardt solver on the tiny hopper (nv = 8, C = 2, T = 4, S = 5,
tangent n = 14 per step, 70 in all).

Oracles:
  * central finite differences (FD) of `solver.cost` and of the stacked residual vector,
    through `problem.retract` in the tangent space (gradient and Gauss–Newton Hessian);
  * the dense JᵀJ and Jᵀr from `jax.jacfwd` of the stacked residual w.r.t. the full
    tangent [S·n], built here with our own windowing (not the solver's);
  * a dense Gauss–Newton step −(JᵀJ)⁻¹Jᵀr (numpy solve);
  * `jax.vmap(solver.solve)` against each task solved alone.
Compile time dominates (20–70 s per jitted function cold, on 2 shared cores): each is
built once in the module fixture `setup`; the vmap(solve) comparison (another 2–4 min)
is marked slow (`pytest -m slow tests/test_solver.py`).
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cio_jax import solver
from cio_jax.cio import costs, problem, tasks
from cio_jax.cio.costs import CostParams, CostWeights
from cio_jax.linalg import banded
from cio_jax.model import configuration
from cio_jax.model.trajectory import Trajectory

T = 4
ITERATIONS = 10
FD_EPS = 1e-6

# Which weights scale which term (costs.py); zeroing all others isolates one term's
# residual rows, Jacobian and cost without recompiling (weights are pytree leaves).
TERM_WEIGHTS = {
    "initial": {"initial"},
    "dynamics": {"root", "torque", "penetration", "complementarity", "friction", "slip", "scuff",
                 "flight", "clearance",
                 "acceleration"},
    "step": {"force", "progress", "limits", "height", "upright", "memory"},
    "final": {"goal", "heading", "final_velocity", "final_stance"},
}
# Contact heights where a cost term has a kink (min/max switch): FD must stay clear.
HEIGHT_KINKS = (0.0, getattr(costs, "SCUFF_HEIGHT", 0.04))


def only(term: str) -> CostWeights:
    base = CostWeights()
    return dataclasses.replace(base, **{f.name: 0.0 for f in dataclasses.fields(base)
                                        if f.name not in TERM_WEIGHTS[term]})


def _term_windows(prob, term, x):
    idx = np.asarray(term.starts)[:, None] + np.arange(term.width)[None, :]
    return jax.tree.map(lambda a: a[idx], x), jnp.asarray(term.starts, jnp.int32)


def stacked_residual(prob, x, params, delta):
    """All residuals [m] at x ⊕ delta (delta [S, n]), concatenated term by term, windows
    cut here independently of solver._windows."""
    moved = jax.vmap(prob.retract)(x, delta)
    out = []
    for term in prob.terms:
        windows, starts = _term_windows(prob, term, moved)
        out.append(jax.vmap(lambda w, s: term.fn(w, s, params))(windows, starts).reshape(-1))
    return jnp.concatenate(out)


def term_rows(prob, x, params) -> dict[str, slice]:
    """Rows of each term in `stacked_residual` (shapes only: jax.eval_shape, no compile)."""
    rows, start = {}, 0
    for term in prob.terms:
        windows, starts = _term_windows(prob, term, x)
        size = int(np.prod(jax.eval_shape(jax.vmap(lambda w, s: term.fn(w, s, params)), windows, starts).shape))
        rows[term.name] = slice(start, start + size)
        start += size
    return rows


def _integrate(ch, q, dq):
    out = np.array(q)
    mujoco.mj_integratePos(ch.mj_model, out, dq, 1.0)
    return out


def _random_point(ch, rng):
    """A trajectory away from every kink of the costs (contact heights, normal forces,
    friction cone, joint limits) by at least 3 mm / 1e-3 m g, so that central FD with
    step 1e-6 sees a smooth function. Poses: the reference pose ⊕ N(0, 0.03²) tangents,
    redrawn until the contact heights avoid HEIGHT_KINKS."""
    S, mg = T + 1, ch.total_mass * 9.81
    d = mujoco.MjData(ch.mj_model)
    lim = ch.limited_range
    q = []
    for _ in range(S):
        while True:
            qt = _integrate(ch, ch.reference_qpos, 0.03 * rng.normal(size=ch.nv))
            d.qpos[:] = qt
            mujoco.mj_kinematics(ch.mj_model, d)  # MuJoCo's kinematics, not ours
            heights = d.site_xpos[:, 2]
            ql = qt[ch.limited_qpos]
            if (all(np.all(np.abs(heights - k) > 3e-3) for k in HEIGHT_KINKS)
                    and np.all(np.abs(ql - lim[:, 0]) > 1e-3) and np.all(np.abs(ql - lim[:, 1]) > 1e-3)):
                break
        q.append(qt)
    f = mg / 2 * np.concatenate([0.5 * rng.normal(size=(S, ch.n_contacts, 2)),
                                 1 + 0.5 * rng.normal(size=(S, ch.n_contacts, 1))], axis=-1)
    fn, ft = f[:, :, 2], np.linalg.norm(f[:, :, :2], axis=-1)
    assert np.all(np.abs(fn) > 1e-3 * mg) and np.all(np.abs(ft - ch.spec.friction * fn) > 1e-3 * mg)
    return Trajectory(q=jnp.asarray(np.stack(q)), f=jnp.asarray(f), r=jnp.zeros((S, 0)))


def _tangent(ch, a, b):
    """b ⊖ a for one step (the inverse of trajectory.retract)."""
    return jnp.concatenate([configuration.difference(ch, a.q, b.q), (b.f - a.f).reshape(-1), b.r - a.r])


def _rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


@pytest.fixture(scope="module")
def setup(hopper):
    ch = hopper
    prob = problem.make_problem(ch, T)
    tk = tasks.sample_tasks(ch, jax.random.PRNGKey(0), 3, distance=0.3)
    params = CostParams(jax.tree.map(lambda a: a[0], tk), CostWeights(), jnp.asarray(0.5))  # 0.5: exercise physics_scale
    x_rand = _random_point(ch, np.random.default_rng(0))
    S, n = prob.n_steps, prob.tangent_size

    def probe(x, p, delta):  # what the FD oracles need at x ⊕ delta
        return stacked_residual(prob, x, p, delta), solver.cost(prob, solver.retract_all(prob, x, delta), p)

    return dict(
        ch=ch, prob=prob, tasks=tk, params=params, x_rand=x_rand, S=S, n=n,
        rows=term_rows(prob, x_rand, params),
        linearize=jax.jit(lambda x, p: solver.linearize(prob, x, p)),
        probe_batch=jax.jit(jax.vmap(probe, in_axes=(None, None, 0))),
        jac_dense=jax.jit(lambda x, p: jax.jacfwd(lambda d: stacked_residual(prob, x, p, d))(jnp.zeros((S, n)))),
        iterate=jax.jit(lambda s, p: solver.iterate(prob, s, p)),
    )


def _probe_at(setup, x, params):
    """(r [m], cost) at x, through the FD's compiled batch (same batch size: a batch of 1
    would compile again)."""
    S, n = setup["S"], setup["n"]
    r, c = setup["probe_batch"](x, params, jnp.zeros((1 + 2 * S * n, S, n)))
    return np.asarray(r[0]), float(c[0])


def _fd(setup, x, params):
    """Central FD along every tangent coordinate: r0 [m], cost0, J_fd [m, S·n], ∇C_fd [S·n]."""
    S, n = setup["S"], setup["n"]
    k = S * n
    eye = np.eye(k).reshape(k, S, n) * FD_EPS
    r, c = setup["probe_batch"](x, params, jnp.asarray(np.concatenate([np.zeros((1, S, n)), eye, -eye])))
    r, c = np.asarray(r), np.asarray(c)
    return r[0], c[0], ((r[1:k + 1] - r[k + 1:]) / (2 * FD_EPS)).T, (c[1:k + 1] - c[k + 1:]) / (2 * FD_EPS)


@pytest.fixture(scope="module")
def fd_all(setup):
    return _fd(setup, setup["x_rand"], setup["params"])


def _state(x, mu):
    """A SolverState as solver.init makes it (iterate reads only x and mu). Explicit,
    non-weak dtypes: the state iterate returns must hit the same compiled function."""
    f64 = lambda v: jnp.asarray(v, jnp.float64)  # noqa: E731
    return solver.SolverState(x=x, cost=f64(np.inf), mu=f64(mu), gradient_norm=f64(np.inf),
                              accepted=jnp.asarray(True, jnp.bool_))


def test_term_weight_table_covers_every_weight():
    # The per-term checks isolate a term by zeroing the weights of the others; a new
    # weight must be assigned to its term in TERM_WEIGHTS (exact set equality).
    fields = {f.name for f in dataclasses.fields(CostWeights)}
    assigned = set().union(*TERM_WEIGHTS.values())
    assert assigned == fields, (fields - assigned, assigned - fields)


def test_cost_is_half_squared_stacked_residual(setup, fd_all):
    # Three independent sums of the same numbers: linearize's, cost's and ours (½‖r‖²).
    # Summation order only: 1e-12 relative.
    r0, c0, _, _ = fd_all
    lin = setup["linearize"](setup["x_rand"], setup["params"])
    np.testing.assert_allclose(c0, 0.5 * r0 @ r0, rtol=1e-12)
    np.testing.assert_allclose(float(lin.cost), c0, rtol=1e-12)
    assert sum(s.stop - s.start for s in setup["rows"].values()) == r0.size


@pytest.mark.parametrize("term", [None, *TERM_WEIGHTS])
def test_gradient_and_hessian_match_finite_differences(setup, fd_all, term):
    # Per term (other weights zeroed: the linearisation of that term alone) and for all
    # terms together, at x_rand (clear of every kink). Central FD with ε = 1e-6 in
    # float64: truncation O(ε²) ≈ 1e-12 and rounding ≈ 1e-16·|C|/ε per entry, so
    # relative (norm) errors ~1e-8. Tolerances: gradient Jᵀr vs FD of solver.cost 1e-5
    # (as briefed), Gauss–Newton Hessian JᵀJ vs J_fdᵀ J_fd 1e-6. A wrong Jacobian entry
    # or a too-tight tangent mask is an O(1) relative error in at least one term.
    params = setup["params"]
    if term is None:
        r0, c0, jac_fd, grad_fd = fd_all
    else:
        params = params._replace(weights=only(term))
        r0, c0, jac_fd, grad_fd = _fd(setup, setup["x_rand"], params)
        # the weight mask isolates exactly this term's rows (exact zeros elsewhere)
        for name, rows in setup["rows"].items():
            assert (np.any(r0[rows] != 0) if name == term else np.all(r0[rows] == 0)), name
    lin = setup["linearize"](setup["x_rand"], params)
    grad = np.asarray(lin.gradient).reshape(-1)
    hess = np.asarray(banded.to_dense(lin.hessian))
    assert np.linalg.norm(grad) > 0
    assert _rel(grad, grad_fd) < 1e-5, _rel(grad, grad_fd)
    assert _rel(grad, jac_fd.T @ r0) < 1e-6, _rel(grad, jac_fd.T @ r0)
    assert _rel(hess, jac_fd.T @ jac_fd) < 1e-6, _rel(hess, jac_fd.T @ jac_fd)


@pytest.fixture(scope="module")
def dense(setup):
    """Dense J [m, S·n] (jax.jacfwd of our stacked residual) and r [m] at x_rand."""
    x, params = setup["x_rand"], setup["params"]
    jac = np.asarray(setup["jac_dense"](x, params)).reshape(-1, setup["S"] * setup["n"])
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
                assert np.all(blocks[k, :, j, :] == 0.0), (k, j)
    np.testing.assert_allclose(np.asarray(lin.gradient).reshape(-1), jac.T @ r,
                               rtol=0, atol=1e-10 * np.abs(jac.T @ r).max())


def test_undamped_step_equals_dense_gauss_newton(setup, dense):
    # The solver's step pipeline (linearize → banded Cholesky of JᵀJ + μI → banded
    # solve) with μ = 1e-12 against δ = −(JᵀJ)⁻¹ Jᵀr from the dense jacfwd J (numpy,
    # Jacobi-scaled). JᵀJ mixes forces (N) and angles: cond ≈ 1e13, but after diagonal
    # scaling D = diag(JᵀJ)^-½ about 1e7 (asserted), which is what governs Cholesky's
    # error (van der Sluis): ~1e7·eps ≈ 1e-9. μ = 1e-12 against the smallest diagonal
    # entry (≈ 1e-6: end-step forces, tied only by the force regulariser) perturbs
    # ≲ 1e-6. Compared in the scaled norm ‖D⁻¹·‖: 1e-5 relative.
    jac, r = dense
    jtj, jtr = jac.T @ jac, jac.T @ r
    d = 1 / np.sqrt(np.diag(jtj))
    scaled = d[:, None] * jtj * d[None, :]
    assert np.linalg.cond(scaled) < 1e8
    delta = -d * np.linalg.solve(scaled, d * jtr)
    lin = setup["linearize"](setup["x_rand"], setup["params"])
    ours = -banded.solve(banded.cholesky(banded.add_diagonal(lin.hessian, 1e-12)), lin.gradient)
    ours = np.asarray(ours).reshape(-1)
    assert _rel(ours / d, delta / d) < 1e-5, _rel(ours / d, delta / d)


@pytest.mark.slow  # compiles one LM iteration with its retries (~35 s cold)
def test_iterate_accepts_only_what_lowers_the_cost(setup, dense):
    # From x_rand the full Gauss–Newton step overshoots: dense arithmetic says the cost
    # rises, so one LM iteration with μ = 1e-12 (and its retries at a few times μ, still
    # the Gauss–Newton step to ~1e-9) must reject and keep x (exactly), raising μ.
    # With μ = 1e2 the step is a short
    # scaled-gradient step: accepted, a descent direction, and the reported cost is
    # cost(x_new) (1e-12 relative: one summation order against another).
    jac, r = dense
    S, n = setup["S"], setup["n"]
    x, params, ch = setup["x_rand"], setup["params"], setup["ch"]
    jtj, jtr = jac.T @ jac, jac.T @ r
    d = 1 / np.sqrt(np.diag(jtj))
    gn = -d * np.linalg.solve(d[:, None] * jtj * d[None, :], d * jtr)
    c0 = 0.5 * r @ r
    c_gn = _probe_at(setup, solver.retract_all(setup["prob"], x, jnp.asarray(gn.reshape(S, n))), params)[1]
    assert c_gn > c0  # the premise: GN overshoots here
    new = setup["iterate"](_state(x, 1e-12), params)
    assert not bool(new.accepted)
    for a, b in zip(jax.tree.leaves(new.x), jax.tree.leaves(x)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(new.mu) > 1e-12
    np.testing.assert_allclose(float(new.cost), c0, rtol=1e-12)

    new = setup["iterate"](_state(x, 1e2), params)
    assert bool(new.accepted)
    step = np.asarray(jax.vmap(lambda a, b: _tangent(ch, a, b))(x, new.x)).reshape(-1)
    assert step @ jtr < 0
    c_new = _probe_at(setup, new.x, params)[1]
    assert c_new < c0
    np.testing.assert_allclose(float(new.cost), c_new, rtol=1e-12)
    assert float(new.mu) < 1e2  # μ relaxes after a success


@pytest.fixture(scope="module")
def alone(setup):
    """Each of the 3 tasks solved alone from the standing start: `solve`'s recurrence
    (init with mu0 = 1e-2, then ITERATIONS × iterate) through the jitted `iterate`."""
    ch, tk = setup["ch"], setup["tasks"]
    x0 = problem.initial_trajectories(ch, tk, T)
    out = []
    for i in range(3):
        params = CostParams(jax.tree.map(lambda a: a[i], tk), CostWeights(), jnp.asarray(1.0))
        state = _state(jax.tree.map(lambda a: a[i], x0), 1e-2)  # solve's default mu0
        history = []
        for _ in range(ITERATIONS):
            state = setup["iterate"](state, params)
            history.append(float(state.cost))
        c_init = _probe_at(setup, jax.tree.map(lambda a: a[i], x0), params)[1]
        out.append((state, np.array(history), params, c_init))
    return out


def _assert_monotone(history, c_init):
    # LM only accepts decreasing steps. A rejected iteration records linearize's cost of
    # the unchanged x, a different summation than cost() of the accepted one, so equal
    # costs may differ by rounding: allow increases of 1e-12 relative, no more.
    history = np.asarray(history)
    assert history[0] <= c_init * (1 + 1e-12)
    assert np.all(np.diff(history) <= 1e-12 * np.abs(history[:-1])), history


def test_cost_history_never_increases(alone):
    # Tolerance: see _assert_monotone. And the solver makes progress: the final cost is
    # below half the initial one (~1.7e3 → ~60 with today's weights; the bound leaves
    # room for retuning).
    for state, history, _, c_init in alone:
        _assert_monotone(history, c_init)
        assert history[-1] == float(state.cost)
        assert history[-1] < 0.5 * c_init


@pytest.mark.slow  # jit(vmap(solve)) alone compiles for 2–4 min on 2 shared cores
def test_vmap_solve_equals_each_task_alone(setup, alone):
    # Batched and unbatched runs do the same float64 arithmetic up to XLA's batching of
    # reductions (~1e-15 relative); accept/reject decisions are far from ties (cost
    # changes ≫ 1e-12), so trajectories agree to 1e-8 relative after 10 iterations.
    ch, prob, tk = setup["ch"], setup["prob"], setup["tasks"]
    weights, scale = CostWeights(), jnp.asarray(1.0)
    x0 = problem.initial_trajectories(ch, tk, T)
    batched = jax.jit(jax.vmap(lambda x, t: solver.solve(prob, x, CostParams(t, weights, scale), ITERATIONS)))
    sol = batched(x0, tk)
    for i, (state, history, params, c_init) in enumerate(alone):
        np.testing.assert_allclose(sol.cost_history[i], history, rtol=1e-8)
        np.testing.assert_allclose(float(sol.cost[i]), float(state.cost), rtol=1e-8)
        for a, b in zip(jax.tree.leaves(jax.tree.map(lambda a: a[i], sol.x)), jax.tree.leaves(state.x)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-8, atol=1e-8)
        # solve's own cost_history is non-increasing (same tolerance as above)
        _assert_monotone(sol.cost_history[i], c_init)
        # the returned factor is that of JᵀJ + 1e-8 I at the solution (banded.cholesky of
        # our own linearisation there): 1e-8 relative to its largest entry
        lin = setup["linearize"](state.x, params)
        ref = np.asarray(banded.to_dense(banded.cholesky(banded.add_diagonal(lin.hessian, 1e-8))))
        got = np.asarray(banded.to_dense(jax.tree.map(lambda a: a[i], sol.hessian_factor)))
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-8 * np.abs(ref).max())
    # the three tasks really are different problems
    assert len({round(float(c), 6) for c in sol.cost}) == 3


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


def test_swimmer_step_residual_is_finite(swimmer):
    # Regression: standing_height = 0 for the swimmer (root at z = 0); the height
    # residual and the m g h unit must not divide by it. The per-step regulariser of the swimmer at rest in its
    # reference pose: every entry
    # must be a finite number (no tolerance: NaN or not).
    ch = swimmer
    prob = problem.make_problem(ch, T)
    tk = tasks.sample_tasks(ch, jax.random.PRNGKey(0), 1, distance=0.3)
    params = CostParams(jax.tree.map(lambda a: a[0], tk), CostWeights(), jnp.asarray(1.0))
    step = next(t for t in prob.terms if t.name == "step")
    x = problem.initial_trajectories(ch, tk, T)
    window = jax.tree.map(lambda a: a[0, 1:2], x)
    r = np.asarray(jax.jit(lambda w: step.fn(w, jnp.asarray(1), params))(window))
    assert np.all(np.isfinite(r)), r
