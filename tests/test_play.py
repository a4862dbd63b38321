"""cio-play (interactive/): the goals file, the player's step function driven by a script,
and the scripted CLI end to end (play.json and the video) on a small untrained policy —
the same step function the viewer's loop calls, so this is how that loop is tested."""

import json
import os
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from cio_jax.config import schema
from cio_jax.config.build import ConfigError, build_setup
from cio_jax.interactive import goals as goals_lib

schema.register()
BIN = pathlib.Path(sys.executable).parent


@pytest.fixture(scope="module")
def swimmer_checkpoint(tmp_path_factory):
    """A cio-train checkpoint of a freshly initialised small swimmer policy (1 × 16)."""
    from cio_jax.joint import checkpoint, outer

    with initialize_config_module("cio_jax.experiments", version_base="1.3"):
        cfg = compose(config_name="train", overrides=["experiment=swimmer", "n_trials=1", "n_branches=0",
                                                      "policy.hidden=16", "policy.layers=1"])
    setup, _ = build_setup(cfg)
    state = outer.init_state(setup, jax.random.PRNGKey(0))
    path = tmp_path_factory.mktemp("run") / "checkpoint.msgpack"
    checkpoint.save(path, state, {"config": OmegaConf.to_container(cfg, resolve=True), "iteration": 0})
    return path


START = np.array([0.0, 0.0, 0.9])


def test_waypoints_jump_at_their_times():
    script = goals_lib.parse_goal_script({"duration": 3, "waypoints": [{"t": 0.5, "goal": [1, 0, 0]},
                                                                         {"t": 2.0, "goal": [1, 1, 0]}]},
                                         START, horizontal=True)
    np.testing.assert_array_equal(script.goal_at(0.0), [1, 0, 0])  # before the first t: the first goal
    np.testing.assert_array_equal(script.goal_at(1.99), [1, 0, 0])
    np.testing.assert_array_equal(script.goal_at(2.0), [1, 1, 0])


@pytest.mark.parametrize("horizontal", [True, False])
def test_random_walk_steps_the_given_distance(horizontal):
    script = goals_lib.parse_goal_script({"duration": 10, "random_walk": {"seed": 3, "every": 2.5, "distance": 0.8}},
                                         START, horizontal)
    path = np.concatenate([START[None], script.goals])
    np.testing.assert_allclose(np.linalg.norm(np.diff(path, axis=0), axis=1), 0.8)
    np.testing.assert_allclose(script.times, 2.5 * np.arange(len(script.times)))
    assert len(script.times) >= 5  # covers the duration
    if horizontal:
        np.testing.assert_allclose(script.goals[:, 2], START[2])


@pytest.mark.parametrize("data, field", [
    ({"waypoints": [{"t": 0, "goal": [1, 0, 0]}]}, r"goals\.duration: required"),
    ({"duration": -1, "waypoints": [{"t": 0, "goal": [1, 0, 0]}]}, r"goals\.duration: must be > 0"),
    ({"duration": 1}, "exactly one of waypoints or random_walk"),
    ({"duration": 1, "waypoints": [], "random_walk": {}}, "exactly one of waypoints or random_walk"),
    ({"duration": 1, "waypoints": [{"t": 1, "goal": [0, 0, 0]}, {"t": 0.5, "goal": [0, 0, 0]}]}, "must increase"),
    ({"duration": 1, "waypoints": [{"t": 0, "goal": [0, float("nan"), 0]}]}, r"waypoints\[0\]\.goal\[1\]: must be finite"),
    ({"duration": 1, "waypoints": [{"t": 0, "goal": [0, 0]}]}, r"waypoints\[0\]\.goal: must be a list of 3"),
    ({"duration": 1, "waypoints": [{"time": 0, "goal": [0, 0, 0]}]}, r"exactly the keys t and goal"),
    ({"duration": 1, "random_walk": {"seed": 0, "every": 0, "distance": 1}}, r"random_walk\.every: must be > 0"),
    ({"duration": 1, "random_walk": {"seed": 0.5, "every": 1, "distance": 1}}, r"random_walk\.seed: must be an integer"),
    ({"duration": 1, "speed": 2, "waypoints": [{"t": 0, "goal": [0, 0, 0]}]}, r"unknown keys \['speed'\]"),
])
def test_bad_goal_files_name_the_field(data, field):
    with pytest.raises(ConfigError, match=field):
        goals_lib.parse_goal_script(data, START, horizontal=True)


def test_goal_file_that_is_not_yaml(tmp_path):
    bad = tmp_path / "goals.yaml"
    bad.write_text("duration: [1\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        goals_lib.load_goal_script(bad, START, True)
    with pytest.raises(ConfigError, match="no file"):
        goals_lib.load_goal_script(tmp_path / "missing.yaml", START, True)


@pytest.mark.slow  # compiles the soft control step (~30 s cold); the CLI test below covers cio-play
def test_the_step_function_follows_a_moving_goal_in_soft_mode(swimmer_checkpoint):
    from cio_jax.config.build import load_run
    from cio_jax.interactive import scripted
    from cio_jax.interactive.player import Player

    _, setup, ecfg, state, _ = load_run(swimmer_checkpoint)
    player = Player.from_run(setup, ecfg, state)
    script = goals_lib.GoalScript(0.25, np.array([0.0, 0.1]), np.array([[1.0, 0, 0], [0, 1.0, 0]]))
    records, frames = scripted.play_script(player, script, scripted.Recorder(player, 48, 32))
    assert len(records) == 5 and frames.shape == (5, 32, 48, 3)
    np.testing.assert_array_equal(records[0].goal, [1, 0, 0])  # t = 0
    np.testing.assert_array_equal(records[2].goal, [0, 1, 0])  # t = 0.1: the policy sees the new goal
    np.testing.assert_allclose(player.data.mocap_pos[player.goal_mocap], [0, 1, 0])
    # the distance is measured from the state the step produced
    root = np.asarray(player.state.q[:3])
    assert records[-1].distance_to_goal == pytest.approx(np.linalg.norm(root - [0, 1, 0]))
    summary = scripted.summary(player, records)
    assert summary["dt"] == 0.05 and summary["n_steps"] == 5 and summary["fell"] is False


def test_scripted_cli_writes_play_json_and_the_video(swimmer_checkpoint, tmp_path):
    goals = tmp_path / "goals.yaml"
    goals.write_text("duration: 0.5\nwaypoints:\n  - {t: 0.0, goal: [0.5, 0.0, 0.0]}\n"
                     "  - {t: 0.25, goal: [0.0, 0.5, 0.0]}\n")
    out = tmp_path / "play"
    env = {**os.environ, "DISPLAY": ""}
    cmd = [str(BIN / "cio-play"), f"checkpoint={swimmer_checkpoint}", f"goals={goals}", "execution.mode=mujoco",
           "render.format=gif", "render.width=64", "render.height=48", f"hydra.run.dir={out}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    play = json.loads((out / "play.json").read_text())
    assert play["dt"] == 0.05 and play["mode"] == "mujoco" and isinstance(play["fell"], bool)
    assert play["step_ms"] > 0 and len(play["steps"]) == 10
    step = play["steps"][5]
    assert set(step) >= {"t", "goal", "distance_to_goal", "root_force_ratio"}
    assert step["t"] == pytest.approx(0.3) and step["goal"] == [0.0, 0.5, 0.0]
    assert (out / "play.gif").stat().st_size > 1000
    import imageio.v3 as iio

    assert iio.imread(out / "play.gif").shape[:3] == (10, 48, 64)
    assert "Using default device" not in proc.stdout + proc.stderr

    # the viewer without a display is a clear error that points to the scripted mode
    proc = subprocess.run(cmd[:2] + [f"hydra.run.dir={tmp_path / 'live'}"], capture_output=True, text=True, env=env,
                          timeout=300)
    assert proc.returncode != 0 and "goals=<file.yaml>" in proc.stderr


def test_hard_rollouts_of_cio_eval_match_the_players_steps(swimmer_checkpoint):
    """cio-eval's batched hard-physics rollouts (`hard_physics.rollouts`) and cio-play's
    one-at-a-time steps in mujoco mode are the same execution (tolerance: the float32
    network evaluated batched vs. alone, ~1e-6, over 3 steps)."""
    from cio_jax.config.build import load_run
    from cio_jax.execution import hard_physics
    from cio_jax.interactive.player import Player

    _, setup, ecfg, state, _ = load_run(swimmer_checkpoint, {"mode": "mujoco", "substeps": 4})
    ch = setup.ch
    q0 = np.stack([ch.reference_qpos, ch.reference_qpos])
    goals = np.tile(np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.5]])[:, None], (1, 3, 1))
    ro = hard_physics.rollouts(ch, setup.config.policy, state.policy, q0, goals, np.zeros((2, 3)), 4,
                               setup.config.n_memory)
    assert ro.q.shape == (2, 4, ch.nq) and not ro.info.diverged.any()
    player = Player.from_run(setup, ecfg, state)
    for k in range(3):
        player.step(goals[1, k])
    np.testing.assert_allclose(player.data.qpos, ro.q[1, -1], atol=1e-5)
    assert np.abs(ro.q[1, -1] - ro.q[1, 0]).max() > 1e-4  # it moved
