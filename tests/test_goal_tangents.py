"""Goal tangents (goal_tangents.py) on the tiny hopper (T = 4, S = 5, n = 14: 70 tangent
coordinates), plain CIO.

Oracles:
  * `solver.gradient_derivative` against central finite differences of the solver's own
    gradient Jᵀr (`solver.linearize`) at goals g ± hδ;
  * the implicit-differentiation identity: with the exact Hessian ∇²C (dense, from
    `jax.hessian` in the tangent space, put into the banded factor the solver uses),
    the step d = `goal_step` keeps the gradient stationary to first order,
    ∇C(X ⊕ h d, g + hδ) − ∇C(X, g) = O(h²), at any X (no converged solve needed);
  * the Gauss–Newton part Jᵀ ∂r/∂g of `solver.linearize(..., parameter)` against the
    dense J and ∂r/∂g (jacfwd of all residuals stacked), and against the exact
    derivative on plain CIO, whose goal residuals are linear in g.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax import banded, goal_tangents, problem, solver, tasks
from cio_jax.costs import CostParams, CostWeights

T = 4


@pytest.fixture(scope="module")
def setup(hopper):
    ch = hopper
    prob = problem.make_problem(ch, T)
    tk = tasks.sample_tasks(ch, jax.random.PRNGKey(0), 1, distance=0.3)
    params = CostParams(jax.tree.map(lambda a: a[0], tk), CostWeights(), jnp.asarray(1.0))
    x0 = jax.tree.map(lambda a: a[0], problem.initial_trajectories(ch, tk, T))
    # a few LM iterations: a generic point off the standing start (contacts loaded)
    state = solver.init(prob, x0, params)
    step = jax.jit(lambda s: solver.iterate(prob, s, params))
    for _ in range(3):
        state = step(state)
    S, n = prob.n_steps, prob.tangent_size
    x = state.x
    at_goal = lambda g: goal_tangents.with_goal(params, g)  # noqa: E731
    # the cost in the chart of x: C(x ⊕ d; g), d [S, n]
    chart_cost = lambda d, g: solver.cost(prob, solver.retract_all(prob, x, d), at_goal(g))  # noqa: E731
    return dict(
        ch=ch, prob=prob, params=params, x=x, S=S, n=n,
        gradient=jax.jit(lambda g: solver.linearize(prob, x, at_goal(g)).gradient),
        chart_gradient=jax.jit(jax.grad(chart_cost)),
        chart_hessian=jax.jit(jax.hessian(chart_cost)),
        rhs=jax.jit(lambda g, delta: solver.gradient_derivative(prob, x, at_goal, g, delta)),
        gn_step=jax.jit(lambda delta: goal_tangents.goal_step(prob, x, params, solver.hessian_factor(prob, x, params),
                                                              delta)),
        jtj=jax.jit(lambda: banded.to_dense(solver.linearize(prob, x, params).hessian)),
        plain=jax.jit(lambda: solver.linearize(prob, x, params)),
        with_goal=jax.jit(lambda: goal_tangents.linearize(prob, x, params)),
        # every residual stacked, in the chart of x: r(d, g) [M]
        residuals=lambda d, g: jnp.concatenate([solver._term_residuals(prob, t, solver.retract_all(prob, x, d),
                                                                       at_goal(g)).reshape(-1) for t in prob.terms]),
    )


def _rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


def test_goal_offsets_are_horizontal_for_walkers(hopper):
    d = goal_tangents.goal_offsets(hopper, jax.random.PRNGKey(3), 500, 0.2, jnp.float64)
    assert d.shape == (500, 3)
    np.testing.assert_array_equal(np.asarray(d[:, 2]), 0.0)
    # σ as asked: the sample std of 1000 normal draws is within 10 % (≈ 4.5 σ of its spread)
    assert abs(float(np.std(np.asarray(d[:, :2]))) - 0.2) < 0.02


@pytest.mark.slow  # forward-over-reverse passes through MJX: minutes of compiling with the fixture
def test_with_goal_reaches_the_cost_params_inside_coupling_params(setup):
    from cio_jax import coupling

    p = setup["params"]
    wrapped = coupling.CouplingParams(cost=p, ptask=None, policy=None, noise=None, gains=None,
                                      reference=None, alpha=None, eta=None)
    g = jnp.asarray([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(np.asarray(goal_tangents.goal_of(goal_tangents.with_goal(wrapped, g))), g)
    np.testing.assert_array_equal(np.asarray(goal_tangents.with_goal(p, g).task.goal), g)


@pytest.mark.slow  # forward-over-reverse passes through MJX: minutes of compiling with the fixture
def test_gradient_derivative_matches_finite_differences(setup):
    # Central FD with h = 1e-5 m in float64: truncation O(h²) ~ 1e-10 and rounding
    # ~1e-16/h relative to the gradient; 1e-6 relative leaves both far behind.
    g = setup["params"].task.goal
    delta = jnp.asarray([0.6, -0.8, 0.0])
    got = setup["rhs"](g, delta)
    h = 1e-5
    fd = (setup["gradient"](g + h * delta) - setup["gradient"](g - h * delta)) / (2 * h)
    assert float(jnp.linalg.norm(fd)) > 1e-3  # the goal does move the gradient
    assert _rel(got, fd) < 1e-6


@pytest.mark.slow  # forward-over-reverse passes through MJX: minutes of compiling with the fixture
def test_goal_step_keeps_the_gradient_stationary_to_first_order(setup):
    # In the chart of x, G(d, g) = ∇_d C(x ⊕ d; g). With the exact Hessian H = ∂_d G (dense;
    # it need not be positive definite away from a minimiser), d = −H⁻¹ ∂_g G δ makes
    # G(h d, g + hδ) − G(0, g) O(h²): its size relative to the first-order change it
    # cancels, ‖h ∂_g G δ‖, falls ~linearly with h. Asserted: < 1e-2 at h = 1e-4 and a 5×
    # drop from h = 1e-3. (In one chart: the solver's gradient at x ⊕ hd lives in that
    # point's own chart, which differs from x's at first order wherever ∇C ≠ 0.)
    # `goal_step` is the same formula with the solver's Gauss–Newton factor: it equals the
    # dense −(JᵀJ + 1e-8 I)⁻¹ ∂_g G δ to 1e-8 (rounding of the banded solves).
    S, n = setup["S"], setup["n"]
    g = setup["params"].task.goal
    delta = jnp.asarray([0.6, -0.8, 0.0])
    zero = jnp.zeros((S, n))
    hess = np.asarray(setup["chart_hessian"](zero, g)).reshape(S * n, S * n)
    rhs = np.asarray(setup["rhs"](g, delta)).reshape(-1)
    d = -np.linalg.solve(0.5 * (hess + hess.T), rhs).reshape(S, n)
    g0 = setup["chart_gradient"](zero, g)

    def miss(h):
        moved = setup["chart_gradient"](jnp.asarray(h * d), g + h * delta)
        return float(jnp.linalg.norm(moved - g0) / (h * np.linalg.norm(rhs)))

    m3, m4 = miss(1e-3), miss(1e-4)
    assert m4 < 1e-2 and m4 < m3 / 5, (m3, m4)

    jtj = np.asarray(setup["jtj"]()) + 1e-8 * np.eye(S * n)
    dense_gn = -np.linalg.solve(jtj, rhs).reshape(S, n)
    assert _rel(setup["gn_step"](delta), dense_gn) < 1e-8


@pytest.mark.slow  # forward-over-reverse passes through MJX: minutes of compiling with the fixture
def test_gauss_newton_goal_derivative_matches_dense_and_exact(setup):
    # Jᵀ ∂r/∂g [S, n, 3] from the Jacobian pass against the dense product (both float64
    # forward mode, the same arithmetic summed in another order: 1e-10 relative), with the
    # rest of the linearisation unchanged by the extra directions (1e-12). On plain CIO the
    # goal enters the residuals linearly (goal and progress terms), so (∂_g J)ᵀ r = 0 and the
    # Gauss–Newton part is the exact ∂_g∇C (`gradient_derivative`, 1e-9).
    S, n = setup["S"], setup["n"]
    g = setup["params"].task.goal
    zero = jnp.zeros((S, n))
    jac = np.asarray(jax.jit(jax.jacfwd(setup["residuals"]))(zero, g)).reshape(-1, S * n)
    dr_dg = np.asarray(jax.jit(jax.jacfwd(setup["residuals"], argnums=1))(zero, g))
    dense = (jac.T @ dr_dg).reshape(S, n, 3)
    lin, plain = setup["with_goal"](), setup["plain"]()
    assert np.linalg.norm(dense) > 1e-3
    assert _rel(lin.parameter_jacobian, dense) < 1e-10
    assert plain.parameter_jacobian is None
    for a, b in ((lin.gradient, plain.gradient), (lin.hessian.blocks, plain.hessian.blocks)):
        assert _rel(a, b) < 1e-12
    assert abs(float(lin.cost - plain.cost)) <= 1e-12 * float(plain.cost)
    for delta in (jnp.asarray([0.6, -0.8, 0.0]), jnp.asarray([0.3, 0.5, 0.0])):  # the hopper's goals are horizontal
        exact = setup["rhs"](g, delta)
        assert _rel(jnp.einsum("snp,p->sn", lin.parameter_jacobian, delta), exact) < 1e-9


@pytest.mark.slow  # compiles the tangents through the joint method's augmented problem (minutes)
@pytest.mark.parametrize("derivative,draws", [("exact", 1), ("gauss_newton", 2)])
def test_outer_goal_tangent_samples_are_each_task_moved_alone(hopper, derivative, draws):
    # The batched samples the outer step adds to the regression (outer._goal_tangent_samples)
    # against each task moved on its own (goal_tangents.moved_task with that task's δ, or
    # with the Gauss–Newton X_g of goal_tangents.linearize; each of `draws` δ per task,
    # draw-major; then coupling.state_action): the same float64 arithmetic up to vmap's batching
    # (~1e-15), amplified by the solve with JᵀJ + 1e-8 I (condition ~1e8 on these rest
    # trajectories; measured 7e-11 on s and 3.5e-9 on a): asserted to 1e-7 relative; and
    # they differ from the unmoved samples.
    from cio_jax import coupling, outer, policy, regression, segments

    cfg = outer.OuterConfig(horizon=5, n_memory=1, to_iterations=1, warmup=2, goal_tangents=0.1,
                            goal_tangent_draws=draws, goal_tangent_derivative=derivative,
                            policy=policy.PolicyConfig(hidden=8, layers=2),
                            regression=regression.RegressionConfig(batch_size=8, epochs=1))
    segs = segments.make_segments(hopper, jax.random.PRNGKey(0), 2, 1, 5, distance=0.3)
    s = outer.make_setup(hopper, cfg, segs)
    state = outer.init_state(s, jax.random.PRNGKey(1))
    params = outer.task_params(s, state, jax.random.PRNGKey(2), 10.0)
    key = jax.random.PRNGKey(4)
    lin = jax.jit(lambda x, p: outer._linearize(s, x, p))(state.x, params)
    factors = jax.jit(lambda x, p, li: outer._factors(s, x, p, li))(state.x, params, lin)
    mixed = lin.parameter_jacobian
    assert (mixed is None) == (derivative == "exact")
    got = jax.jit(lambda x, p, f, m: outer._goal_tangent_samples(s, x, p, f, key, m))(state.x, params, factors, mixed)
    n = state.mu.shape[0]
    delta = goal_tangents.goal_offsets(hopper, key, draws * n, 0.1, jnp.float64).reshape(draws, n, 3)
    axes = outer.PARAM_AXES
    def take(tree, i):  # task i of a PARAM_AXES-batched pytree (axes is a prefix of it)
        return jax.tree.map(lambda ax, sub: sub if ax is None else jax.tree.map(lambda a: a[i], sub),
                            axes, tree, is_leaf=lambda a: a is None)

    def moved_alone(x, p, f, d):
        if derivative == "exact":
            return goal_tangents.moved_task(s.problem, x, p, f, d)
        x_g = goal_tangents.goal_jacobian(f, goal_tangents.linearize(s.problem, x, p).parameter_jacobian)
        return goal_tangents.moved(s.problem, x, p, x_g @ d, d)

    one = jax.jit(lambda x, p, f, d: coupling.state_action(hopper, *moved_alone(x, p, f, d)))
    clean = outer._samples(s, state.x, params)
    assert got.inputs.shape[0] == draws * clean.inputs.shape[0]
    for j in range(draws):
        for i in range(n):
            x_i = jax.tree.map(lambda a: a[i], state.x)
            f_i = jax.tree.map(lambda a: a[i], factors)
            s_i, a_i = one(x_i, take(params, i), f_i, delta[j, i])
            rows = slice((j * n + i) * 5, (j * n + i + 1) * 5)
            assert _rel(got.inputs[rows], s_i) < 1e-7 and _rel(got.targets[rows], a_i) < 1e-7
            assert _rel(got.targets[rows], clean.targets[i * 5:(i + 1) * 5]) > 1e-6
