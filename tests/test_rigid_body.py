"""`rigid_body` (our kinematics and recursive Newton–Euler pass) against MuJoCo's C engine
on every joint type: the biped, the swimmer and the hopper (free root, hinges, springs and
dampers) and `models/joints.xml` (free, ball, slide, hinge in one chain).

Oracles at random poses, velocities and accelerations:
    mj_kinematics: body and geom poses, centres of mass;
    mj_inverse (constraints disabled): qfrc_inverse;
    mj_fullM: M(q) q̈ for `mass_matrix_times`;
    mj_jac: the point Jacobian of every body's centre of mass.
Tolerance: 1e-12 absolute on poses (entries O(1)), 1e-10 relative to the largest entry
for forces and Jacobians. Both sides run the same algorithms in float64 (measured
differences ≤ 2e-15); a missing term (armature, a spring, the Coriolis part of a ball
joint) is O(1e-2) or larger.
"""

import pathlib
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import point_jacobian, random_pose

from cio_jax.model import rigid_body, rnea_derivatives
from cio_jax.model.character import CharacterSpec, ModelOptionWarning, SpecError, load_character

MODELS = pathlib.Path(__file__).parent / "models"
CHARACTERS = pathlib.Path(rigid_body.__file__).parent / "characters"
N_RANDOM = 4


def _model(path):
    m = mujoco.MjModel.from_xml_path(str(path))
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
    return m


@pytest.fixture(scope="module", params=[CHARACTERS / "biped.xml", CHARACTERS / "swimmer.xml",
                                        MODELS / "hopper3d.xml", MODELS / "joints.xml"],
                ids=lambda p: p.stem)
def states(request):
    m = _model(request.param)
    rng = np.random.default_rng(7)
    q = np.stack([random_pose(m, rng) for _ in range(N_RANDOM)])
    v = rng.normal(size=(N_RANDOM, m.nv))
    a = 5 * rng.normal(size=(N_RANDOM, m.nv))
    ch = types.SimpleNamespace(mj_model=m)  # the module reads only the MuJoCo model

    @jax.jit
    @jax.vmap
    def ours(q, v, a):
        tau, kin = rigid_body.inverse_dynamics(ch, q, v, a)
        jac = jnp.stack([rigid_body.point_jacobian(ch, kin, kin.xipos[b], b) for b in range(1, m.nbody)])
        return tau, kin, rigid_body.mass_matrix_times(ch, kin, a), jac

    return m, q, v, a, ours(jnp.asarray(q), jnp.asarray(v), jnp.asarray(a))


def _c(m, q, v, a):
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.qacc[:] = q, v, a
    mujoco.mj_inverse(m, d)
    return d


def _close(ours, ref, rtol=1e-10):
    ref = np.asarray(ref)
    np.testing.assert_allclose(np.asarray(ours), ref, rtol=0, atol=rtol * max(np.abs(ref).max(), 1e-12))


def test_kinematics_matches_mj_kinematics(states):
    m, q, v, a, (_, kin, _, _) = states
    for i in range(N_RANDOM):
        d = _c(m, q[i], v[i], a[i])
        for ours, ref in [(kin.xpos, d.xpos), (kin.xmat, d.xmat), (kin.xipos, d.xipos),
                          (kin.ximat, d.ximat), (kin.geom_xpos, d.geom_xpos), (kin.geom_xmat, d.geom_xmat)]:
            np.testing.assert_allclose(np.asarray(ours[i]).reshape(ref.shape), ref, rtol=0, atol=1e-12)


def test_inverse_dynamics_matches_mj_inverse(states):
    m, q, v, a, (tau, _, _, _) = states
    for i in range(N_RANDOM):
        _close(tau[i], _c(m, q[i], v[i], a[i]).qfrc_inverse)


def test_mass_matrix_times_matches_mj_fullm(states):
    m, q, v, a, (_, _, m_times_a, _) = states
    for i in range(N_RANDOM):
        d = _c(m, q[i], v[i], a[i])
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        _close(m_times_a[i], full @ a[i])


def test_point_jacobian_matches_mj_jac(states):
    m, q, v, a, (_, _, _, jac) = states
    for i in range(N_RANDOM):
        d = _c(m, q[i], v[i], a[i])
        for b in range(1, m.nbody):
            _close(jac[i, b - 1], point_jacobian(m, d, d.xipos[b], b).T)


def test_unsupported_model_is_refused_by_name(tmp_path):
    xml = tmp_path / "tendon.xml"
    xml.write_text("""<mujoco><worldbody><body name="a"><freejoint name="root"/>
      <geom size="0.1"/><site name="s1"/>
      <body name="b" pos="0 0 -0.3"><joint name="j" type="hinge"/><geom size="0.1"/><site name="s2"/></body>
      </body></worldbody><tendon><spatial name="t"><site site="s1"/><site site="s2"/></spatial></tendon></mujoco>""")
    with pytest.raises(SpecError, match=r"xml: .*tendons \(1\)"):
        load_character(CharacterSpec(xml=str(xml), root_joints=("root",)))


_TENDON_XML = """<mujoco><worldbody><body name="a"><freejoint name="root"/><geom size="0.1"/>
  <body name="b" pos="0 0 -0.3"><joint name="j" type="hinge"/><geom size="0.1"/>
  <body name="c" pos="0 0 -0.3"><joint name="k" type="hinge"/><geom size="0.1"/></body></body>
  </body></worldbody><tendon>{tendons}</tendon>{actuators}</mujoco>"""


def _tendon_model(tmp_path, tendons, actuators=""):
    xml = tmp_path / "fixed.xml"
    xml.write_text(_TENDON_XML.format(tendons=tendons, actuators=actuators))
    return CharacterSpec(xml=str(xml), root_joints=("root",), timestep=0.002)


def test_fixed_tendons_that_do_nothing_load_with_a_note(tmp_path):
    # a coupling written for display or sensors (no stiffness, damping, limit or actuator)
    spec = _tendon_model(tmp_path, '<fixed name="couple"><joint joint="j" coef="1"/><joint joint="k" coef="-1"/>'
                                   '</fixed><fixed><joint joint="k" coef="1"/></fixed>')
    with pytest.warns(ModelOptionWarning, match=r"fixed tendons \['couple', 'tendon1'\] have no stiffness") as caught:
        ch = load_character(spec)
    assert len(caught) == 1 and ch.mj_model.ntendon == 2
    assert ch.notes == (str(caught[0].message).removeprefix("fixed.xml: "),)


@pytest.mark.parametrize("tendons, actuators, refused", [
    ('<fixed name="spring" stiffness="10"><joint joint="j" coef="1"/></fixed>', "", r"'spring' \(stiffness\)"),
    ('<fixed name="lim" limited="true" range="-1 1"><joint joint="k" coef="1"/></fixed>'
     '<fixed name="idle"><joint joint="j" coef="1"/></fixed>', "", r"tendons \(1\): 'lim' \(limit\);"),
    ('<fixed name="pull" damping="1"><joint joint="j" coef="1"/></fixed>', '<actuator><motor tendon="pull"/></actuator>',
     r"'pull' \(damping, actuator\)"),
])
def test_fixed_tendons_that_act_are_refused_by_name(tmp_path, tendons, actuators, refused):
    with pytest.raises(SpecError, match=r"xml: the soft inverse dynamics does not support .*" + refused):
        load_character(_tendon_model(tmp_path, tendons, actuators))


def test_mass_matrix_matches_mj_fullm(states):
    # M(q) from the subtree inertias (`rnea_derivatives.mass_matrix`, used by the custom JVP of
    # physics.step_features)
    m, q, v, a, _ = states
    ch = types.SimpleNamespace(mj_model=m)
    full_of = jax.jit(lambda q: rnea_derivatives.mass_matrix(ch, rigid_body.kinematics(ch, q)))
    for i in range(N_RANDOM):
        d = _c(m, q[i], v[i], a[i])
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        _close(full_of(jnp.asarray(q[i])), full)
