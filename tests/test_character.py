"""`load_character` spec validation (each error names its field, and what is allowed), and
contact points given as (body, local position) against MuJoCo's own kinematics."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import random_pose

from cio_jax.model import physics
from cio_jax.model.character import ContactPoint, SpecError, load_character
from cio_jax.model.characters import BIPED, SWIMMER

# load_character raises before any model work for these specs, so they cost nothing.
CASES = {
    "unknown_site": (
        dataclasses.replace(BIPED, contact_points=(ContactPoint("heel", site="no_such_site"),)),
        r"contact_points\[0\] \('heel'\): unknown site 'no_such_site'; the model's sites are \[.*'heel_in_l'",
    ),
    "unknown_body": (
        dataclasses.replace(BIPED, contact_points=(ContactPoint("p", body="no_such_body"),)),
        r"contact_points\[0\] \('p'\): unknown body 'no_such_body'; the model's bod(?:y|ie)s are \[.*'foot_l'",
    ),
    "unknown_root_joint": (
        dataclasses.replace(BIPED, root_joints=("pelvis_free",)),
        r"root_joints: unknown joint 'pelvis_free'; the model's joints are \['root', 'hip_x_l'",
    ),
    "unknown_actuated_joint": (
        dataclasses.replace(BIPED, actuated_joints=("hip_x_l", "elbow")),
        r"actuated_joints: unknown joint 'elbow'; the model's joints are \[.*'knee_l'",
    ),
    "root_joint_actuated": (
        dataclasses.replace(BIPED, actuated_joints=("root", "hip_x_l")),
        r"actuated_joints: \['root'\] are root joints",
    ),
    "unknown_fluid_geom": (
        dataclasses.replace(SWIMMER, fluid_geoms=("fin_xx",)),
        r"fluid_geoms: unknown geom 'fin_xx'; the model's geoms are \[.*'fin_fl'",
    ),
    "fluid_geom_not_a_box": (
        dataclasses.replace(SWIMMER, fluid_geoms=("fin_fl", "body")),
        r"fluid_geoms: geom 'body' is not a box; .*must be box geoms",
    ),
    "negative_density": (
        dataclasses.replace(SWIMMER, medium_density=-1.0),
        r"medium_density: must be >= 0 kg/m\^3, got -1.0",
    ),
    "fluid_geoms_without_density": (
        dataclasses.replace(SWIMMER, medium_density=0.0),
        r"medium_density: fluid_geoms are given but the density is 0",
    ),
    "duplicate_contact_name": (
        dataclasses.replace(BIPED, contact_points=(ContactPoint("a", site="heel_in_l"),
                                                   ContactPoint("a", site="toe_in_l"))),
        r"contact_points\[1\] \('a'\): duplicate contact point name",
    ),
    "site_and_body": (
        dataclasses.replace(BIPED, contact_points=(ContactPoint("a", site="heel_in_l", body="foot_l"),)),
        r"contact_points\[0\] \('a'\): give exactly one of site=, body= or geom=",
    ),
    "neither_site_nor_body": (
        dataclasses.replace(BIPED, contact_points=(ContactPoint("a"),)),
        r"contact_points\[0\] \('a'\): give exactly one of site=, body= or geom=",
    ),
    "missing_xml": (
        dataclasses.replace(BIPED, xml="/nonexistent/biped.xml"),
        r"xml: no MJCF file at '/nonexistent/biped.xml'",
    ),
    "unknown_keyframe": (
        dataclasses.replace(BIPED, keyframe="stand"),
        r"keyframe: unknown keyframe 'stand'; the model's keyframes are \[\]",
    ),
    "bad_goal_space": (
        dataclasses.replace(BIPED, goal_space="2d"),
        r"goal_space: must be 'horizontal' or '3d', got '2d'",
    ),
    "nonpositive_friction": (
        dataclasses.replace(BIPED, friction=0.0),
        r"friction: must be > 0, got 0.0",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_spec_errors_name_field_and_allowed_values(case):
    # Exact message patterns: a message that drops the field name or the list of allowed
    # names fails here. SpecError is a ValueError (callers may catch either).
    spec, pattern = CASES[case]
    with pytest.raises(SpecError, match=pattern):
        load_character(spec)
    assert issubclass(SpecError, ValueError)


def test_nonpositive_timestep_override_is_rejected():
    with pytest.raises(SpecError, match=r"timestep: must be a finite number > 0 seconds, got 0"):
        load_character(BIPED, timestep=0)


def test_body_contact_point_matches_mujoco_site():
    # A third-party-style contact point (body, local position) must sit where MuJoCo puts
    # a site at the same local position on that body. The oracle model is the biped with
    # such a site added through mujoco.MjSpec; compared on random poses. Same forward
    # kinematics in float64: 1e-12 m absolute (coordinates O(1) m).
    local = (0.07, -0.03, -0.06)
    spec = dataclasses.replace(BIPED, contact_points=(
        ContactPoint("probe", body="foot_l", pos=local),
        ContactPoint("heel", site="heel_in_r"),
    ))
    ch = load_character(spec)
    np.testing.assert_allclose(ch.contact_local_pos[0], local)

    mspec = mujoco.MjSpec.from_file(BIPED.xml)
    mspec.body("foot_l").add_site(name="probe", pos=list(local))
    oracle = mspec.compile()
    probe = mujoco.mj_name2id(oracle, mujoco.mjtObj.mjOBJ_SITE, "probe")
    heel = mujoco.mj_name2id(oracle, mujoco.mjtObj.mjOBJ_SITE, "heel_in_r")

    rng = np.random.default_rng(7)
    d_ch, d_or = mujoco.MjData(ch.mj_model), mujoco.MjData(oracle)
    for _ in range(5):
        q = random_pose(ch.mj_model, rng)
        d_ch.qpos[:], d_or.qpos[:] = q, q
        mujoco.mj_kinematics(ch.mj_model, d_ch)
        mujoco.mj_kinematics(oracle, d_or)
        # the character's own description: body frame + local offset (what physics.py uses)
        ours = np.array([d_ch.xpos[b] + d_ch.xmat[b].reshape(3, 3) @ p
                         for b, p in zip(ch.contact_body, ch.contact_local_pos)])
        np.testing.assert_allclose(ours[0], d_or.site_xpos[probe], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ours[1], d_or.site_xpos[heel], rtol=0, atol=1e-12)


def test_body_contact_point_in_mjx():
    # The same check through physics.contact_points (rigid_body kinematics, as the optimiser
    # sees it): a body point placed exactly at a site's local position gives that site's
    # world position (1e-12 m), and body/local tables are what the spec said.
    spec = dataclasses.replace(BIPED, contact_points=(
        ContactPoint("as_body", body="foot_r", pos=(0.145, -0.04, -0.07)),
        ContactPoint("as_site", site="toe_out_r"),
    ))
    ch = load_character(spec)
    assert ch.contact_body[0] == ch.contact_body[1] == mujoco.mj_name2id(
        ch.mj_model, mujoco.mjtObj.mjOBJ_BODY, "foot_r")
    q = random_pose(ch.mj_model, np.random.default_rng(8))
    pos = np.asarray(jax.jit(lambda q: physics.contact_points(ch, physics.forward_kinematics(ch, q)))(jnp.asarray(q)))
    np.testing.assert_allclose(pos[0], pos[1], rtol=0, atol=1e-12)
    d = mujoco.MjData(ch.mj_model)
    d.qpos[:] = q
    mujoco.mj_kinematics(ch.mj_model, d)
    np.testing.assert_allclose(pos[1], d.site_xpos[mujoco.mj_name2id(ch.mj_model, mujoco.mjtObj.mjOBJ_SITE, "toe_out_r")],
                               rtol=0, atol=1e-12)
