"""Models nobody here wrote: a spec file (`character=path/to/spec.yaml`), contact points on
named geoms of unnamed bodies, unnamed actuators, a 10 ms model time step and an RK4
integrator (both replaced, with a note), and a clear error for each kind of bad input."""

import os
import pathlib
import subprocess
import sys
import textwrap
import warnings

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cio_jax.config import schema
from cio_jax.config.build import ConfigError, build_weights
from cio_jax.model import physics
from cio_jax.model.character import ModelOptionWarning, SpecError, load_character
from cio_jax.model.characters import load_spec_file, spec_by_name

# In the style of a published walker: unnamed bodies below the torso, named geoms only,
# unnamed actuators, its own time step and integrator.
WALKER_XML = """
<mujoco model="published_walker">
  <option timestep="0.01" integrator="RK4"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="torso" pos="0 0 0.785">
      <freejoint name="root"/>
      <geom name="torso_geom" type="capsule" fromto="0 -0.08 0 0 0.08 0" size="0.07"/>
      <body pos="0 0.1 0">
        <joint name="hip_l" type="hinge" axis="0 1 0" range="-60 60"/>
        <geom name="thigh_l" type="capsule" fromto="0 0 0 0 0 -0.35" size="0.04"/>
        <body pos="0 0 -0.35">
          <joint name="knee_l" type="hinge" axis="0 1 0" range="0 120"/>
          <geom name="shin_l" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.035"/>
        </body>
      </body>
      <body pos="0 -0.1 0">
        <joint name="hip_r" type="hinge" axis="0 1 0" range="-60 60"/>
        <geom name="thigh_r" type="capsule" fromto="0 0 0 0 0 -0.35" size="0.04"/>
        <body pos="0 0 -0.35">
          <joint name="knee_r" type="hinge" axis="0 1 0" range="0 120"/>
          <geom name="shin_r" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.035"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="hip_l" gear="60"/> <motor joint="knee_l" gear="60"/>
    <motor joint="hip_r" gear="60"/> <motor joint="knee_r" gear="60"/>
  </actuator>
</mujoco>
"""

# the tip of each shin's cap: a segment along -z keeps the body's axes, so its `to` end is
# (0, 0, -h) in the geom frame, h = 0.2, and the cap's tip (0, 0, -(h + r))
SPEC_YAML = """
xml: walker.xml
root_joints: [root]
kind: walker
contact_points:
  - {name: foot_l, geom: shin_l, pos: [0, 0, -0.235]}
  - {name: foot_r, geom: shin_r, pos: [0, 0, -0.235]}
"""


def _write(tmp_path, spec=SPEC_YAML, xml=WALKER_XML) -> pathlib.Path:
    (tmp_path / "walker.xml").write_text(xml)
    path = tmp_path / "walker.yaml"
    path.write_text(textwrap.dedent(spec))
    return path


def test_spec_file_loads_a_published_style_model_with_notes(tmp_path):
    spec = spec_by_name(str(_write(tmp_path)))
    assert spec.goal_space == "horizontal" and spec.timestep == 0.05
    with pytest.warns(ModelOptionWarning) as caught:
        ch = load_character(spec)
    assert ch.dt == 0.05 and ch.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert any("timestep 0.01 s is replaced by the optimisation step 0.05 s" in n for n in ch.notes)
    assert any("integrator RK4" in n for n in ch.notes) and len(caught) == 2
    assert ch.actuated_dofs.size == 4 and ch.n_contacts == 2


def test_geom_contact_point_is_the_tip_of_the_fromto_capsule(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelOptionWarning)
        ch = load_character(load_spec_file(_write(tmp_path)))
    q = np.array(ch.reference_qpos)
    q[7:] = [0.3, 0.6, -0.2, 0.4]  # bent legs: the geom frame's rotation matters
    ours = np.asarray(physics.contact_points(ch, physics.forward_kinematics(ch, jnp.asarray(q))))
    m = mujoco.MjModel.from_xml_string(WALKER_XML)
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    for c, geom in enumerate(("shin_l", "shin_r")):
        g = m.geom(geom).id
        # MuJoCo's own geom frame, and the analytic tip: the `to` end plus the radius along the shin
        frame = d.geom_xpos[g] + d.geom_xmat[g].reshape(3, 3) @ [0, 0, -0.235]
        body = m.geom_bodyid[g]
        down = d.xmat[body].reshape(3, 3) @ [0, 0, -1.0]
        tip = d.xpos[body] + (0.4 + 0.035) * down
        np.testing.assert_allclose(ours[c], frame, atol=1e-12)
        np.testing.assert_allclose(ours[c], tip, atol=1e-12)


def _bad(tmp_path, **changes):
    spec = {"xml": "walker.xml", "root_joints": "[root]", "kind": "walker",
            "contact_points": "[{name: foot_l, geom: shin_l, pos: [0, 0, -0.235]}]", **changes}
    text = "\n".join(f"{k}: {v}" for k, v in spec.items() if v is not None)
    return _write(tmp_path, spec=text)


@pytest.mark.parametrize("changes, message", [
    ({"xml": "missing.xml"}, r"xml: no MJCF file at .*missing\.xml"),
    ({"contact_points": "[{name: foot_l, geom: sole_l}]"},
     r"contact_points\[0\] \('foot_l'\): unknown geom 'sole_l'; the model's geoms are \['floor', 'torso_geom'"),
    ({"contact_points": "[{name: foot_l, site: toe_l}]"}, r"unknown site 'toe_l'"),
    ({"contact_points": "[{name: foot_l, body: foot_l}]"}, r"unknown body 'foot_l'; the model's bodies are \['world', 'torso'\]"),
    ({"contact_points": "[{name: foot_l, geom: shin_l, site: x}]"}, r"give exactly one of site=, body= or geom="),
    ({"root_joints": "[hip]"}, r"root_joints: unknown joint 'hip'"),
    ({"timestep": "0"}, r"timestep: must be a finite number > 0 seconds, got 0"),
    ({"timestep": "-0.01"}, r"timestep: must be a finite number > 0 seconds"),
    ({"kind": "bird"}, r"kind: must be one of \['flyer', 'swimmer', 'walker'\]"),
    ({"legs": "4"}, r"unknown keys \['legs'\]; allowed: \["),
    ({"xml": None}, r"xml and root_joints are required"),
])
def test_bad_spec_files_name_the_field(tmp_path, changes, message):
    with pytest.raises(SpecError, match=message):
        load_character(spec_by_name(str(_bad(tmp_path, **changes))))


def test_broken_xml_and_two_free_joints(tmp_path):
    with pytest.raises(SpecError, match=r"xml: MuJoCo cannot load .*walker\.xml.*"):
        load_character(load_spec_file(_write(tmp_path, xml=WALKER_XML.replace("</worldbody>", ""))))
    two = WALKER_XML.replace("</worldbody>", '<body pos="1 0 0.1"><freejoint name="loose"/>'
                             '<geom type="sphere" size="0.1"/></body></worldbody>')  # a ball beside it
    with pytest.raises(SpecError, match=r"root_joints: the model has other free joints \['loose'\]"):
        load_character(load_spec_file(_write(tmp_path, xml=two)))
    with pytest.raises(SpecError, match="no spec file"):
        spec_by_name(str(tmp_path / "nothing.yaml"))


def test_nan_goals_and_negative_weights_are_refused(biped):
    from cio_jax.cio import problem, tasks

    t = tasks.sample_tasks(biped, __import__("jax").random.PRNGKey(0), 3)
    bad = t._replace(goal=t.goal.at[1, 0].set(jnp.nan))
    with pytest.raises(ValueError, match=r"tasks\.goal: must be finite; tasks \[1\]"):
        problem.optimize_tasks(problem.make_problem(biped, 4), biped, bad, iterations=1)
    with pytest.raises(ValueError, match="distance: must be a finite number"):
        tasks.sample_tasks(biped, __import__("jax").random.PRNGKey(0), 3, distance=float("inf"))
    with pytest.raises(ConfigError, match=r"weights\.torque: must be a finite number >= 0, got -1\.0"):
        build_weights({"torque": -1.0})


def test_the_kind_picks_the_experiment(tmp_path):
    path = str(_write(tmp_path))
    assert schema.with_kind_experiment([f"character={path}", "n_tasks=2"])[0] == "experiment=biped"
    swim = _write(tmp_path, spec=SPEC_YAML.replace("kind: walker", "kind: swimmer"))
    assert schema.with_kind_experiment([f"character={swim}"])[0] == "experiment=swimmer"
    fly = _write(tmp_path, spec=SPEC_YAML.replace("kind: walker", "kind: flyer"))
    assert schema.with_kind_experiment([f"character={fly}"])[0] == "experiment=bird"
    flyer = spec_by_name(str(fly))  # flyers: 3D goals within 30° of level unless the file says
    assert flyer.goal_space == "3d" and flyer.max_goal_elevation_deg == 30.0
    kept = [f"character={path}", "experiment=swimmer"]
    assert schema.with_kind_experiment(kept) == kept
    assert schema.with_kind_experiment(["character=biped"]) == ["character=biped"]


@pytest.mark.slow
def test_cio_optimize_runs_a_spec_file_from_the_command_line(tmp_path):
    path = _write(tmp_path)
    out = tmp_path / "run"
    cmd = [str(pathlib.Path(sys.executable).parent / "cio-optimize"), f"character={path}", "n_tasks=2",
           "iterations=3", "horizon=8", "render.n_tasks=1", f"hydra.run.dir={out}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=dict(os.environ))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "note: the model's timestep 0.01 s is replaced" in proc.stdout
    metrics = (out / "metrics.json").read_text()
    assert '"character": "walker"' in metrics


def test_gait_metrics_count_each_unnamed_foot_body_as_its_own_foot(tmp_path):
    # the walker's feet are unnamed bodies: each is a foot of its own, named by its index
    # (grouped by name, both were one foot '', which swings only when both are up)
    from cio_jax.cio import metrics
    from cio_jax.cio.costs import TaskData
    from cio_jax.model import trajectory

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelOptionWarning)
        ch = load_character(load_spec_file(_write(tmp_path)))
    shins = [mujoco.mj_name2id(ch.mj_model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in ("shin_l", "shin_r")]
    left, right = (int(ch.mj_model.geom_bodyid[g]) for g in shins)
    assert ch.mj_model.body(left).name == "" and ch.mj_model.body(right).name == ""
    assert metrics.feet(ch) == {f"body{left}": [0], f"body{right}": [1]}
    q0 = jnp.asarray(ch.reference_qpos)
    x = trajectory.standing(ch, q0, 4)
    x = x._replace(q=x.q.at[1:3, 7].set(1.0))  # the left hip swings the left leg forward at steps 1, 2
    task = TaskData(q_init=q0, v_init=jnp.zeros(ch.nv), goal=jnp.array([0.5, 0.0, 0.0]), heading=jnp.asarray(0.0))
    m = metrics.task_metrics(ch, x, task)
    assert m["swing_steps"] == {f"body{left}": 2, f"body{right}": 0}
    assert m["flight_steps"] == 0 and m["swings_disjoint"] is True
