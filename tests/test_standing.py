"""`start_pose: stand` (model/standing.py): a model whose reference pose is no stance starts
from the standing pose nearest it. A quadruped with its legs spread flat in the air at
`qpos0` stands on all four feet, a biped whose feet float 0.1 m is lowered onto them, and
a bad value names the field and the allowed ones.

Each stand compiles one small Levenberg–Marquardt solve (seconds; the persistent cache
makes re-runs cheap). The geoms' lowest points are computed here again, from MuJoCo's own
kinematics and the shapes (spheres and capsules), independently of standing._lowest."""

import dataclasses
import json
import textwrap
import warnings

import mujoco
import numpy as np
import pytest
from test_third_party import WALKER_XML

from cio_jax.config.build import character_spec, compose
from cio_jax.model.character import ModelOptionWarning, SpecError, load_character
from cio_jax.model.characters import SWIMMER, load_spec_file

TOL = 1e-3  # m: the contact points' heights, and how far below the floor anything may reach

# Legs along ±y at the torso's corners, hip and knee hinges about x (positive angles turn a
# leg down), a sphere foot at each leg's end; at qpos0 the legs lie flat, feet 0.5 m up.
_LEG = """
      <body pos="{x} {y} 0">
        <joint name="hip_{n}" type="hinge" axis="{a} 0 0" range="-30 100"/>
        <geom name="thigh_{n}" type="capsule" fromto="0 0 0 0 {l} 0" size="0.03"/>
        <body pos="0 {l} 0">
          <joint name="knee_{n}" type="hinge" axis="{a} 0 0" range="-10 120"/>
          <geom name="shin_{n}" type="capsule" fromto="0 0 0 0 {l} 0" size="0.025"/>
          <geom name="foot_{n}" type="sphere" pos="0 {l} 0" size="0.03"/>
        </body>
      </body>"""
LEGS = (("fl", 0.2, 1), ("fr", 0.2, -1), ("hl", -0.2, 1), ("hr", -0.2, -1))
QUADRUPED_XML = f"""
<mujoco model="sprawl">
  <compiler angle="degree"/>
  <option timestep="0.05"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="torso" pos="0 0 0.5">
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.25 0.1 0.05"/>
      {"".join(_LEG.format(n=n, x=x, y=0.1 * s, a=-s, l=0.2 * s) for n, x, s in LEGS)}
    </body>
  </worldbody>
</mujoco>
"""
# each foot's point: the sphere's pole along its leg (the geom's frame is the shin's)
QUADRUPED_YAML = "xml: sprawl.xml\nroot_joints: [root]\nkind: walker\nstart_pose: stand\ncontact_points:\n" + "".join(
    f"  - {{name: {n}, geom: foot_{n}, pos: [0, {0.03 * s}, 0]}}\n" for n, _, s in LEGS)

# test_third_party's walker with its torso 0.1 m higher and away from the origin: straight
# legs, the tips of the shins' caps 0.1 m above the floor
BIPED_XML = WALKER_XML.replace('<body name="torso" pos="0 0 0.785">', '<body name="torso" pos="0.3 -0.2 0.885">')
assert BIPED_XML != WALKER_XML
BIPED_YAML = """
xml: walker.xml
root_joints: [root]
kind: walker
start_pose: stand
contact_points:
  - {name: foot_l, geom: shin_l, pos: [0, 0, -0.235]}
  - {name: foot_r, geom: shin_r, pos: [0, 0, -0.235]}
"""


def _load(tmp_path, xml_name, xml, yaml, **changes):
    (tmp_path / xml_name).write_text(xml)
    path = tmp_path / "spec.yaml"
    path.write_text(textwrap.dedent(yaml))
    spec = dataclasses.replace(load_spec_file(path), **changes)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ModelOptionWarning)
        ch = load_character(spec)
    failed = [str(w.message) for w in caught if "start pose" in str(w.message)]
    assert not failed, failed  # a stand that leaves a point off the ground, or a geom below it, warns
    return ch


def _pose(ch, q):
    d = mujoco.MjData(ch.mj_model)
    d.qpos[:] = q
    mujoco.mj_kinematics(ch.mj_model, d)
    return d


def _contact_heights(ch, d):
    b = ch.contact_body
    return (d.xpos[b] + np.einsum("cij,cj->ci", d.xmat[b].reshape(-1, 3, 3), ch.contact_local_pos))[:, 2]


def _lowest_points(ch, d) -> dict:
    """Each non-plane geom's lowest point (m): spheres, capsules (both cap ends) and boxes."""
    m, out = ch.mj_model, {}
    for g in range(m.ngeom):
        t, size, z, rot = m.geom_type[g], m.geom_size[g], d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3)
        if t == mujoco.mjtGeom.mjGEOM_SPHERE:
            out[m.geom(g).name] = z[2] - size[0]
        elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            ends = [z + s * size[1] * rot[:, 2] for s in (-1, 1)]
            out[m.geom(g).name] = min(e[2] for e in ends) - size[0]
        elif t == mujoco.mjtGeom.mjGEOM_BOX:
            corners = [z + rot @ ((2 * np.array(s) - 1) * size) for s in np.ndindex(2, 2, 2)]
            out[m.geom(g).name] = min(c[2] for c in corners)
    return out


def test_a_quadruped_with_its_legs_flat_in_the_air_stands_on_four_feet(tmp_path):
    ch = _load(tmp_path, "sprawl.xml", QUADRUPED_XML, QUADRUPED_YAML)
    m = ch.mj_model
    before = _pose(ch, m.qpos0)
    np.testing.assert_allclose(_contact_heights(ch, before), 0.5, atol=1e-9)  # qpos0: no stance

    after = _pose(ch, ch.reference_qpos)
    heights = _contact_heights(ch, after)
    assert np.all(np.abs(heights) <= TOL), heights
    lowest = _lowest_points(ch, after)
    assert min(lowest.values()) >= -TOL, lowest  # nothing below the floor, the feet included
    assert lowest["torso"] > 0.02, lowest  # the legs carry the body
    np.testing.assert_allclose(ch.reference_qpos[:2], 0.0, atol=1e-12)  # root x, y kept
    np.testing.assert_allclose(after.xmat[ch.root_body].reshape(3, 3)[:, 2], [0, 0, 1], atol=1e-3)  # upright
    com = np.sum(m.body_mass[:, None] * after.xipos, 0) / m.body_mass.sum()
    feet = after.xpos[ch.contact_body] + np.einsum("cij,cj->ci", after.xmat[ch.contact_body].reshape(-1, 3, 3),
                                                   ch.contact_local_pos)
    np.testing.assert_allclose(com[:2], feet[:, :2].mean(0), atol=1e-3)  # over the support
    hinges = ch.reference_qpos[7:]
    low, high = ch.limited_range.T
    assert np.all(hinges >= low) and np.all(hinges <= high)
    assert np.all(hinges > 0.2), np.degrees(hinges)  # the legs turned down, all four alike
    np.testing.assert_allclose(hinges, hinges[0], atol=1e-3)
    assert ch.standing_height == pytest.approx(after.xpos[ch.root_body][2])
    note = ch.notes[-1]
    assert note.startswith("start pose: root lowered ") and "4 of 4 contact points on the ground" in note, note
    assert "nothing else below it" in note and "not converged" not in note, note


@pytest.mark.slow  # 19 s cold; the quadruped above keeps the stand solve in make test
def test_a_biped_whose_feet_float_is_lowered_onto_them(tmp_path):
    ch = _load(tmp_path, "walker.xml", BIPED_XML, BIPED_YAML)
    before = _contact_heights(ch, _pose(ch, ch.mj_model.qpos0))
    np.testing.assert_allclose(before, 0.1, atol=1e-9)
    after = _pose(ch, ch.reference_qpos)
    assert np.all(np.abs(_contact_heights(ch, after)) <= TOL)
    assert min(_lowest_points(ch, after).values()) >= -TOL
    q0 = ch.mj_model.qpos0
    assert ch.reference_qpos[2] == pytest.approx(q0[2] - 0.1, abs=TOL)  # lowered 0.1 m ...
    np.testing.assert_allclose(ch.reference_qpos[:2], q0[:2], atol=1e-12)  # ... straight down
    np.testing.assert_allclose(ch.reference_qpos[3:], q0[3:], atol=1e-2)  # the pose kept: it stood
    assert "start pose: root lowered 0.100 m, 2 of 2 contact points on the ground" in ch.notes[-1]
    # the reference start, the default, is the model's own pose
    ref = _load(tmp_path, "walker.xml", BIPED_XML, BIPED_YAML, start_pose="reference")
    np.testing.assert_array_equal(ref.reference_qpos, q0)
    assert not any(n.startswith("start pose") for n in ref.notes)


@pytest.mark.parametrize("value", ["sit", "Stand", None])
def test_a_bad_start_pose_names_the_field_and_the_values(tmp_path, value):
    with pytest.raises(SpecError, match=rf"start_pose: must be 'reference' or 'stand', got {value!r}"):
        _load(tmp_path, "walker.xml", BIPED_XML, BIPED_YAML, start_pose=value)


def test_stand_needs_contact_points():
    with pytest.raises(SpecError, match=r"start_pose: 'stand' needs contact points .* 'swimmer' has none"):
        load_character(dataclasses.replace(SWIMMER, start_pose="stand"))


def test_start_pose_is_a_command_line_override(tmp_path):
    (tmp_path / "walker.xml").write_text(BIPED_XML)
    path = tmp_path / "spec.yaml"
    path.write_text(textwrap.dedent(BIPED_YAML).replace("start_pose: stand\n", ""))
    for name in ("optimize", "train"):
        assert character_spec(compose(name, [f"character={path}"])).start_pose == "reference"
        cfg = compose(name, [f"character={path}", "start_pose=stand"])
        assert character_spec(cfg).start_pose == "stand"
        bad = character_spec(compose(name, [f"character={path}", "start_pose=sit"]))
        with pytest.raises(SpecError, match=r"start_pose: must be 'reference' or 'stand', got 'sit'"):
            load_character(bad)


# In the style of a published humanoid (the gym-era humanoid.xml): RK4 at 3 ms, no keyframe,
# sphere feet named only as geoms of unnamed bodies, inert fixed hip-knee tendons, knees whose
# range excludes qpos0 (-160° to -2°), joint springs and damping; at qpos0 the feet's lowest
# points float 0.107 m above the floor.
_HUMANOID_LEG = """
          <body name="{s}_thigh" pos="0 {y} -0.04">
            <joint name="{s}_hip_x" axis="1 0 0" range="{hx}" damping="5" stiffness="10" armature="0.01"/>
            <joint name="{s}_hip_z" axis="0 0 1" range="{hz}" damping="5" stiffness="10" armature="0.01"/>
            <joint name="{s}_hip_y" axis="0 1 0" range="-110 20" damping="5" stiffness="20" armature="0.008"/>
            <geom name="{s}_thigh1" type="capsule" fromto="0 0 0 0 {t} -0.34" size="0.06"/>
            <body name="{s}_shin" pos="0 {t} -0.403">
              <joint name="{s}_knee" pos="0 0 0.02" axis="0 -1 0" range="-160 -2" armature="0.006"/>
              <geom name="{s}_shin1" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.049"/>
              <body pos="0 0 -0.45">
                <geom name="{s}_foot" type="sphere" pos="0 0 0.1" size="0.075"/>
              </body>
            </body>
          </body>"""
_HUMANOID_ARM = """
      <body name="{s}_upper_arm" pos="0 {y} 0.06">
        <joint name="{s}_shoulder1" axis="2 {a} 1" range="-85 60" armature="0.0068"/>
        <joint name="{s}_shoulder2" axis="0 {b} 1" range="-85 60" armature="0.0051"/>
        <geom name="{s}_uarm1" type="capsule" fromto="0 0 0 0.16 {c} -0.16" size="0.04"/>
        <body name="{s}_lower_arm" pos="0.18 {d} -0.18">
          <joint name="{s}_elbow" axis="0 {b} 1" range="-90 50" armature="0.0028"/>
          <geom name="{s}_larm" type="capsule" fromto="0.01 {e} 0.01 0.17 {f} 0.17" size="0.031"/>
        </body>
      </body>"""
HUMANOID_XML = f"""
<mujoco model="humanoid">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option timestep="0.003" integrator="RK4"/>
  <default><geom density="1000"/></default>
  <worldbody>
    <geom name="floor" type="plane" size="20 20 0.125"/>
    <body name="torso" pos="0 0 1.4">
      <freejoint name="root"/>
      <geom name="torso1" type="capsule" fromto="0 -0.07 0 0 0.07 0" size="0.07"/>
      <geom name="head" type="sphere" pos="0 0 0.19" size="0.09"/>
      <geom name="uwaist" type="capsule" fromto="-0.01 -0.06 -0.12 -0.01 0.06 -0.12" size="0.06"/>
      <body name="lwaist" pos="-0.01 0 -0.26">
        <geom name="lwaist" type="capsule" fromto="0 -0.06 0 0 0.06 0" size="0.06"/>
        <joint name="abdomen_z" pos="0 0 0.065" axis="0 0 1" range="-45 45" damping="5" stiffness="20" armature="0.02"/>
        <joint name="abdomen_y" pos="0 0 0.065" axis="0 1 0" range="-75 30" damping="5" stiffness="10" armature="0.02"/>
        <body name="pelvis" pos="0 0 -0.165">
          <joint name="abdomen_x" pos="0 0 0.1" axis="1 0 0" range="-35 35" damping="5" stiffness="10" armature="0.02"/>
          <geom name="butt" type="capsule" fromto="-0.02 -0.07 0 -0.02 0.07 0" size="0.09"/>
          {_HUMANOID_LEG.format(s="right", y=-0.1, t=0.01, hx="-25 5", hz="-60 35")}
          {_HUMANOID_LEG.format(s="left", y=0.1, t=-0.01, hx="-5 25", hz="-35 60")}
        </body>
      </body>
      {_HUMANOID_ARM.format(s="right", y=-0.17, a=1, b=-1, c=-0.16, d=-0.18, e=0.01, f=0.17)}
      {_HUMANOID_ARM.format(s="left", y=0.17, a=-1, b=1, c=0.16, d=0.18, e=-0.01, f=-0.17)}
    </body>
  </worldbody>
  <tendon>
    <fixed name="left_hipknee"><joint joint="left_hip_y" coef="-1"/><joint joint="left_knee" coef="1"/></fixed>
    <fixed name="right_hipknee"><joint joint="right_hip_y" coef="-1"/><joint joint="right_knee" coef="1"/></fixed>
  </tendon>
  <actuator>
    {"".join(f'<motor joint="{j}" gear="100"/>' for j in ("abdomen_y", "abdomen_z", "abdomen_x"))}
    {"".join(f'<motor joint="{s}_{j}" gear="100"/>' for s in ("right", "left") for j in ("hip_x", "hip_z", "hip_y", "knee"))}
    {"".join(f'<motor joint="{s}_{j}" gear="25"/>' for s in ("right", "left") for j in ("shoulder1", "shoulder2", "elbow"))}
  </actuator>
</mujoco>
"""
HUMANOID_YAML = """
xml: humanoid.xml
root_joints: [root]
kind: walker
start_pose: stand
contact_points:
  - {name: right_foot, geom: right_foot, pos: [0, 0, -0.075]}
  - {name: left_foot, geom: left_foot, pos: [0, 0, -0.075]}
"""


@pytest.mark.slow  # 33 s cold; the quadruped and the biped keep the stand in make test
def test_a_published_style_humanoid_stands_on_its_sphere_feet(tmp_path):
    ch = _load(tmp_path, "humanoid.xml", HUMANOID_XML, HUMANOID_YAML)
    np.testing.assert_allclose(_contact_heights(ch, _pose(ch, ch.mj_model.qpos0)), 0.107, atol=1e-9)
    after = _pose(ch, ch.reference_qpos)
    assert np.all(np.abs(_contact_heights(ch, after)) <= TOL)
    assert min(_lowest_points(ch, after).values()) >= -TOL
    low, high = ch.limited_range.T
    limited = ch.reference_qpos[ch.limited_qpos]
    assert np.all(limited >= low) and np.all(limited <= high)  # the knees bent into their range
    assert any("fixed tendons ['left_hipknee', 'right_hipknee'] have no stiffness" in n for n in ch.notes), ch.notes
    assert ch.notes[-1].startswith("start pose: root lowered "), ch.notes


@pytest.mark.slow  # two cio-optimize runs: ~1 min of compile each on 2 cores
@pytest.mark.parametrize("name, xml, yaml, moved", [
    ("humanoid.xml", HUMANOID_XML, HUMANOID_YAML, "lowered"),
    ("sprawl.xml", QUADRUPED_XML, QUADRUPED_YAML, "lowered"),
])
def test_cio_optimize_starts_a_published_style_model_standing(tmp_path, name, xml, yaml, moved):
    import os
    import pathlib
    import subprocess
    import sys

    (tmp_path / name).write_text(xml)
    spec = tmp_path / "spec.yaml"
    spec.write_text(textwrap.dedent(yaml).replace("start_pose: stand\n", ""))  # the override sets it
    out = tmp_path / "run"
    cmd = [str(pathlib.Path(sys.executable).parent / "cio-optimize"), f"character={spec}", "start_pose=stand",
           "n_tasks=2", "iterations=3", "horizon=8", "render.n_tasks=0", "restarts=0",
           f"hydra.run.dir={out}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=dict(os.environ))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"note: start pose: root {moved} " in proc.stdout, proc.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert all(np.isfinite(t["cost"]) for t in metrics["tasks"]), metrics["tasks"]
