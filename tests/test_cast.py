"""The cast: every character of ours loads, stands on its contact points (MuJoCo's own
kinematics), has an experiment that composes; the flyers' metrics (lift, height loss)
against hand formulas; the quadrupeds' swing rule; goals within an elevation band."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hydra import compose, initialize_config_module

from cio_jax.cio import metrics, tasks
from cio_jax.cio.costs import TaskData
from cio_jax.config import schema
from cio_jax.model import fluid, trajectory
from cio_jax.model.character import load_character
from cio_jax.model.characters import BIRD, SPECS

schema.register()
WALKERS = {"biped": 2, "biped_large": 2, "biped_small": 2, "biped_wide": 2, "dog": 4, "spider": 4}


@pytest.mark.parametrize("name", sorted(SPECS))
def test_character_loads_and_its_experiment_composes(name):
    ch = load_character(SPECS[name])
    d = mujoco.MjData(ch.mj_model)
    d.qpos[:] = ch.reference_qpos
    mujoco.mj_kinematics(ch.mj_model, d)
    if name in WALKERS:
        # standing: every contact point on the ground (rounding of the MJCF's decimals only)
        heights = [d.site_xpos[ch.mj_model.site(cp.site).id][2] for cp in ch.spec.contact_points]
        assert np.max(np.abs(heights)) < 1e-9
        feet = {ch.mj_model.body(int(b)).name for b in ch.contact_body}
        assert len(feet) == WALKERS[name]  # the swing metrics group contact points by body
        assert ch.spec.goal_space == "horizontal"
    with initialize_config_module("cio_jax.experiments", version_base="1.3"):
        for config in ("optimize", "train"):
            cfg = compose(config_name=config, overrides=[f"experiment={name}"])
            assert cfg.character == name and cfg.criteria.goal_distance[1] == 0.10


def test_quadrupeds_allow_diagonal_swings_together():
    # two feet swinging at the same steps fail the bipeds' rule (swings disjoint), pass the
    # quadrupeds' (swings_disjoint: false); a foot that swings too briefly fails both
    m = {"swing_steps": {"fl": 5, "fr": 6, "hl": 6, "hr": 5}, "swings_disjoint": False}
    assert not metrics.passes(m, {"min_swing_steps": 4})
    assert metrics.passes(m, {"min_swing_steps": 4, "swings_disjoint": False})
    short = {**m, "swing_steps": {**m["swing_steps"], "hr": 3}}
    assert not metrics.passes(short, {"min_swing_steps": 4, "swings_disjoint": False})
    with initialize_config_module("cio_jax.experiments", version_base="1.3"):
        dog = compose(config_name="optimize", overrides=["experiment=dog"])
    assert dog.criteria.swings_disjoint is False and list(dog.criteria.flight_steps) == ["<=", 0]
    assert dog.weights.flight == 1.0e4  # the walkers' weights (biped.yaml)


@pytest.fixture(scope="module")
def bird():
    return load_character(BIRD)


def test_bird_falling_flat_lift_and_height_loss_by_hand(bird):
    # The bird in its reference pose (wings level) falls straight down, z_t = z_0 − ½ g (t Δt)².
    # Every plate moves with the root's velocity v_t = (z_t − z_{t−1}) / Δt (the backward
    # difference physics acts with, at poses 1 … T−1), face-on: each pushes up with
    # ρ A v² (1 + C_D0 / 2) (fluid.py). Rounding only: 1e-9.
    ch, T, g = bird, 6, 9.81
    x = trajectory.standing(ch, jnp.asarray(ch.reference_qpos), T)
    z = ch.reference_qpos[2] - 0.5 * g * (np.arange(T + 1) * ch.dt) ** 2
    x = x._replace(q=x.q.at[:, 2].set(jnp.asarray(z)))
    task = TaskData(q_init=jnp.asarray(ch.reference_qpos), v_init=jnp.zeros(ch.nv),
                    goal=jnp.asarray(ch.reference_qpos[:3]), heading=jnp.asarray(0.0))
    m = metrics.task_metrics(ch, x, task)
    v = np.diff(z)[:-1] / ch.dt  # velocities arriving at poses 1 … T−1
    area = fluid.plate_geometry(ch)[1].sum()
    lift = 1.2 * area * v**2 * (1 + fluid.PARASITIC_DRAG / 2)
    mg = ch.total_mass * g
    assert area == pytest.approx(0.352, abs=1e-12)  # 2 × (0.24 × 0.4 + 0.2 × 0.4) m²
    assert m["lift_ratio"] == pytest.approx(lift.mean() / mg, rel=1e-9)
    assert m["max_height_loss"] == pytest.approx(z[0] - z[-1], abs=1e-12)
    # held still instead: no lift, no loss, the whole weight on the root
    still = metrics.task_metrics(ch, trajectory.standing(ch, jnp.asarray(ch.reference_qpos), T), task)
    assert still["lift_ratio"] == 0.0 and still["max_height_loss"] == 0.0
    assert still["root_force_ratio"] == pytest.approx(1.0, rel=1e-9)
    assert still["min_height_ratio"] is None and still["swing_steps"] is None


def test_flyer_metrics_are_none_for_swimmers_and_walkers(swimmer, biped):
    for ch in (swimmer, biped):
        x = trajectory.standing(ch, jnp.asarray(ch.reference_qpos), 3)
        task = TaskData(q_init=jnp.asarray(ch.reference_qpos), v_init=jnp.zeros(ch.nv),
                        goal=jnp.zeros(3), heading=jnp.asarray(0.0))
        m = metrics.task_metrics(ch, x, task)
        assert m["lift_ratio"] is None and m["max_height_loss"] is None


def test_goals_within_the_elevation_band(bird, swimmer):
    # the bird's goals lie within 30° of level (|Δz| ≤ sin 30° of the distance) and fill
    # the band; the swimmer's (90°) are still drawn as before: normalised Gaussians
    key = jax.random.PRNGKey(3)
    t = tasks.sample_tasks(bird, key, 400, distance=1.0)
    offset = np.asarray(t.goal) - bird.reference_qpos[:3]
    assert np.allclose(np.linalg.norm(offset, axis=1), 1.0, atol=1e-12)
    assert np.abs(offset[:, 2]).max() <= 0.5 + 1e-12 and np.abs(offset[:, 2]).max() > 0.45
    s = tasks.sample_tasks(swimmer, key, 8, distance=1.0)
    v = np.asarray(jax.random.normal(jax.random.split(key)[0], (8, 3)))
    expected = swimmer.reference_qpos[:3] + v / np.linalg.norm(v, axis=1, keepdims=True)
    assert np.allclose(np.asarray(s.goal), expected, atol=1e-12)
