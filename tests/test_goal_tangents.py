"""Goal tangents (experimental/goal_tangents.py) on the tiny hopper (T = 4, S = 5, n = 14: 70 tangent
coordinates), plain CIO.

Oracles:
  * `solver.gradient_derivative` against central finite differences of the solver's own
    gradient Jᵀr (`solver.linearize`) at goals g ± hδ;
  * the implicit-differentiation identity: with the exact Hessian ∇²C (dense, from
    `jax.hessian` in the tangent space, put into the banded factor the solver uses),
    the step d = `goal_step` keeps the gradient stationary to first order,
    ∇C(X ⊕ h d, g + hδ) − ∇C(X, g) = O(h²), at any X (no converged solve needed);
  * the outer step's sample source (`GoalTangents`) against each task moved alone.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax import solver
from cio_jax.cio import problem, tasks
from cio_jax.cio.costs import CostParams, CostWeights
from cio_jax.experimental import goal_tangents
from cio_jax.linalg import banded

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
    )


def _rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


def test_goal_offsets_are_horizontal_for_walkers(hopper):
    d = goal_tangents.goal_offsets(hopper, jax.random.PRNGKey(3), 500, 0.2, jnp.float64)
    assert d.shape == (500, 3)
    np.testing.assert_array_equal(np.asarray(d[:, 2]), 0.0)
    # σ as asked: the sample std of 1000 normal draws is within 10 % (≈ 4.5 σ of its spread)
    assert abs(float(np.std(np.asarray(d[:, :2]))) - 0.2) < 0.02


@pytest.mark.slow  # forward-over-reverse passes through the physics: minutes of compiling with the fixture
def test_with_goal_reaches_the_cost_params_inside_coupling_params(setup):
    from cio_jax.joint import coupling

    p = setup["params"]
    wrapped = coupling.CouplingParams(cost=p, ptask=None, policy=None, noise=None, gains=None,
                                      reference=None, alpha=None, eta=None)
    g = jnp.asarray([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(np.asarray(goal_tangents.goal_of(goal_tangents.with_goal(wrapped, g))), g)
    np.testing.assert_array_equal(np.asarray(goal_tangents.with_goal(p, g).task.goal), g)


@pytest.mark.slow  # forward-over-reverse passes through the physics: minutes of compiling with the fixture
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


@pytest.mark.slow  # forward-over-reverse passes through the physics: minutes of compiling with the fixture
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


@pytest.mark.slow  # compiles the tangents through the joint method's augmented problem (minutes)
def test_outer_goal_tangent_samples_are_each_task_moved_alone(hopper):
    # The batched samples the sample source adds to the regression (`GoalTangents`)
    # against each task moved on its own (goal_tangents.moved_task with that task's δ,
    # then coupling.state_action): the same float64 arithmetic up to vmap's batching
    # (~1e-15), amplified by the solve with JᵀJ + 1e-8 I (condition ~1e8 on these rest
    # trajectories; measured 7e-11 on s and 3.5e-9 on a): asserted to 1e-7 relative; and
    # they differ from the unmoved samples.
    from cio_jax import devices
    from cio_jax.joint import coupling, outer, policy, regression, segments

    draws = 1
    cfg = outer.OuterConfig(horizon=5, n_memory=1, to_iterations=1, warmup=2,
                            policy=policy.PolicyConfig(hidden=8, layers=2),
                            regression=regression.RegressionConfig(batch_size=8, epochs=1))
    segs = segments.make_segments(hopper, jax.random.PRNGKey(0), 2, 1, 5, distance=0.3)
    source = goal_tangents.GoalTangents(0.1)
    s = outer.make_setup(hopper, cfg, segs, sample_sources=(source,))
    state = outer.init_state(s, jax.random.PRNGKey(1))
    params = outer.task_params(s, state, jax.random.PRNGKey(2), 10.0)
    state, params = devices.place((state, params))  # on every device, as the sharded stages need
    key = jax.random.PRNGKey(4)
    lin = jax.jit(lambda x, p: outer.linearize(s, x, p))(state.x, params)
    factors = jax.jit(lambda x, p, li: outer.factors(s, x, p, li))(state.x, params, lin)
    got = jax.jit(lambda x, p, f: source(s, x, p, f, key))(state.x, params, factors)
    n = state.mu.shape[0]
    delta = goal_tangents.goal_offsets(hopper, key, draws * n, 0.1, jnp.float64).reshape(draws, n, 3)
    axes = outer.PARAM_AXES
    def take(tree, i):  # task i of a PARAM_AXES-batched pytree (axes is a prefix of it)
        return jax.tree.map(lambda ax, sub: sub if ax is None else jax.tree.map(lambda a: a[i], sub),
                            axes, tree, is_leaf=lambda a: a is None)

    def moved_alone(x, p, f, d):
        return goal_tangents.moved_task(s.problem, x, p, f, d)

    one = jax.jit(lambda x, p, f, d: coupling.state_action(hopper, *moved_alone(x, p, f, d)))
    clean = outer.samples(s, state.x, params)
    assert got.inputs.shape[0] == draws * clean.inputs.shape[0]
    for j in range(draws):
        for i in range(n):
            x_i = jax.tree.map(lambda a: a[i], state.x)
            f_i = jax.tree.map(lambda a: a[i], factors)
            s_i, a_i = one(x_i, take(params, i), f_i, delta[j, i])
            rows = slice((j * n + i) * 5, (j * n + i + 1) * 5)
            assert _rel(got.inputs[rows], s_i) < 1e-7 and _rel(got.targets[rows], a_i) < 1e-7
            assert _rel(got.targets[rows], clean.targets[i * 5:(i + 1) * 5]) > 1e-6
