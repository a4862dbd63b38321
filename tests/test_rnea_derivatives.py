"""Analytic derivatives of the step's physics (`rnea_derivatives`, `physics.feature_derivatives`:
τ, the contact point positions and velocities, in q's coordinates and in q̇) against two
oracles at random states:

    jax.jacfwd of the pass itself (`physics._features`, forward mode through kinematics,
        RNE, passive, fluid and contact forces): the rule the custom JVP used before.
        Tolerance 1e-10 relative to the block's largest entry: both are exact derivatives
        in float64 and differ only by the order of the sums (measured ≤ 1e-14; a wrong
        term, e.g. a missing Coriolis or spring part, is O(1e-2) or larger).
    central finite differences of the same function, step 1e-6 (1e-6 of the random pose's
        scale): truncation O(h²) ≈ 1e-12, rounding ≈ 1e-16 · |τ| / h ≈ 1e-10 of the
        largest entry. Tolerance 1e-6 relative to the block's largest entry.

Cases: a tiny MJCF written here with every joint kind the pass handles (free root, two
ball joints, two hinges on one body, a slide and a hinge on one body, springs, dampers,
armature, gravity off the z axis), a contact point and a fluid plate on the ball-jointed
chain: both oracles. The hopper of the solver tests (a third-party-style model, springs
and dampers), the biped (contacts) and the swimmer (fluid plates): finite differences (the
biped's jacfwd oracle is `test_physics.test_step_features_jvp_with_fixed_arguments`, which
runs the custom JVP). Every character of `characters.SPECS` and the hopper against jacfwd,
and the remaining characters by finite differences, in the slow suite (jacfwd through a
25-dof character compiles for ~30 s on this CPU).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import HOPPER
from helpers import random_pose

from cio_jax.model import configuration, physics, rigid_body, rnea_derivatives
from cio_jax.model.character import CharacterSpec, ContactPoint, load_character
from cio_jax.model.characters import SPECS

TINY_XML = """
<mujoco model="derivatives">
  <option gravity="0.5 -0.3 -9.81"/>
  <worldbody>
    <body name="base" pos="0 0 1">
      <freejoint name="root"/>
      <geom type="box" size="0.1 0.05 0.03" mass="2"/>
      <body name="arm" pos="0.2 0 0" quat="0.9 0.1 0.3 0.2">
        <joint name="shoulder" type="ball" damping="0.3" armature="0.01"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
        <body name="fore" pos="0.3 0 0">
          <joint name="elbow" type="hinge" axis="0 0 1" stiffness="2" damping="0.2" springref="0.3"/>
          <joint name="elbow_twist" type="hinge" axis="0 1 0" pos="0.05 0 0" stiffness="1"/>
          <geom type="capsule" fromto="0 0 0 0.2 0.05 0" size="0.02"/>
          <body name="hand" pos="0.2 0 0">
            <joint name="reach" type="slide" axis="1 0 0.3" stiffness="5" damping="0.5"/>
            <joint name="wrist" type="hinge" axis="1 0 0"/>
            <geom name="fin" type="box" size="0.08 0.05 0.004" pos="0.05 0 0" quat="0.8 0 0.6 0"/>
            <site name="tip" pos="0.1 0.02 0"/>
          </body>
        </body>
      </body>
      <body name="leg" pos="-0.1 0 -0.05">
        <joint name="hip" type="ball"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03"/>
        <site name="foot" pos="0 0 -0.3"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

SLOW = [pytest.param(name, marks=pytest.mark.slow) for name in SPECS if name not in ("biped", "swimmer")]
FD_STEP = 1e-6


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "tiny.xml"
    path.write_text(TINY_XML)
    return load_character(CharacterSpec(
        xml=str(path), root_joints=("root",), fluid_geoms=("fin",), medium_density=1000.0, goal_space="3d",
        contact_points=(ContactPoint("tip", site="tip"), ContactPoint("foot", site="foot"))))


def _character(name, request):
    if name == "tiny":
        return request.getfixturevalue("tiny")
    return load_character(HOPPER if name == "hopper" else SPECS[name])


def _state(ch, seed=5):
    rng = np.random.default_rng(seed)
    q = random_pose(ch.mj_model, rng)
    return tuple(jnp.asarray(x) for x in (q, rng.normal(size=ch.nv), 5 * rng.normal(size=ch.nv),
                                          50 * rng.normal(size=(ch.n_contacts, 3)), rng.normal(size=ch.nv)))


def _analytic(ch, args):
    def fn(q, v, a, f, w):
        _, pos, kin = physics._tau(ch, q, v, a, f)
        d = physics.feature_derivatives(ch, kin, pos, q, v, a, f, w)
        return d.tau_q, d.pos_q, d.vel_q, d.tau_qvel, d.mass
    return [np.asarray(x) for x in jax.jit(fn)(*args)]


def _jacfwd(ch, args):
    def fn(q, v, a, f, w):
        in_q = jax.jacfwd(lambda x: physics._features(ch, x, v, a, f, w))(q)
        return (*in_q, jax.jacfwd(lambda x: physics._features(ch, q, x, a, f, w)[0])(v),
                jax.jacfwd(lambda x: physics._features(ch, q, v, x, f, w)[0])(a))
    return [np.asarray(x) for x in jax.jit(fn)(*args)]


def _finite_differences(ch, args):
    """Central differences in every coordinate of q, q̇ and q̈, one vmapped primal."""
    q, v, a, f, w = args
    nq, nv = ch.nq, ch.nv
    steps = FD_STEP * jnp.eye(nq + 2 * nv, dtype=q.dtype)
    shifts = jnp.concatenate([steps, -steps])

    def features(shift):
        return physics._features(ch, q + shift[:nq], v + shift[nq:nq + nv], a + shift[nq + nv:], f, w)

    out = jax.jit(jax.vmap(features))(shifts)
    n = nq + 2 * nv
    jac = [np.moveaxis(np.asarray((o[:n] - o[n:]) / (2 * FD_STEP)), 0, -1) for o in out]
    return [jac[0][:, :nq], jac[1][..., :nq], jac[2][..., :nq], jac[0][:, nq:nq + nv], jac[0][:, nq + nv:]]


def _assert_blocks(ours, oracle, rtol, labels=("dτ/dq", "dp/dq", "dv_c/dq", "dτ/dq̇", "dτ/dq̈ = M")):
    assert len(ours) == len(oracle)
    for label, o, r in zip(labels, ours, oracle):
        assert o.shape == r.shape, label
        if r.size:
            scale = max(np.abs(r).max(), 1e-9)
            err = np.abs(o - r).max() / scale
            assert err < rtol, f"{label}: {err:.2e} of the largest entry {scale:.3g}"


@pytest.mark.parametrize("name", ["tiny", pytest.param("hopper", marks=pytest.mark.slow), *SLOW])
def test_feature_derivatives_match_jacfwd(name, request):
    ch = _character(name, request)
    args = _state(ch)
    if name == "tiny":  # the root quaternion off the unit sphere: the kinematics normalises it
        args = (args[0].at[3:7].multiply(1.3), *args[1:])
    _assert_blocks(_analytic(ch, args), _jacfwd(ch, args), 1e-10)


@pytest.mark.parametrize("name", ["tiny", "hopper", pytest.param("biped", marks=pytest.mark.slow),
                                  pytest.param("swimmer", marks=pytest.mark.slow), *SLOW])  # make test ≤ ~8 min
def test_feature_derivatives_match_finite_differences(name, request):
    ch = _character(name, request)
    args = _state(ch, seed=11)
    _assert_blocks(_analytic(ch, args), _finite_differences(ch, args), 1e-6)


def test_to_coordinates_inverts_the_tangent_map(tiny):
    """The derivatives are taken in the tangent δ of `configuration.integrate` and turned into
    q's coordinates by `to_coordinates` (G [nv, nq]); with ∂(q ⊕ δ)/∂δ = P [nq, nv] at δ = 0,
    G P = 1, so the coordinates' derivative (checked against jacfwd above) applied to the
    JVP's tangent P δ gives back the tangent derivative. Also off the unit sphere (the
    kinematics normalises). 1e-12: both are exact, O(1) entries."""
    ch = tiny
    q = _state(ch, seed=2)[0]
    for scale in (1.0, 1.3):
        x = q.at[3:7].multiply(scale).at[7:11].multiply(1.0 / scale)
        g = configuration.to_coordinates(ch, x, jnp.eye(ch.nv, dtype=x.dtype))
        p = jax.jacfwd(lambda d, x=x: configuration.integrate(ch, x, d))(jnp.zeros(ch.nv, x.dtype))
        np.testing.assert_allclose(np.asarray(g @ p), np.eye(ch.nv), rtol=0, atol=1e-12)


def test_mass_matrix_from_subtree_inertias(tiny):
    """`rnea_derivatives.mass_matrix` (the JVP's M(q) when q and q̇ carry no tangent) on the
    ball-joint model equals MuJoCo's mj_fullM to rounding, 1e-12 relative (test_rigid_body.py
    checks the hinge and free-joint models)."""
    import mujoco

    q = _state(tiny, seed=4)[0]
    ours = jax.jit(lambda q: rnea_derivatives.mass_matrix(tiny, rigid_body.kinematics(tiny, q)))(q)
    m = tiny.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(q)
    mujoco.mj_forward(m, d)
    theirs = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, theirs)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12 * np.abs(theirs).max())
