"""`configuration.integrate / difference` against MuJoCo's C engine.

Oracles: `mujoco.mj_integratePos` (q ⊕ dq with dt = 1) and `mujoco.mj_differentiatePos`
(q2 ⊖ q1 with dt = 1), on random poses of the biped (free root + hinges) and of a tiny
model with every joint type (free, ball, slide, hinge). Then the round trip
difference(q, integrate(q, dq)) = dq, and finite, correct derivatives at dq = 0, where
quat_exp / quat_log switch to their Taylor branches.
"""

import pathlib

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import random_pose

from cio_jax.model import configuration
from cio_jax.model.character import CharacterSpec, load_character

JOINTS = CharacterSpec(
    xml=str(pathlib.Path(__file__).parent / "models" / "joints.xml"), root_joints=("root",)
)
N_SAMPLES = 10


def random_tangent(m: mujoco.MjModel, rng: np.random.Generator, max_angle: float) -> np.ndarray:
    """A random tangent; every rotation vector has norm < max_angle (< π keeps the
    shortest-rotation log unambiguous)."""
    dq = rng.normal(size=m.nv)
    for j in range(m.njnt):
        t, a = int(m.jnt_type[j]), int(m.jnt_dofadr[j])
        rot = {mujoco.mjtJoint.mjJNT_FREE: a + 3, mujoco.mjtJoint.mjJNT_BALL: a}.get(t)
        if rot is not None:
            w = rng.normal(size=3)
            dq[rot:rot + 3] = w / np.linalg.norm(w) * rng.uniform(0, max_angle)
    return dq


@pytest.fixture(scope="module", params=["biped", "joints"])
def case(request, biped):
    ch = biped if request.param == "biped" else load_character(JOINTS)
    rng = np.random.default_rng(0)
    q1 = np.stack([random_pose(ch.mj_model, rng) for _ in range(N_SAMPLES)])
    q2 = np.stack([random_pose(ch.mj_model, rng) for _ in range(N_SAMPLES)])
    dq = np.stack([random_tangent(ch.mj_model, rng, 3.0) for _ in range(N_SAMPLES)])
    integrate = jax.jit(jax.vmap(lambda q, d: configuration.integrate(ch, q, d)))
    difference = jax.jit(jax.vmap(lambda a, b: configuration.difference(ch, a, b)))
    return ch, q1, q2, dq, integrate, difference


def test_integrate_matches_mj_integratePos(case):
    # Same closed-form arithmetic in both (quaternion product with exp of the rotation
    # vector); MuJoCo renormalises the quaternion, we do not, which changes results at
    # the 1e-16 level. 1e-12 absolute (all coordinates are O(1)) leaves a wide margin.
    ch, q1, _, dq, integrate, _ = case
    ours = np.asarray(integrate(q1, dq))
    for q, d, o in zip(q1, dq, ours):
        ref = q.copy()
        mujoco.mj_integratePos(ch.mj_model, ref, d, 1.0)
        np.testing.assert_allclose(o, ref, rtol=0, atol=1e-12)


def test_difference_matches_mj_differentiatePos(case):
    # Random pose pairs (rotations up to π apart: shortest rotation on both sides).
    # MuJoCo uses 2·atan2(|v|, w) with a wrap past π, we flip the quaternion's sign;
    # the same number up to rounding. 1e-10 absolute: the log's conditioning grows
    # near π rotations, still far below any convention error (which would be O(1)).
    ch, q1, q2, _, _, difference = case
    ours = np.asarray(difference(q1, q2))
    for a, b, o in zip(q1, q2, ours):
        ref = np.zeros(ch.nv)
        mujoco.mj_differentiatePos(ch.mj_model, ref, 1.0, a, b)
        np.testing.assert_allclose(o, ref, rtol=0, atol=1e-10)


def test_difference_inverts_integrate(case):
    # Round trip with rotation vectors of norm < 3 < π: exact up to rounding, 1e-11
    # absolute (O(1) coordinates, a few tens of flops each).
    ch, q1, _, dq, integrate, difference = case
    back = np.asarray(difference(q1, integrate(q1, dq)))
    np.testing.assert_allclose(back, dq, rtol=0, atol=1e-11)
    # and integrate(q1, q2 ⊖ q1) = q2, up to the quaternion sign (q and −q are the same
    # rotation): compare MuJoCo's body orientations instead of raw quaternions.
    q2 = np.asarray(integrate(q1, difference(q1, case[2])))
    for a, b in zip(q2, case[2]):
        np.testing.assert_allclose(_body_xmat(ch, a), _body_xmat(ch, b), rtol=0, atol=1e-11)


def _body_xmat(ch, q):
    d = mujoco.MjData(ch.mj_model)
    d.qpos[:] = q
    mujoco.mj_kinematics(ch.mj_model, d)
    return np.array(d.xmat)


def _central_fd(fn, x, eps):
    x = np.asarray(x, np.float64)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = eps
        cols.append((np.asarray(fn(x + e)) - np.asarray(fn(x - e))) / (2 * eps))
    return np.stack(cols, axis=-1)


def test_quat_exp_log_derivatives_at_zero():
    # At w = 0 the analytic Jacobians are d exp/dw = [0; ½ I] and d log/dq = [0 | 2 I]
    # (at the identity quaternion); jacfwd must give them exactly (they come from the
    # Taylor branches) and must agree with central differences of step 1e-4, taken in
    # the regular branches (θ² = 1e-8 > 1e-12), whose O(ε²) error is ~1e-9: tol 1e-7.
    qexp, qlog = jax.jit(configuration.quat_exp), jax.jit(configuration.quat_log)
    zero = jnp.zeros(3)
    j_exp = np.asarray(jax.jacfwd(qexp)(zero))
    np.testing.assert_allclose(j_exp, np.vstack([np.zeros((1, 3)), 0.5 * np.eye(3)]), atol=1e-15)
    np.testing.assert_allclose(j_exp, _central_fd(qexp, zero, 1e-4), atol=1e-7)

    ident = jnp.array([1.0, 0.0, 0.0, 0.0])
    j_log = np.asarray(jax.jacfwd(qlog)(ident))
    np.testing.assert_allclose(j_log, np.hstack([np.zeros((3, 1)), 2 * np.eye(3)]), atol=1e-15)
    np.testing.assert_allclose(j_log, _central_fd(qlog, ident, 1e-4), atol=1e-7)

    # Second derivatives (used by nobody today, but jacfwd-of-jacfwd must not NaN
    # through the jnp.where branches).
    assert np.all(np.isfinite(np.asarray(jax.jit(jax.hessian(qexp))(zero))))
    assert np.all(np.isfinite(np.asarray(jax.jit(jax.hessian(qlog))(ident))))


def test_quat_exp_log_branches_agree():
    # Just inside and just outside the Taylor switch (θ² = 1e-12): the two branches of
    # quat_exp / quat_log must meet continuously. Their truncation error there is
    # θ⁴/3840 ≈ 1e-27, so the only difference is rounding: 1e-15 absolute.
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for theta in (0.99e-6, 1.01e-6):
        w = theta * axis
        expected = np.concatenate([[np.cos(theta / 2)], np.sin(theta / 2) * axis])
        np.testing.assert_allclose(configuration.quat_exp(jnp.asarray(w)), expected, rtol=0, atol=1e-15)
        np.testing.assert_allclose(configuration.quat_log(jnp.asarray(expected)), w, rtol=0, atol=1e-15)


def test_manifold_derivatives_at_zero_tangent(case):
    # The Jacobians the solver uses are taken at δ = 0: they must be finite there and
    # equal central differences (step 1e-5: O(ε²) ≈ 1e-10 truncation on O(1) second
    # derivatives, 1e-11 rounding): tolerance 1e-8 absolute. And
    # d/dδ difference(q, integrate(q, δ)) at 0 is exactly the identity (1e-12).
    ch, q1, _, _, _, _ = case
    q = jnp.asarray(q1[0])
    zero = jnp.zeros(ch.nv)
    plus = jax.jit(lambda d: configuration.integrate(ch, q, d))
    j_int = np.asarray(jax.jacfwd(plus)(zero))
    assert np.all(np.isfinite(j_int))
    np.testing.assert_allclose(j_int, _central_fd(plus, zero, 1e-5), rtol=0, atol=1e-8)

    minus = jax.jit(lambda d: configuration.difference(ch, q, configuration.integrate(ch, q, d)))
    j_rt = np.asarray(jax.jacfwd(minus)(zero))
    np.testing.assert_allclose(j_rt, np.eye(ch.nv), rtol=0, atol=1e-12)

    # d/dq2 (q2 ⊖ q1) at q2 = q1 (the velocity residual of a standing trajectory): in
    # ambient coordinates (quaternion entries perturbed off the unit sphere, which
    # quat_log handles through atan2), against central differences, 1e-8 as above.
    diff_at = jax.jit(lambda b: configuration.difference(ch, q, b))
    j_diff = np.asarray(jax.jacfwd(diff_at)(q))
    assert np.all(np.isfinite(j_diff))
    np.testing.assert_allclose(j_diff, _central_fd(diff_at, q, 1e-5), rtol=0, atol=1e-8)
