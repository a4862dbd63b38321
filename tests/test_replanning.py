"""Re-planning (replanning.py) on the tiny hopper, T = 6, one memory unit.

Oracles:
  * the O(T) re-planning gains from the reverse-order banded factor equal the dense
    elimination −H_FF⁻¹ H_FP of the same Gauss–Newton Hessian (the free set F = {f^t,
    steps > t} written out index by index): same algebra, rounding only → 1e-8;
  * central finite differences of the *nonlinear* re-plan: the optimiser pinned at the
    perturbed state of step t, re-solved 200 LM iterations, its first action differenced
    (h = 1e-4; 1e-3 and 1e-5 give the same to 2 digits, so it is converged). The gains
    linearise with the Gauss–Newton Hessian, which lacks the residuals' curvature Σ r ∇²r:
    on this hopper (a 0.3 m goal in 6 steps) measured 4–20 % relative, bound 30 % (a zero
    gain is 100 %);
  * the pin: re-planning from step t leaves the pinned poses where they are up to the
    pin's give, |gradient| / W (measured 4.1e-4 at W = 1e8, bound 1e-3), and 20 more
    iterations from the re-planned optimum barely move the rest (measured 6.8e-4, bound 2e-3).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax import solver
from cio_jax.cio import tasks
from cio_jax.cio.costs import CostParams, CostWeights
from cio_jax.joint import coupling, replanning
from cio_jax.linalg import banded
from cio_jax.model import trajectory

T, NR, T_CHECK, H = 6, 1, 3, 1e-4


@pytest.fixture(scope="module")
def case(hopper):
    ch = hopper
    task = jax.tree.map(lambda a: a[0], tasks.sample_tasks(ch, jax.random.PRNGKey(0), 1, distance=0.3))
    cp = CostParams(task, CostWeights(), jnp.asarray(1.0))
    ptask = coupling.PolicyTask(v_prev=jnp.zeros(ch.nv), f_prev=jnp.zeros((ch.n_contacts, 3)), r_init=jnp.zeros(NR))
    pinned, free = replanning.make_problem(ch, T, NR)
    replan = jax.jit(lambda x, p, t, k: replanning.replan(pinned, x, p, t, k).x)  # one compile for every call
    x0 = trajectory.standing(ch, task.q_init, T, NR)
    # the trajectory: re-planning from step 0 is CIO from rest with the initial pose pinned
    x = replan(x0, replanning.PinParams(cp, ptask, x0, *replanning.pin_weights(T + 1, 0)), 0, 200)
    x = x._replace(r=x.r + 0.01 * jnp.arange(T + 1)[:, None])  # memory that moves
    p = replanning.PinParams(cp, ptask, x, *replanning.pin_weights(T + 1, T_CHECK))
    x_star = replan(x, p, T_CHECK, 300)
    p = p._replace(target=x_star)
    gains = jax.jit(lambda x: replanning.replanning_gains(free, ch, x, p))(x_star)
    return ch, replan, free, x, x_star, p, gains


def _pinned_jacobian(free, ch, x, p, t):
    jac = replanning._window_jacobian(free, ch, jax.tree.map(lambda a: a[t - 1:t + 2], x), t - 1, p, False)
    return jac


def test_gains_equal_dense_elimination(case):
    ch, _, free, _, x_star, p, gains = case
    n, nv, nf = free.tangent_size, ch.nv, 3 * ch.n_contacts
    lin = jax.jit(lambda x: solver.linearize(free, x, p))(x_star)  # eager, it took 3 minutes
    window_jacobian = jax.jit(lambda x, t: _pinned_jacobian(free, ch, x, p, t), static_argnums=1)
    h = banded.to_dense(lin.hessian) + 1e-8 * jnp.eye((T + 1) * n)
    for t in (1, T_CHECK, T - 1):
        free_idx = np.array([t * n + nv + i for i in range(nf)] + list(range((t + 1) * n, (T + 1) * n)))
        pin_idx = np.setdiff1d(np.arange((T + 1) * n), free_idx)
        jac = window_jacobian(x_star, t)
        ds = jac.shape[0] - gains.shape[1]
        m = jnp.linalg.pinv(jac[:ds, :2].reshape(ds, 2 * n))
        dx = jnp.zeros(((T + 1) * n, ds)).at[(t - 1) * n:(t + 1) * n].set(m)
        dx_free = -jnp.linalg.solve(h[np.ix_(free_idx, free_idx)], h[np.ix_(free_idx, pin_idx)] @ dx[pin_idx])
        dx = dx.at[free_idx].set(dx_free)
        dense = jac[ds:, 1:].reshape(-1, 2 * n) @ dx[t * n:(t + 2) * n]
        np.testing.assert_allclose(gains[t], dense, rtol=0, atol=1e-8 * float(jnp.abs(dense).max()))


@pytest.mark.slow  # 200-iteration re-solves: ~2 min of compile and run on 2 cores
def test_gains_against_finite_difference_replanning(case):
    ch, replan, free, _, x_star, p, gains = case
    n = free.tangent_size
    t = T_CHECK
    jac = _pinned_jacobian(free, ch, x_star, p, t)
    ds = jac.shape[0] - gains.shape[1]
    m = jnp.linalg.pinv(jac[:ds, :2].reshape(ds, 2 * n))

    def action(e):
        d = m @ e
        steps = [trajectory.retract(ch, jax.tree.map(lambda a: a[k], x_star), d[i * n:(i + 1) * n])
                 for i, k in enumerate((t - 1, t))]
        tgt = jax.tree.map(lambda a, b, c: a.at[t - 1].set(b).at[t].set(c), x_star, *steps)
        return replanning.action_at(ch, replan(tgt, p._replace(target=tgt), t, 200), t, p.cost.task.heading)
    rng = np.random.default_rng(0)
    for _ in range(3):
        e = rng.normal(size=ds)
        e /= np.linalg.norm(e)
        fd = (action(H * e) - action(-H * e)) / (2 * H)
        err = float(jnp.linalg.norm(gains[t] @ e - fd) / jnp.linalg.norm(fd))
        assert err < 0.3, err


def test_pin_holds_and_optimum_is_a_fixed_point(case):
    ch, replan, _, _, x_star, p, _ = case
    t = T_CHECK
    # the pinned entries stay; from the re-planned optimum more iterations move nothing
    again = replan(x_star, p, t, 20)
    pinned_moved = float(jnp.abs(again.q[:t + 1] - x_star.q[:t + 1]).max())
    free_moved = float(jnp.abs(again.q[t + 1:] - x_star.q[t + 1:]).max())
    print(f"pinned poses moved {pinned_moved:.2e}, free poses {free_moved:.2e}")
    assert pinned_moved < 1e-3, pinned_moved  # the pin yields by |gradient| / W (W = 1e8): measured 4.1e-4
    assert free_moved < 2e-3, free_moved
    assert replanning.action_at(ch, again, t, p.cost.task.heading).shape == (replanning.observation.sizes(ch, NR).action,)
