"""`physics.inverse_dynamics` and `physics.step_physics` against MuJoCo's C engine.

Oracles, per random state (q, v, a, f) of the biped (contacts), the swimmer (fluid) and
the tiny hopper (joint damping and a spring: passive forces):
    mujoco.mj_inverse on ch.mj_model (its contact and limit constraints are disabled),
    J_c from mujoco.mj_jac at the contact points, contact points from data.site_xpos,
    the fluid force from tests/helpers.py (the docstring's uncollapsed lift/drag form)
    mapped by mj_jac at each fin's centre:
        τ = qfrc_inverse − Σ_c J_cᵀ f_c − Σ_g J_gᵀ F_g.
Each character's batch compiles once (module-scoped fixture) and the last state is the
reference pose at rest, with contact forces solved by least squares for zero root force.

Tolerance: 1e-9 relative to the largest entry of the reference vector. `rigid_body` and
MuJoCo run the same recursive Newton–Euler algorithm in float64 (differences ~1e-15);
any modelling difference (a missing armature, passive or gravity term, a wrong Jacobian)
is O(1e-3) or more.
"""

import jax
import mujoco
import numpy as np
import pytest
from helpers import plate_force_reference, plate_geometry_reference, point_jacobian, random_pose

from cio_jax.model import fluid, physics

N_RANDOM = 10
RTOL = 1e-9


def _close(ours, ref, scale=None, rtol=RTOL):
    """|ours − ref| ≤ rtol · scale, scale = max |ref| unless given (when ref is the small
    difference of large terms, pass the size of the terms)."""
    ours, ref = np.asarray(ours), np.asarray(ref)
    scale = np.abs(ref).max() if scale is None else scale
    np.testing.assert_allclose(ours, ref, rtol=0, atol=rtol * max(scale, 1e-12))


def _standing_forces(ch) -> np.ndarray:
    """Contact forces [C, 3] cancelling the root part of the gravity load in the
    reference pose at rest: least squares (min norm) on the root rows of Σ J_cᵀ f_c."""
    m = ch.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = ch.reference_qpos
    mujoco.mj_inverse(m, d)
    bias = np.array(d.qfrc_inverse)
    body_pos = [(int(b), d.xpos[b] + d.xmat[b].reshape(3, 3) @ p)
                for b, p in zip(ch.contact_body, ch.contact_local_pos)]
    jt = np.concatenate([point_jacobian(m, d, p, b).T for b, p in body_pos], axis=1)  # [nv, 3C]
    rows = jt[ch.root_dofs]
    f, *_ = np.linalg.lstsq(rows, bias[ch.root_dofs], rcond=None)
    assert np.allclose(rows @ f, bias[ch.root_dofs], atol=1e-9 * np.abs(bias).max())
    return f.reshape(ch.n_contacts, 3)


def _oracle(ch, q, v, a, f):
    """(qfrc_inverse, τ, contact positions [C, 3], contact Jacobians [C, nv, 3]) from C."""
    m = ch.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.qacc[:] = q, v, a
    mujoco.mj_inverse(m, d)
    qfrc = np.array(d.qfrc_inverse)
    tau = qfrc.copy()
    pos, jac = [], []
    for c, cp in enumerate(ch.spec.contact_points):
        p = np.array(d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, cp.site)])
        jp = point_jacobian(m, d, p, int(ch.contact_body[c]))
        tau -= jp.T @ f[c]
        pos.append(p)
        jac.append(jp.T)
    for g in ch.fluid_geom:
        axis, area = plate_geometry_reference(m, int(g))
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_GEOM, int(g), vel, 0)  # [ang, lin], world
        normal = d.geom_xmat[g].reshape(3, 3)[:, axis]
        force = plate_force_reference(vel[3:], normal, area, ch.spec.medium_density, fluid.PARASITIC_DRAG)
        tau -= point_jacobian(m, d, d.geom_xpos[g], int(m.geom_bodyid[g])).T @ force
    return qfrc, tau, np.array(pos).reshape(-1, 3), np.array(jac).reshape(-1, ch.nv, 3)


@pytest.fixture(scope="module", params=["biped", "swimmer", "hopper"])
def batch(request):
    ch = request.getfixturevalue(request.param)
    rng = np.random.default_rng(1)
    q = np.stack([random_pose(ch.mj_model, rng) for _ in range(N_RANDOM)] + [ch.reference_qpos])
    v = np.concatenate([rng.normal(size=(N_RANDOM, ch.nv)), np.zeros((1, ch.nv))])
    a = np.concatenate([5 * rng.normal(size=(N_RANDOM, ch.nv)), np.zeros((1, ch.nv))])
    weight = ch.total_mass * 9.81
    f = weight / max(ch.n_contacts, 1) * rng.normal(size=(N_RANDOM, ch.n_contacts, 3))
    stand = _standing_forces(ch) if ch.n_contacts else np.zeros((ch.n_contacts, 3))
    f = np.concatenate([f, stand[None]])

    inv = jax.jit(jax.vmap(lambda q, v, a: physics.inverse_dynamics(ch, q, v, a)))
    step = jax.jit(jax.vmap(lambda q, v, a, f: physics.step_physics(ch, q, v, a, f)[:3]))
    ours_inv = np.asarray(inv(q, v, a))
    tau, pos, jac = (np.asarray(x) for x in step(q, v, a, f))
    refs = [_oracle(ch, *s) for s in zip(q, v, a, f)]
    return dict(ch=ch, q=q, v=v, a=a, f=f, inv=ours_inv, tau=tau, pos=pos, jac=jac,
                ref_inv=np.stack([r[0] for r in refs]), ref_tau=np.stack([r[1] for r in refs]),
                ref_pos=[r[2] for r in refs], ref_jac=[r[3] for r in refs])


def test_model_has_mujoco_constraints_disabled(batch):
    # The oracle is only the unconstrained inverse dynamics if MuJoCo adds no contact or
    # joint-limit forces; load_character must have disabled both (exact flags).
    flags = batch["ch"].mj_model.opt.disableflags
    assert flags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert flags & mujoco.mjtDisableBit.mjDSBL_LIMIT


def test_inverse_dynamics_matches_mj_inverse(batch):
    for ours, ref in zip(batch["inv"], batch["ref_inv"]):
        _close(ours, ref)


def test_step_physics_tau_matches_mujoco(batch):
    # τ = mj_inverse − Σ J_cᵀ f_c (biped, hopper) − Σ J_gᵀ F_g (swimmer), all from C.
    # Scale: the inverse-dynamics term (at the standing entry τ ≈ 0 is a cancellation).
    for ours, ref, inv in zip(batch["tau"], batch["ref_tau"], batch["ref_inv"]):
        _close(ours, ref, scale=max(np.abs(ref).max(), np.abs(inv).max()))


def test_step_physics_forces_enter_with_minus_sign(batch):
    # A test that separates the two parts: τ + Σ J_cᵀ f_c (our own Jacobians) must be
    # the force-free inverse dynamics of C, so a sign error or a missing transpose in the
    # force term fails here even if some other term compensated above.
    ch = batch["ch"]
    if not ch.n_contacts:
        pytest.skip("no contact points")
    for tau, jac, f, ref in zip(batch["tau"], batch["jac"], batch["f"], batch["ref_inv"]):
        _close(tau + np.einsum("cvk,ck->v", jac, f), ref)


def test_contact_points_and_jacobians_match_mujoco(batch):
    # Positions: forward kinematics of the same tree, 1e-12 m absolute (coordinates O(1)).
    # Jacobians: mj_jac at the same world point, RTOL relative.
    ch = batch["ch"]
    if not ch.n_contacts:
        pytest.skip("no contact points")
    for pos, jac, rpos, rjac in zip(batch["pos"], batch["jac"], batch["ref_pos"], batch["ref_jac"]):
        np.testing.assert_allclose(pos, rpos, rtol=0, atol=1e-12)
        _close(jac, rjac)


def test_root_pose_matches_mujoco_kinematics(batch):
    # The free root's closed form (no tree pass) against C's mj_kinematics at the random
    # poses: position exact to 1e-12 m, rotation to 1e-12 (entries O(1)).
    ch, m = batch["ch"], batch["ch"].mj_model
    d = mujoco.MjData(m)
    pose = jax.jit(jax.vmap(lambda q: physics.root_pose(ch, q)))
    pos, rot = (np.asarray(x) for x in pose(batch["q"]))
    for q, p, r in zip(batch["q"], pos, rot):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(p, d.xpos[ch.root_body], rtol=0, atol=1e-12)
        np.testing.assert_allclose(r, d.xmat[ch.root_body].reshape(3, 3), rtol=0, atol=1e-12)


def test_standing_at_rest_needs_no_root_force(batch):
    # Reference pose, zero velocity and acceleration, contact forces from least squares
    # on C's Jacobians (last batch entry): the root force must vanish, 1e-9 of body
    # weight (the lstsq solve itself is exact to ~1e-14); the swimmer (zero gravity, at
    # rest) needs no force at all. And the forces carry exactly the weight: Σ f_z = m g.
    ch = batch["ch"]
    tau = batch["tau"][-1]
    weight = ch.total_mass * 9.81
    np.testing.assert_allclose(tau[ch.root_dofs], 0.0, rtol=0, atol=1e-9 * weight)
    if ch.n_contacts:
        np.testing.assert_allclose(batch["f"][-1][:, 2].sum(), weight, rtol=1e-12)
    else:
        np.testing.assert_allclose(tau, 0.0, rtol=0, atol=1e-12)


def test_free_root_translation_force_is_weight_minus_contact_forces(batch):
    # Hand computation, no MuJoCo: the free joint's translational dofs are the world axes
    # and every point's translational Jacobian on them is the identity, so at rest
    # τ_root,lin + Σ_c f_c = −m g_vec (= m g ẑ; 0 for the zero-gravity swimmer) whatever
    # the pose and the forces (last batch entry). 1e-9 relative to m · 9.81.
    ch = batch["ch"]
    lin = batch["tau"][-1][ch.root_dofs[:3]] + batch["f"][-1].sum(axis=0)
    expected = -ch.total_mass * np.asarray(ch.mj_model.opt.gravity)
    np.testing.assert_allclose(lin, expected, rtol=0, atol=1e-9 * ch.total_mass * 9.81)


@pytest.mark.parametrize("arg", [0, (1, 2, 3, 4)])  # every branch of the rule, q alone and q fixed
def test_step_features_jvp_with_fixed_arguments(biped, arg):
    """The custom JVP of `step_features` when only some arguments carry tangents (the
    others are symbolic zeros, as in the T = 1 control step where q and q̇ are fixed)
    equals plain autodiff of the same function, on a random biped state (contacts: every
    branch). Tolerance 1e-9 relative: both are exact derivatives in float64 (the custom
    rule reorders sums, ~1e-14)."""
    rng = np.random.default_rng(3)
    ch = biped
    args = [jax.numpy.asarray(x) for x in (random_pose(ch.mj_model, rng), rng.normal(size=ch.nv),
                                             5 * rng.normal(size=ch.nv), rng.normal(size=(ch.n_contacts, 3)),
                                             rng.normal(size=ch.nv))]
    argnums = arg if isinstance(arg, tuple) else (arg,)
    ours = jax.jit(jax.jacfwd(lambda *a: physics.step_features(ch, *a), argnums=argnums))(*args)
    plain = jax.jit(jax.jacfwd(lambda *a: physics._features(ch, *a), argnums=argnums))(*args)
    for o, p in zip(jax.tree.leaves(ours), jax.tree.leaves(plain)):
        _close(o, p, scale=max(np.abs(np.asarray(p)).max(), 1.0))
