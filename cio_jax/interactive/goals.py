"""Scripted goal paths for `cio-play goals=<file.yaml>` (the headless stand-in for a user
dragging the goal marker).

The file holds `duration: <s>` and one of

    waypoints:                       # the goal jumps at each t (s from the start); before the
      - {t: 0.0, goal: [1, 0, 0]}    # first t it sits at the first waypoint
      - {t: 4.0, goal: [1, 1, 0]}
    random_walk: {seed: 0, every: 4.0, distance: 1.0}
                                     # the goal starts `distance` m from the character in a
                                     # random direction and jumps `distance` m further, in a
                                     # new random direction, every `every` s

Random directions lie in the horizontal plane for walkers ("horizontal" goals) and anywhere
in 3D for swimmers. Goals are world coordinates (m); a walker's goal height is not used
(the player puts it at the standing root height, as in training). `GoalScript.goal_at(t)` [3].
"""

from __future__ import annotations

import dataclasses
import math
import pathlib

import numpy as np

from cio_jax.checks import ConfigError


@dataclasses.dataclass(frozen=True)
class GoalScript:
    duration: float  # s
    times: np.ndarray  # [W] s, increasing: the goal becomes goals[i] at times[i]
    goals: np.ndarray  # [W, 3]

    def goal_at(self, t: float) -> np.ndarray:
        i = max(int(np.searchsorted(self.times, t, side="right")) - 1, 0)
        return self.goals[i].copy()


def _number(value, field: str, positive: bool = False, minimum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{field}: must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f"{field}: must be finite, got {value!r}")
    if positive and not x > 0:
        raise ConfigError(f"{field}: must be > 0, got {value!r}")
    if minimum is not None and x < minimum:
        raise ConfigError(f"{field}: must be >= {minimum}, got {value!r}")
    return x


def _waypoints(items, where: str) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{where}.waypoints: must be a non-empty list of {{t: <s>, goal: [x, y, z]}}")
    times, goals = [], []
    for i, item in enumerate(items):
        field = f"{where}.waypoints[{i}]"
        if not isinstance(item, dict) or set(item) != {"t", "goal"}:
            raise ConfigError(f"{field}: must be a mapping with exactly the keys t and goal, got {item!r}")
        times.append(_number(item["t"], f"{field}.t", minimum=0.0))
        goal = item["goal"]
        if not isinstance(goal, (list, tuple)) or len(goal) != 3:
            raise ConfigError(f"{field}.goal: must be a list of 3 numbers [x, y, z] (m), got {goal!r}")
        goals.append([_number(g, f"{field}.goal[{k}]") for k, g in enumerate(goal)])
    if any(b <= a for a, b in zip(times, times[1:])):
        raise ConfigError(f"{where}.waypoints: the times t must increase, got {times}")
    return np.asarray(times), np.asarray(goals)


def _random_walk(spec, start, horizontal: bool, duration: float, where: str) -> tuple[np.ndarray, np.ndarray]:
    field = f"{where}.random_walk"
    if not isinstance(spec, dict) or set(spec) != {"seed", "every", "distance"}:
        raise ConfigError(f"{field}: must be a mapping with exactly the keys seed, every and distance, got {spec!r}")
    seed = spec["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"{field}.seed: must be an integer, got {seed!r}")
    every = _number(spec["every"], f"{field}.every", positive=True)
    distance = _number(spec["distance"], f"{field}.distance", positive=True)
    rng = np.random.default_rng(seed)
    n = int(math.ceil(duration / every)) + 1
    goals, here = [], np.asarray(start, np.float64)
    for _ in range(n):
        if horizontal:
            theta = rng.uniform(-np.pi, np.pi)
            step = np.array([np.cos(theta), np.sin(theta), 0.0])
        else:
            step = rng.normal(size=3)
            step /= np.linalg.norm(step)
        here = here + distance * step
        goals.append(here)
    return every * np.arange(n, dtype=np.float64), np.asarray(goals)


def parse_goal_script(data, start, horizontal: bool, where: str = "goals") -> GoalScript:
    """A `GoalScript` from the parsed YAML mapping `data`; `start` [3]: the character's root
    position (where a random walk begins); `horizontal`: walkers' goals lie on the ground."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: must be a mapping with duration and waypoints or random_walk, got {data!r}")
    unknown = sorted(set(data) - {"duration", "waypoints", "random_walk"})
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; allowed: duration, waypoints, random_walk")
    if "duration" not in data:
        raise ConfigError(f"{where}.duration: required (seconds of simulated time)")
    duration = _number(data["duration"], f"{where}.duration", positive=True)
    kinds = [k for k in ("waypoints", "random_walk") if k in data]
    if len(kinds) != 1:
        raise ConfigError(f"{where}: give exactly one of waypoints or random_walk, got {kinds or 'neither'}")
    if kinds[0] == "waypoints":
        times, goals = _waypoints(data["waypoints"], where)
    else:
        times, goals = _random_walk(data["random_walk"], start, horizontal, duration, where)
    return GoalScript(duration, times, goals)


def load_goal_script(path, start, horizontal: bool) -> GoalScript:
    """`parse_goal_script` of the YAML file at `path`."""
    import yaml

    path = pathlib.Path(path).expanduser()
    if not path.is_file():
        raise ConfigError(f"goals: no file {str(path)!r}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ConfigError(f"goals: {str(path)!r} is not valid YAML ({e})") from None
    return parse_goal_script(data, start, horizontal, where=f"goals ({path.name})")
