"""`metrics.task_metrics` on hand-built biped trajectories (T = 4) whose metrics are
known by construction: standing still on forces that carry the weight, on no forces,
lifted, sunk, one foot raised, one force outside the friction cone."""

import math

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import point_jacobian

from cio_jax.cio import metrics
from cio_jax.cio.costs import TaskData
from cio_jax.model import trajectory

T = 4
S = T + 1


@pytest.fixture(scope="module")
def stand(biped):
    """Reference pose held still; vertical contact forces f_z [C] (min-norm least
    squares on MuJoCo's Jacobians) cancelling the root's gravity load; a task 0.5 m away
    at heading 0.5 rad."""
    ch = biped
    m = ch.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = ch.reference_qpos
    mujoco.mj_inverse(m, d)  # zero qvel, qacc: gravity load
    bias = np.array(d.qfrc_inverse)
    jz = np.stack([point_jacobian(m, d, d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, cp.site)],
                                  int(b))[2]
                   for cp, b in zip(ch.spec.contact_points, ch.contact_body)], axis=1)  # [nv, C]
    rows = jz[ch.root_dofs]
    fz, *_ = np.linalg.lstsq(rows, bias[ch.root_dofs], rcond=None)
    assert np.allclose(rows @ fz, bias[ch.root_dofs], atol=1e-10 * np.abs(bias).max())
    assert np.all(fz > 0)  # a physical support: the COM is over the feet
    f = np.zeros((S, ch.n_contacts, 3))
    f[:, :, 2] = fz
    x = trajectory.standing(ch, jnp.asarray(ch.reference_qpos), T)._replace(f=jnp.asarray(f))
    root = np.array(d.xpos[ch.root_body])
    task = TaskData(q_init=jnp.asarray(ch.reference_qpos), v_init=jnp.zeros(ch.nv),
                    goal=jnp.asarray(root + np.array([0.3, 0.4, 0.0])), heading=jnp.asarray(0.5))
    return ch, x, task


def _with_q(x, fn):
    q = np.array(x.q)
    for t in range(S):
        q[t] = fn(t, q[t])
    return x._replace(q=jnp.asarray(q))


def test_standing_on_supporting_forces(stand):
    ch, x, task = stand
    m = metrics.task_metrics(ch, x, task)
    # goal (0.3, 0.4) m away horizontally: 0.5 m; heading 0 vs 0.5 rad = 28.648°.
    # Exact geometry: 1e-12 m, 1e-9 deg.
    assert m["goal_distance"] == pytest.approx(0.5, abs=1e-12)
    assert m["heading_error_deg"] == pytest.approx(math.degrees(0.5), abs=1e-9)
    # Root force and torque cancelled to least-squares precision: 1e-9 of m g (m g h).
    assert m["root_force_ratio"] < 1e-9
    assert m["root_torque_ratio"] < 1e-9
    # Feet on the ground (sole sites at z = 0 up to rounding, 1e-12 m): no swing, no
    # penetration, every force in contact and inside the cone (they are vertical).
    assert m["swing_steps"] == {"foot_l": 0, "foot_r": 0}
    assert m["max_penetration"] <= 1e-12
    assert m["distant_force_fraction"] == 0.0
    assert m["friction_violation_fraction"] == 0.0
    # Upright at the standing height; arccos near 1 amplifies rounding to ~1e-6 deg.
    assert m["min_height_ratio"] == pytest.approx(1.0, abs=1e-12)
    assert m["max_tilt_deg"] < 1e-5


def test_standing_without_forces_is_all_root_force(stand):
    # No contact force: the root must hold the whole weight, τ_root,lin = m g ẑ at
    # every step, so RMS ‖τ_root,lin‖ / m g = 1 (1e-9 relative: exact arithmetic).
    ch, x, task = stand
    m = metrics.task_metrics(ch, x._replace(f=jnp.zeros_like(x.f)), task)
    assert m["root_force_ratio"] == pytest.approx(1.0, rel=1e-9)
    assert m["distant_force_fraction"] == 0.0


def test_lifted_and_sunk(stand):
    # Whole body 10 cm up: every foot point is above 2 cm at every step (swing = S), all
    # force is "distant" (fraction 1), no penetration, height ratio (h + 0.1)/h.
    # 1 cm down: the soles are 1 cm deep. Exact geometry: 1e-12.
    ch, x, task = stand
    up = _with_q(x, lambda t, q: q + np.eye(ch.nq)[2] * 0.1)
    m = metrics.task_metrics(ch, up, task)
    assert m["swing_steps"] == {"foot_l": S, "foot_r": S}
    assert m["distant_force_fraction"] == pytest.approx(1.0, abs=1e-12)
    assert m["max_penetration"] == 0.0
    assert m["min_height_ratio"] == pytest.approx((ch.standing_height + 0.1) / ch.standing_height, abs=1e-12)
    down = _with_q(x, lambda t, q: q - np.eye(ch.nq)[2] * 0.01)
    assert metrics.task_metrics(ch, down, task)["max_penetration"] == pytest.approx(0.01, abs=1e-12)


def test_one_foot_raised_for_three_steps(stand):
    # Left hip abducted by 0.3 rad at steps 1–3 lifts all four left sole points by
    # 2.9–5.3 cm (checked with MuJoCo below), the right foot stays down: swing 3 and 0.
    ch, x, task = stand
    hip = ch.mj_model.jnt_qposadr[mujoco.mj_name2id(ch.mj_model, mujoco.mjtObj.mjOBJ_JOINT, "hip_x_l")]
    raised = _with_q(x, lambda t, q: q + np.eye(ch.nq)[hip] * (0.3 if 1 <= t <= 3 else 0.0))
    d = mujoco.MjData(ch.mj_model)
    d.qpos[:] = np.asarray(raised.q[2])
    mujoco.mj_kinematics(ch.mj_model, d)
    assert np.all(d.site_xpos[:4, 2] > metrics.CONTACT_DISTANCE + 0.005)
    assert np.all(np.abs(d.site_xpos[4:, 2]) < 1e-12)
    m = metrics.task_metrics(ch, raised, task)
    assert m["swing_steps"] == {"foot_l": 3, "foot_r": 0}
    # the summary names the task that walks on one foot, and one that sank below 0.7 of its height
    sunk = metrics.task_metrics(ch, _with_q(x, lambda t, q: q - np.eye(ch.nq)[2] * 0.4 * (t >= 2)), task)
    still = metrics.task_metrics(ch, x, task)
    summary = metrics.summarize([still, m, sunk], {"min_swing_steps": 2, "min_height_ratio": (">=", 0.7)})
    assert summary["one_footed_tasks"] == [1]  # the left foot swings 3 steps, the right never
    assert summary["not_stepping_tasks"] == [0, 2] and summary["fallen_tasks"] == [2]


def test_friction_violation_fraction_by_hand(stand):
    # One contact at one physics step gets f = (2 f_z, 0, f_z): ‖f_t‖ = 2 f_z > μ f_z
    # (μ = 1), so its share of Σ‖f‖ over steps 1..T−1, ‖f‖ = √5 f_z, is the fraction.
    # Everything else stays vertical. Rounding only: 1e-12.
    ch, x, task = stand
    f = np.array(x.f)
    fz = f[2, 0, 2]
    f[2, 0, 0] = 2 * fz
    m = metrics.task_metrics(ch, x._replace(f=jnp.asarray(f)), task)
    mags = np.linalg.norm(f[1:-1], axis=-1)
    assert m["friction_violation_fraction"] == pytest.approx(math.sqrt(5) * fz / mags.sum(), abs=1e-12)
    assert m["root_force_ratio"] > 0.01  # the extra tangential force is unbalanced


def test_swimmer_metrics_are_finite(swimmer):
    # Regression: the swimmer's root sits at z = 0 (standing_height = 0); the m g h torque
    # unit must not divide by it (Character.length_scale). At rest in the reference pose nothing acts on the
    # swimmer (zero gravity), so every
    # scalar metric is a finite number (root ratios exactly 0).
    ch = swimmer
    x = trajectory.standing(ch, jnp.asarray(ch.reference_qpos), T)
    task = TaskData(q_init=jnp.asarray(ch.reference_qpos), v_init=jnp.zeros(ch.nv),
                    goal=jnp.array([0.3, 0.0, 0.4]), heading=jnp.asarray(0.0))
    m = metrics.task_metrics(ch, x, task)
    assert m["goal_distance"] == pytest.approx(0.5, abs=1e-12)
    assert m["root_force_ratio"] == 0.0
    assert m["root_torque_ratio"] == 0.0
