"""The joint method's step-0 physics term (coupling.dynamics_start) against MuJoCo.

Oracle: two MuJoCo forward steps of the biped in free fall (high above the ground, zero
controls): q0 → q1 → q2 with velocities v1 (into q1) and v2. A segment starting at q1 with
incoming velocity v_prev = v1 whose trajectory continues to q2 is physically exact, so the
term's root-force and torque residual must vanish: root entries to 1e-10 (measured
~1e-13: the same dynamics in float64), all entries to 1e-6 (measured 9e-8 on an actuated
joint: MuJoCo's Euler integrator treats joint damping implicitly, the residual
explicitly). With a wrong incoming velocity (0.3 rad/s-scale error) it is > 1e-2.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from cio_jax.cio import problem
from cio_jax.cio.costs import CostParams, CostWeights, TaskData
from cio_jax.joint import coupling
from cio_jax.model.trajectory import Trajectory


def _free_fall(ch):
    m = ch.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = ch.reference_qpos
    d.qpos[2] += 2.0
    d.qvel[:] = 0.3 * np.random.default_rng(0).normal(size=m.nv)
    mujoco.mj_step(m, d)
    q1, v1 = d.qpos.copy(), d.qvel.copy()
    mujoco.mj_step(m, d)
    return q1, v1, d.qpos.copy()


def test_start_dynamics_vanish_on_mujoco_free_fall(biped):
    q1, v1, q2 = _free_fall(biped)
    weights = dataclasses.replace(CostWeights(), acceleration=0.0, torque=1.0)
    task = TaskData(q_init=jnp.asarray(q1), v_init=jnp.zeros(biped.nv), goal=jnp.zeros(3), heading=jnp.asarray(0.0))
    zeros_f = jnp.zeros((2, biped.n_contacts, 3))
    window = Trajectory(q=jnp.asarray(np.stack([q1, q2])), f=zeros_f, r=jnp.zeros((2, 1)))

    @jax.jit
    def residual(v_prev):
        p = coupling.CouplingParams(
            cost=CostParams(task, weights, jnp.asarray(1.0)),
            ptask=coupling.PolicyTask(v_prev=v_prev, f_prev=zeros_f[0], r_init=jnp.zeros(1)),
            policy=None, noise=None, gains=None, reference=None, alpha=None, eta=None)
        return coupling._start_dynamics_residual(biped, window, 0, p)

    exact = np.asarray(residual(jnp.asarray(v1)))
    n_root = len(biped.root_dofs)
    assert np.abs(exact[:n_root]).max() < 1e-10, exact[:n_root]
    assert np.abs(exact).max() < 1e-6, np.abs(exact).max()
    wrong = np.asarray(residual(jnp.zeros(biped.nv)))  # "started at rest": the fall's velocity needs a push
    assert np.abs(wrong).max() > 1e-2


def test_augmented_problem_has_the_term(biped):
    base = problem.make_problem(biped, 4, 1)
    from cio_jax.joint import policy

    names = [t.name for t in coupling.augmented_problem(base, biped, policy.PolicyConfig()).terms]
    assert "dynamics_start" in names and names.count("dynamics_start") == 1
