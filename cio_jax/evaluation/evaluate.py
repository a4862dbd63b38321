"""Held-out test rollouts of a policy and their metrics.

A test case: a start pose never used in training (the reference pose with joint angles
perturbed by N(0, σ²) and, for walkers, a random yaw), a first goal `distance` m away in a
random direction (heading within ±max_heading_offset of it), and at step `switch_step` the
goal jumps to a second random place `distance` m from the first. The policy alone drives
the character (`execute.rollout`) for `steps` steps.

Metrics per rollout: distance of the root to the final goal at the end (horizontal for
walkers, 3D for swimmers), success (≤ `success_radius`), fall (walkers: root height below
`fall_ratio` × standing height at any step), RMS root force / m g over the steps, and the
distance to the first goal when it jumps (how far the first leg got). The joint
position error compares the actuated joint angles of the rollout's first `horizon` steps
with a trajectory optimised (plain CIO) from the same start to the same first goal: RMS
over joints and steps (rad).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax.checks import at_least
from cio_jax.cio import problem as problem_lib
from cio_jax.cio import tasks as cio_tasks
from cio_jax.cio.costs import CostWeights, TaskData
from cio_jax.execution import execute, mpc
from cio_jax.execution.hard_physics import MAX_SPEED
from cio_jax.model import quaternion
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory


class TestCases(NamedTuple):
    q_init: jax.Array  # [R, nq]
    goals: jax.Array  # [R, steps, 3] goal at every step
    headings: jax.Array  # [R, steps]
    switch_step: int


def _direction(ch: Character, key, n):
    return cio_tasks.goal_directions(ch, jax.random.split(key)[0], n)


def make_test_cases(ch: Character, key, n_rollouts: int, steps: int, switch_step: int,
                    distance: float = 1.0, max_heading_offset_deg: float = 45.0,
                    joint_noise: float = 0.02) -> TestCases:
    at_least("n_rollouts", n_rollouts, 1)
    if not 0 < switch_step < steps:
        raise ValueError(f"switch_step: must be in 1..steps-1 = 1..{steps - 1}, got {switch_step}")
    keys = jax.random.split(key, 6)
    q = np.tile(np.asarray(ch.reference_qpos), (n_rollouts, 1))
    free = int(ch.mj_model.jnt_qposadr[ch.mj_model.dof_jntid[ch.root_dofs[0]]])
    joints = np.setdiff1d(np.arange(ch.nq), np.arange(free, free + 7))
    q[:, joints] += joint_noise * np.asarray(jax.random.normal(keys[0], (n_rollouts, joints.size)))
    if ch.spec.goal_space == "horizontal":
        yaw = np.asarray(jax.random.uniform(keys[1], (n_rollouts,), minval=-np.pi, maxval=np.pi))
        turn = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
        q[:, free + 3:free + 7] = np.asarray(jax.vmap(quaternion.mul)(jnp.asarray(turn),
                                                                              jnp.asarray(q[:, free + 3:free + 7])))
    start = root_positions(ch, q)
    d1, th1 = _direction(ch, keys[2], n_rollouts)
    d2, th2 = _direction(ch, keys[3], n_rollouts)
    off = np.deg2rad(max_heading_offset_deg)
    h1 = th1 + off * jax.random.uniform(keys[4], (n_rollouts,), minval=-1, maxval=1)
    h2 = th2 + off * jax.random.uniform(keys[5], (n_rollouts,), minval=-1, maxval=1)
    if ch.spec.goal_space != "horizontal":
        h1, h2 = jnp.zeros(n_rollouts), jnp.zeros(n_rollouts)
    g1 = start + distance * np.asarray(d1)
    g2 = g1 + distance * np.asarray(d2)
    first = np.arange(steps) < switch_step
    goals = np.where(first[None, :, None], g1[:, None], g2[:, None])
    headings = np.where(first[None, :], np.asarray(h1)[:, None], np.asarray(h2)[:, None])
    return TestCases(jnp.asarray(q), jnp.asarray(goals), jnp.asarray(headings), switch_step)


def root_positions(ch: Character, q) -> np.ndarray:
    """Root body positions [..., 3] of poses q [..., nq], as numpy (`cio.tasks.root_positions`)."""
    return np.asarray(cio_tasks.root_positions(ch, q))


class RolloutMetrics(NamedTuple):
    final_goal_distance: np.ndarray  # [R] m
    success: np.ndarray  # [R] bool
    fell: np.ndarray  # [R] bool (False for characters without ground)
    root_force_ratio: np.ndarray  # [R] RMS over steps
    min_height_ratio: np.ndarray  # [R] lowest root height / standing (NaN without ground)
    first_goal_distance: np.ndarray  # [R] m from the first goal when it jumps (at switch_step)


def rollout_function(ch: Character, pconfig, econfig, n_memory: int):
    """jit(vmap(rollout)): (policy, weights, q_init [R, nq], goals [R, K, 3], headings [R, K])
    → Rollout [R]. The policy is an argument: evaluating several checkpoints compiles once."""
    def one(pol, weights, q0, goals, headings):
        return execute.rollout(ch, pconfig, econfig, weights, pol, execute.start_state(ch, q0, n_memory),
                               goals, headings)

    return jax.jit(jax.vmap(one, in_axes=(None, None, 0, 0, 0)))


def finite_median(v) -> float | None:
    """Median over the finite values of `v` (None if there are none): a rollout that became
    non-finite fails and is counted apart; it does not poison the median."""
    v = np.asarray(v, dtype=float)
    return float(np.median(v[np.isfinite(v)])) if np.isfinite(v).any() else None


def diverged(ch: Character, q_rollout) -> np.ndarray:
    """Rollouts [R] that blew up: a non-finite pose, or a coordinate that moved faster than
    `hard_physics.MAX_SPEED` between two control steps (q_rollout [R, steps + 1, nq]).
    Their errors are astronomically large but finite and would swamp any mean."""
    q = np.asarray(q_rollout, dtype=float)
    with np.errstate(invalid="ignore", over="ignore"):
        fast = np.abs(np.diff(q, axis=1)) / ch.dt >= MAX_SPEED
    return ~np.isfinite(q).all(axis=(1, 2)) | fast.any(axis=(1, 2))


def goal_distance(ch: Character, root, goal) -> np.ndarray:
    """Distance [R] of root positions [R, 3] to goals [R, 3]: horizontal for walkers, 3D otherwise."""
    axes = 2 if ch.spec.goal_space == "horizontal" else 3
    return np.linalg.norm(np.asarray(root)[:, :axes] - np.asarray(goal)[:, :axes], axis=1)


FALL_RATIO = 0.7  # a walker fell when its root dropped below this fraction of its standing height


def fell(ch: Character, roots, fall_ratio: float = FALL_RATIO) -> np.ndarray:
    """[...] bool from root positions [..., S, 3]: the root dropped below `fall_ratio` × the
    standing height at some step (always False for characters without ground)."""
    roots = np.asarray(roots)
    if ch.spec.goal_space != "horizontal":
        return np.zeros(roots.shape[:-2], bool)
    return roots[..., 2].min(axis=-1) / ch.standing_height < fall_ratio


def rollout_metrics(ch: Character, ro: execute.Rollout, cases: TestCases, success_radius: float = 0.2,
                    fall_ratio: float = FALL_RATIO) -> RolloutMetrics:
    root = root_positions(ch, ro.q)
    dist = goal_distance(ch, root[:, -1], cases.goals[:, -1])
    rf = np.sqrt(np.mean(np.asarray(ro.info.root_force_ratio) ** 2, axis=1))
    if ch.spec.goal_space == "horizontal":  # walkers can fall
        low = np.min(root[:, :, 2], axis=1) / ch.standing_height
        fell = low < fall_ratio
    else:
        low = np.full(dist.shape, np.nan)
        fell = np.zeros(dist.shape, bool)
    first = goal_distance(ch, root[:, cases.switch_step], cases.goals[:, 0])
    return RolloutMetrics(dist, dist <= success_radius, fell, rf, low, first)


def reference_trajectories(ch: Character, cases: TestCases, horizon: int, n_memory: int, iterations: int,
                           weights: CostWeights = CostWeights(), continuation_start: float = 1.0,
                           ramp_iterations: int = 0):
    """Plain CIO from each test case's start to its first goal (the joint-error reference),
    with the experiment's continuation."""
    n = cases.q_init.shape[0]
    tasks = TaskData(q_init=cases.q_init, v_init=jnp.zeros((n, ch.nv), cases.q_init.dtype),
                     goal=cases.goals[:, 0], heading=cases.headings[:, 0])
    prob = problem_lib.make_problem(ch, horizon, n_memory)
    return problem_lib.optimize_tasks(prob, ch, tasks, weights, iterations, continuation_start, ramp_iterations).x


# the modules whose code decides a CIO result: a cached reference is stale when one changes
_CIO_MODULES = ("linalg/banded", "model/configuration", "cio/costs", "model/fluid", "model/physics", "cio/problem",
                "solver/least_squares", "solver/levenberg_marquardt", "model/trajectory")


def reference_cache_key(ch: Character, cases: TestCases, horizon: int, iterations: int, weights: CostWeights,
                        continuation_start: float, ramp_iterations: int) -> str:
    """A digest of everything `reference_trajectories` depends on: the MJCF file, the
    spec and time step, the starts, first goals and headings, the sizes, the weights and
    continuation, the float precision and the source of the CIO modules."""
    import dataclasses
    import hashlib
    import pathlib

    h = hashlib.sha256()
    pkg = pathlib.Path(__file__).parents[1]  # cio_jax/
    for name in _CIO_MODULES:
        h.update((pkg / f"{name}.py").read_bytes())
    h.update(pathlib.Path(ch.spec.xml).read_bytes())
    spec = dataclasses.replace(ch.spec, xml=pathlib.Path(ch.spec.xml).name)  # the file's bytes are hashed above
    h.update(repr((ch.name, spec, ch.dt, horizon, iterations, float(continuation_start), int(ramp_iterations),
                   dataclasses.astuple(weights), str(cases.q_init.dtype))).encode())
    for a in (cases.q_init, cases.goals[:, 0], cases.headings[:, 0]):
        h.update(np.ascontiguousarray(np.asarray(a)).tobytes())
    return h.hexdigest()[:32]


def cached_reference_trajectories(cache_dir, ch: Character, cases: TestCases, horizon: int, iterations: int,
                                  weights: CostWeights = CostWeights(), continuation_start: float = 1.0,
                                  ramp_iterations: int = 0) -> tuple[Trajectory, bool]:
    """`reference_trajectories` (no memory) through an on-disk cache of .npz files keyed by
    `reference_cache_key`: the evaluations of a sweep or of ablations share one set of test
    cases, so their CIO references are solved once. `cache_dir` None: no cache.
    (trajectories, loaded from the cache)."""
    import pathlib

    if not cache_dir:
        return reference_trajectories(ch, cases, horizon, 0, iterations, weights, continuation_start,
                                      ramp_iterations), False
    path = pathlib.Path(cache_dir).expanduser() / (
        reference_cache_key(ch, cases, horizon, iterations, weights, continuation_start, ramp_iterations) + ".npz")
    if path.is_file():
        with np.load(path) as z:
            return Trajectory(q=jnp.asarray(z["q"]), f=jnp.asarray(z["f"]), r=jnp.asarray(z["r"])), True
    ref = reference_trajectories(ch, cases, horizon, 0, iterations, weights, continuation_start, ramp_iterations)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, q=np.asarray(ref.q), f=np.asarray(ref.f), r=np.asarray(ref.r))
    tmp.replace(path)
    return ref, False


def joint_position_error(ch: Character, q_rollout, q_reference) -> np.ndarray:
    """RMS over actuated joints and steps of the joint angles [R] (rad), over the
    reference's S steps."""
    m = ch.mj_model
    adr = np.asarray([m.jnt_qposadr[m.dof_jntid[d]] for d in ch.actuated_dofs
                      if m.jnt_type[m.dof_jntid[d]] in (2, 3)])
    S = q_reference.shape[1]
    diff = np.asarray(q_rollout)[:, :S, adr] - np.asarray(q_reference)[:, :, adr]
    return np.sqrt(np.mean(diff**2, axis=(1, 2)))


def step_time_ms(ch, pconfig, econfig, weights, pol, q0, goal, heading, n_memory: int, repeats: int = 100) -> float:
    """Median wall time of one jitted control step (after warm-up), in ms."""
    import time

    step = jax.jit(lambda st, g, h: execute.control_step(ch, pconfig, econfig, weights, pol, st, g, h))
    st = execute.start_state(ch, q0, n_memory)
    st, info = step(st, goal, heading)
    jax.block_until_ready(st)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        st, info = step(st, goal, heading)
        jax.block_until_ready(st)
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


class TrainingTaskCheck(NamedTuple):
    """The training segments' own starts (the tasks', `mpc.segment_start`) and goals, executed for T steps:
    `policy` (the policy alone, as in the test rollouts) and `replay` (the optimised
    trajectory's own actions fed to the same T = 1 execution) and `feedback` (that replay
    in closed loop through the stored feedback gains: ā + a_s (s − s̄)). Distances in m
    (horizontal for walkers); drift = root distance from the optimised trajectory X̄ at
    every step; min height = lowest root height / standing (walkers; NaN for swimmers)."""

    trajectory_final_distance: np.ndarray  # [N] X̄ at its last step
    policy_final_distance: np.ndarray  # [N]
    replay_final_distance: np.ndarray  # [N]
    policy_drift: np.ndarray  # [N, T + 1]
    replay_drift: np.ndarray  # [N, T + 1]
    feedback_final_distance: np.ndarray  # [N]
    feedback_drift: np.ndarray  # [N, T + 1]
    min_height_ratio: dict  # {"policy" | "replay" | "feedback": [N]}


def training_task_check(setup, econfig, state) -> TrainingTaskCheck:
    """Separates the two ways a policy can miss its goal: a poor fit (policy drift) and an
    execution that cannot reproduce the optimiser's soft-physics trajectories (replay
    drift; zero would mean the T = 1 execution reproduces X̄ exactly)."""
    from cio_jax.joint import coupling, outer

    ch, cfg = setup.ch, setup.config
    params = outer.task_params(setup, state, jax.random.PRNGKey(0), cfg.alpha)
    tasks = params.cost.task
    states, actions = jax.vmap(lambda xi, p: coupling.state_action(ch, xi, p), in_axes=(0, outer.PARAM_AXES))(
        state.x, params)
    T = cfg.horizon

    def one(p, s_bar, acts, gains):
        start, goal, heading = mpc.segment_start(p), p.cost.task.goal, p.cost.task.heading
        ro = execute.rollout(ch, cfg.policy, econfig, setup.weights, state.policy, start,
                             jnp.tile(goal, (T, 1)), jnp.full((T,), heading))
        rep = execute.replay(ch, econfig, setup.weights, start, acts, goal, heading)
        fb = execute.replay(ch, econfig, setup.weights, start, acts, goal, heading, feedback=(s_bar, gains))
        return ro.q, rep.q, fb.q

    q_pol, q_rep, q_fb = jax.jit(jax.vmap(one, in_axes=(outer.PARAM_AXES, 0, 0, 0)))(params, states, actions,
                                                                                  state.gains)
    axes = 2 if ch.spec.goal_space == "horizontal" else 3
    roots = {k: root_positions(ch, np.asarray(q)) for k, q in
             (("x", state.x.q), ("policy", q_pol), ("replay", q_rep), ("feedback", q_fb))}
    goal = np.asarray(tasks.goal)[:, None, :axes]
    dist = lambda k: np.linalg.norm(roots[k][:, -1, :axes] - goal[:, 0], axis=1)  # noqa: E731
    drift = lambda k: np.linalg.norm(roots[k][..., :axes] - roots["x"][..., :axes], axis=2)  # noqa: E731
    standing = ch.standing_height if ch.spec.goal_space == "horizontal" else np.nan
    low = {k: roots[k][..., 2].min(axis=1) / standing for k in ("policy", "replay", "feedback")}
    return TrainingTaskCheck(dist("x"), dist("policy"), dist("replay"), drift("policy"), drift("replay"),
                             dist("feedback"), drift("feedback"), low)
