"""Physical-plausibility and task metrics of optimised trajectories.

For one task with S = T + 1 steps (physics acts at t = 1 … T−1):
    goal_distance        m, root to goal at T (horizontal for walkers, 3D for swimmers)
    heading_error_deg    |heading(T) − goal heading| (walkers)
    root_force_ratio     RMS_t ‖τ_root,lin‖ / (m g)
    root_torque_ratio    RMS_t ‖τ_root,ang‖ / (m g h),  h = standing root height
                         (floating characters: half the model extent)
    max_penetration      m, deepest contact point below the ground
    distant_force_fraction   share of Σ‖f‖ applied at points more than 2 cm above ground
    friction_violation_fraction  share of Σ‖f‖ at points outside the friction cone
                         (‖f_t‖ > μ f_n + 1 % of ‖f‖)
    min_height_ratio     min_t root height / standing height (walkers)
    max_tilt_deg         max_t angle between the root's z axis and the vertical (walkers)
    swing_steps          per foot (body: `feet`), the longest run of steps with all its
                         points above 2 cm
    flight_steps         steps with every contact point above 2 cm (hops)
    swings_disjoint      the feet's longest swings happen at different times (walking)
    max_height_loss      m, root height at the start less its lowest (flyers)
    lift_ratio           mean_t Σ_g F_g,z / (m g): the fluid's upward force against the
                         weight (flyers: characters in a fluid under gravity)
Keys that do not apply to a character are None.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.cio import costs
from cio_jax.cio.costs import TaskData
from cio_jax.model import configuration, fluid, physics
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory

CONTACT_DISTANCE = 0.02  # m: a point higher than this is "not in contact"


@functools.partial(jax.jit, static_argnums=0)
def _evaluate(ch: Character, x: Trajectory):
    """Per-step physics of one trajectory: tau [T−1, nv], contact points [S, C, 3], root
    position [S, 3] and rotation [S, 3, 3], vertical fluid force [T−1]."""
    q = x.q
    v = jax.vmap(lambda a, b: configuration.difference(ch, a, b))(q[:-1], q[1:]) / ch.dt
    acc = (v[1:] - v[:-1]) / ch.dt
    ph = jax.vmap(lambda qq, vv, aa, ff: physics.step_physics(ch, qq, vv, aa, ff))(
        q[1:-1], v[:-1], acc, x.f[1:-1])
    kin = jax.vmap(lambda qq: physics.forward_kinematics(ch, qq))(q)
    contact = jax.vmap(lambda d: physics.contact_points(ch, d))(kin) if ch.n_contacts else jnp.zeros((q.shape[0], 0, 3))
    lift = jnp.zeros(acc.shape[0], q.dtype)
    if ch.fluid_geom.size:
        inner = jax.tree.map(lambda a: a[1:-1], kin)  # the poses physics acts at, as in step_physics
        lift = jax.vmap(lambda d, vv: fluid.plate_forces(ch, d, vv)[:, 2].sum())(inner, v[:-1])
    return ph.tau, contact, kin.xpos[:, ch.root_body], kin.xmat[:, ch.root_body], lift


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    """(length, first step) of the longest run of True in `mask`."""
    best, best_start, run = 0, -1, 0
    for t, m in enumerate(mask):
        run = run + 1 if m else 0
        if run > best:
            best, best_start = run, t - run + 1
    return best, best_start


def feet(ch: Character) -> dict[str, list[int]]:
    """The character's feet: its contact points grouped by the body they are fixed to, in
    the order of their first point, each under its body's name (`body<index>` for an
    unnamed body, as published models often leave their feet's bodies)."""
    groups: dict[int, list[int]] = {}
    for i, b in enumerate(ch.contact_body):
        groups.setdefault(int(b), []).append(i)
    return {(ch.mj_model.body(b).name or f"body{b}"): points for b, points in groups.items()}


def task_metrics(ch: Character, x: Trajectory, task: TaskData) -> dict[str, Any]:
    """Metrics of one task's trajectory (unbatched arrays)."""
    tau, contact, root_pos, root_rot, lift = (np.asarray(a) for a in _evaluate(ch, x))
    mg = ch.total_mass * 9.81
    mgh = mg * ch.length_scale
    walker = ch.spec.goal_space == "horizontal"
    flyer = not walker and bool(ch.fluid_geom.size) and bool(np.any(ch.mj_model.opt.gravity != 0))
    goal = np.asarray(task.goal)
    if walker:
        goal_distance = float(np.linalg.norm(root_pos[-1, :2] - goal[:2]))
        heading = math.atan2(root_rot[-1, 1, 0], root_rot[-1, 0, 0])
        err = (heading - float(task.heading) + math.pi) % (2 * math.pi) - math.pi
        heading_error = abs(math.degrees(err))
    else:
        goal_distance = float(np.linalg.norm(root_pos[-1] - goal))
        heading_error = None
    rot = costs.rotational_dofs(ch)[ch.root_dofs]
    lin, ang = tau[:, ch.root_dofs][:, ~rot], tau[:, ch.root_dofs][:, rot]
    out: dict[str, Any] = {
        "goal_distance": goal_distance,
        "heading_error_deg": heading_error,
        "root_force_ratio": float(np.sqrt(np.mean(np.sum(lin**2, axis=1))) / mg),
        "root_torque_ratio": float(np.sqrt(np.mean(np.sum(ang**2, axis=1))) / mgh) if ang.shape[1] else None,
        "max_penetration": None,
        "distant_force_fraction": None,
        "friction_violation_fraction": None,
        "min_height_ratio": float(root_pos[:, 2].min() / ch.standing_height) if walker else None,
        "max_tilt_deg": float(np.degrees(np.arccos(np.clip(root_rot[:, 2, 2], -1, 1))).max()) if walker else None,
        "swing_steps": None,
        "flight_steps": None,
        "swings_disjoint": None,
        "max_height_loss": float(root_pos[0, 2] - root_pos[:, 2].min()) if flyer else None,
        "lift_ratio": float(lift.mean() / mg) if flyer else None,
    }
    if ch.n_contacts:
        height = contact[..., 2]  # [S, C]
        f = np.asarray(x.f)[1:-1]
        mag = np.linalg.norm(f, axis=-1)
        total = mag.sum() + 1e-12
        ft = np.linalg.norm(f[..., :2], axis=-1)
        outside = ft > ch.spec.friction * f[..., 2] + 0.01 * mag
        out["max_penetration"] = float(max(0.0, -height.min()))
        out["distant_force_fraction"] = float(mag[height[1:-1] > CONTACT_DISTANCE].sum() / total)
        out["friction_violation_fraction"] = float(mag[outside].sum() / total)
        airborne = height > CONTACT_DISTANCE  # [S, C]
        runs = {foot: _longest_run(np.all(airborne[:, points], axis=1)) for foot, points in feet(ch).items()}
        intervals = [set(range(start, start + length)) for length, start in runs.values()]
        out["swing_steps"] = {foot: length for foot, (length, _) in runs.items()}
        out["flight_steps"] = int(np.all(airborne, axis=1).sum())
        out["swings_disjoint"] = bool(all(not (a & b) for i, a in enumerate(intervals) for b in intervals[i + 1:]))
    return out


def batch_metrics(ch: Character, xs: Trajectory, tasks: TaskData) -> list[dict[str, Any]]:
    n = tasks.goal.shape[0]
    return [task_metrics(ch, jax.tree.map(lambda a: a[i], xs), jax.tree.map(lambda a: a[i], tasks)) for i in range(n)]


def passes(m: dict[str, Any], criteria: dict[str, Any]) -> bool:
    """Does one task meet `criteria` ({metric: ("<=" | ">=", bound)}, plus "min_swing_steps":
    every foot swings at least that many steps, and, unless "swings_disjoint" is false
    (quadrupeds: diagonal feet may swing together), the feet's longest swings disjoint)?"""
    for key, rule in criteria.items():
        if key == "swings_disjoint":
            continue
        if key == "min_swing_steps":
            swings = m["swing_steps"] or {}
            disjoint = m["swings_disjoint"] or not criteria.get("swings_disjoint", True)
            if not swings or min(swings.values()) < rule or not disjoint:
                return False
            continue
        op, bound = rule
        value = m.get(key)
        if value is None:
            continue
        if (op == "<=" and value > bound) or (op == ">=" and value < bound):
            return False
    return True


def gait_failures(per_task: list[dict[str, Any]], criteria: dict[str, Any]) -> dict[str, list[int]]:
    """The tasks whose gait is wrong in the way a policy would copy (walkers): `one_footed`,
    some foot swings for `min_swing_steps` steps (default 1) and another never does;
    `not_stepping`, no foot does; `fallen`, the root sinks below the `min_height_ratio`
    criterion (default 0.7) or tilts past `max_tilt_deg` (default 30°). Empty lists for
    characters without feet."""
    min_swing = criteria.get("min_swing_steps", 1)
    low = criteria.get("min_height_ratio", (">=", 0.7))[1]
    tilt = criteria.get("max_tilt_deg", ("<=", 30.0))[1]
    swings = [list((m.get("swing_steps") or {}).values()) for m in per_task]
    one_footed = [i for i, sw in enumerate(swings) if sw and max(sw) >= min_swing > min(sw)]
    not_stepping = [i for i, sw in enumerate(swings) if sw and max(sw) < min_swing]
    fallen = [i for i, m in enumerate(per_task)
              if (m.get("min_height_ratio") is not None and m["min_height_ratio"] < low)
              or (m.get("max_tilt_deg") is not None and m["max_tilt_deg"] > tilt)]
    return {"one_footed": one_footed, "not_stepping": not_stepping, "fallen": fallen}


def summarize(per_task: list[dict[str, Any]], criteria: dict[str, Any] | None = None) -> dict[str, Any]:
    """Mean, median and worst of each scalar metric, how many tasks pass `criteria`, and
    which tasks walk on one foot, do not step or fall (`gait_failures`)."""
    summary: dict[str, Any] = {"n_tasks": len(per_task)}
    for key in per_task[0]:
        if key == "task":
            continue
        vals = [m[key] for m in per_task if isinstance(m[key], (int, float)) and not isinstance(m[key], bool)]
        if vals:
            summary[key] = {"mean": float(np.mean(vals)), "median": float(np.median(vals)),
                            "min": float(np.min(vals)), "max": float(np.max(vals))}
    if criteria:
        summary["criteria"] = {k: list(v) if isinstance(v, tuple) else v for k, v in criteria.items()}
        summary["n_pass"] = int(sum(passes(m, criteria) for m in per_task))
    for kind, tasks in gait_failures(per_task, criteria or {}).items():
        summary[f"{kind}_tasks"] = tasks
    return summary
