"""Mirror symmetries (symmetry.py) of the biped (plane y) and the swimmer (planes y, z).

Oracles:
  * MuJoCo's C forward kinematics: every geom of the reflected pose sits at M times a geom
    of the original (as sets, 1e-9 m: rounding only) — checks the joint partners and signs;
  * the sensory state and action of the independently built mirrored scene (world
    reflected: poses, forces at the reflected contact points, goal, heading) through
    `observation.py` equal the signed permutation of the original's (1e-12);
  * the CIO cost of the mirrored trajectory and task equals the original's (1e-9
    relative): the dynamics (contacts, friction, fluid) are symmetric, so a mirrored optimal
    trajectory is optimal for the mirrored task.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cio_jax import observation, outer, policy, problem as problem_lib, regression, segments, solver, symmetry
from cio_jax.character import load_character
from cio_jax.characters import SWIMMER
from cio_jax.costs import CostParams, CostWeights, TaskData
from cio_jax.trajectory import Trajectory

CASES = [("biped", ("y",)), ("swimmer", ("y",)), ("swimmer", ("z",)), ("swimmer", ("y", "z"))]


@pytest.fixture(scope="module")
def swimmer_body():
    return load_character(dataclasses.replace(SWIMMER, policy_frame="body"))


def _character(request, name):
    return request.getfixturevalue(name)


def _diag(planes):
    return np.array([-1.0 if p in planes else 1.0 for p in "xyz"])


def _random_poses(ch, rng, steps=3):
    q = np.tile(ch.reference_qpos, (steps, 1))
    q[:, 7:] += 0.15 * rng.normal(size=(steps, ch.nq - 7))
    q[:, 0:3] += 0.1 * rng.normal(size=(steps, 3))
    quat = q[:, 3:7] + 0.1 * rng.normal(size=(steps, 4))
    q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    return q


def _kinematics(ch, q):
    d = mujoco.MjData(ch.mj_model)
    d.qpos[:] = q
    mujoco.mj_kinematics(ch.mj_model, d)
    return d


def _contact_points(ch, q):
    d = _kinematics(ch, q)
    rot = d.xmat[ch.contact_body].reshape(-1, 3, 3)
    return d.xpos[ch.contact_body] + np.einsum("cij,cj->ci", rot, ch.contact_local_pos)


def _mirrored_scene(ch, planes, q, f, goal, heading):
    """The world reflected by M, built from poses and positions only."""
    diag = _diag(planes)
    q2 = np.stack([symmetry.reflect_pose(ch, qi, planes) for qi in q])
    f2 = np.zeros_like(f)
    for t in range(q.shape[0]):
        p, p2 = _contact_points(ch, q[t]), _contact_points(ch, q2[t])
        for c in range(ch.n_contacts):
            (k,) = np.nonzero(np.linalg.norm(p2 - diag * p[c], axis=1) < 1e-9)[0]
            f2[t, k] = diag * f[t, c]
    heading2 = np.arctan2(diag[1] * np.sin(heading), diag[0] * np.cos(heading))
    return q2, f2, diag * goal, heading2


@pytest.mark.parametrize("name,planes", CASES)
def test_reflected_pose_mirrors_every_geom(request, name, planes):
    ch = _character(request, name)
    rng = np.random.default_rng(1)
    diag = _diag(planes)
    for q in _random_poses(ch, rng):
        b = _kinematics(ch, symmetry.reflect_pose(ch, q, planes)).geom_xpos
        a = _kinematics(ch, q).geom_xpos * diag
        dist = np.linalg.norm(a[:, None] - b[None, :], axis=-1)
        assert np.all(dist.min(axis=1) < 1e-9) and np.all(dist.min(axis=0) < 1e-9)


@pytest.mark.parametrize("name,planes", CASES + [("swimmer_body", ("y", "z"))])
def test_state_action_map_equals_mirrored_scene(request, name, planes):
    ch = _character(request, name)
    rng = np.random.default_rng(2)
    nr = 3
    q = _random_poses(ch, rng)
    f = 40.0 * rng.normal(size=(3, ch.n_contacts, 3))
    r = rng.normal(size=(3, nr))
    goal, heading = rng.normal(size=3), 0.7
    q2, f2, goal2, heading2 = _mirrored_scene(ch, planes, q, f, goal, heading)

    class Task:
        def __init__(self, g, h):
            self.goal, self.heading = jnp.asarray(g), jnp.asarray(h)

    s, a = observation.window_state_action(ch, Trajectory(jnp.asarray(q), jnp.asarray(f), jnp.asarray(r)),
                                           Task(goal, heading), first=False)
    s2, a2 = observation.window_state_action(ch, Trajectory(jnp.asarray(q2), jnp.asarray(f2), jnp.asarray(r)),
                                             Task(goal2, heading2), first=False)
    ms, ma = symmetry.apply(symmetry.mirror(ch, planes, nr), s, a)
    np.testing.assert_allclose(np.asarray(ms), np.asarray(s2), atol=1e-12)
    np.testing.assert_allclose(np.asarray(ma), np.asarray(a2), atol=1e-12)


@pytest.mark.parametrize("name,planes", [("biped", ("y",)), ("swimmer", ("y", "z"))])
def test_cio_cost_is_mirror_invariant(request, name, planes):
    ch = _character(request, name)
    rng = np.random.default_rng(3)
    horizon = 6
    q = _random_poses(ch, rng, steps=horizon + 1)
    q[:, 7:] = ch.reference_qpos[7:] + 0.05 * rng.normal(size=(horizon + 1, ch.nq - 7))
    f = 100.0 * rng.normal(size=(horizon + 1, ch.n_contacts, 3))
    r = np.zeros((horizon + 1, 0))
    goal, heading = np.array([0.8, 0.3, 0.4]), 0.4
    q2, f2, goal2, heading2 = _mirrored_scene(ch, planes, q, f, goal, heading)
    prob = problem_lib.make_problem(ch, horizon)
    v0 = 0.2 * rng.normal(size=ch.nv)
    m = symmetry.mirror(ch, planes, 0)
    # a's velocity block is a signed permutation, the same in any frame: it mirrors world velocities too
    a0 = np.concatenate([v0, np.zeros(3 * ch.n_contacts)])
    v2 = symmetry.apply(m, jnp.zeros(m.s_index.size), jnp.asarray(a0))[1][:ch.nv]
    costs = []
    term_costs = jax.jit(lambda x, p: solver.term_costs(prob, x, p))  # one compile for both scenes
    for qq, ff, g, h, v in ((q, f, goal, heading, v0), (q2, f2, goal2, heading2, np.asarray(v2))):
        task = TaskData(jnp.asarray(qq[0]), jnp.asarray(v), jnp.asarray(g), jnp.asarray(h))
        params = CostParams(task, CostWeights(), jnp.asarray(1.0))
        terms = term_costs(Trajectory(jnp.asarray(qq), jnp.asarray(ff), jnp.asarray(r)), params)
        costs.append({k: float(v) for k, v in terms.items()})
    for k in costs[0]:
        assert costs[1][k] == pytest.approx(costs[0][k], rel=1e-9, abs=1e-9), k


def test_group_elements_are_involutions(swimmer):
    group = symmetry.mirror_group(swimmer, ("y", "z"), 2)
    assert len(group) == 3
    s = jnp.asarray(np.random.default_rng(4).normal(size=group[0].s_index.size))
    a = jnp.asarray(np.random.default_rng(5).normal(size=group[0].a_index.size))
    images = []
    for g in group:
        s1, a1 = symmetry.apply(g, *symmetry.apply(g, s, a))
        np.testing.assert_array_equal(np.asarray(s1), np.asarray(s))
        np.testing.assert_array_equal(np.asarray(a1), np.asarray(a))
        images.append(np.asarray(symmetry.apply(g, s, a)[0]))
    assert not np.allclose(images[0], images[1]) and not np.allclose(images[1], images[2])
    aug_s, aug_a = symmetry.augment(group, s[None], a[None])
    assert aug_s.shape == (4, s.size) and aug_a.shape == (4, a.size)


def test_bad_planes_are_named(biped, swimmer):
    with pytest.raises(ValueError, match="unknown plane 'w'"):
        symmetry.mirror_group(swimmer, ("w",), 0)
    with pytest.raises(ValueError, match="only plane 'y'"):
        symmetry.mirror_group(biped, ("z",), 0)
    with pytest.raises(ValueError, match="geom 'nose' has no mirror partner"):
        symmetry.mirror_group(swimmer, ("x",), 0)


def _regressed_normaliser(ch, planes):
    cfg = outer.OuterConfig(horizon=5, n_memory=1, warmup=1, mirror=planes,
                            policy=policy.PolicyConfig(hidden=8, layers=1),
                            regression=regression.RegressionConfig(batch_size=8, epochs=1))
    setup = outer.make_setup(ch, cfg, segments.make_segments(ch, jax.random.PRNGKey(0), 1, 1, 5))
    state = outer.init_state(setup, jax.random.PRNGKey(1))
    rng = np.random.default_rng(6)
    x = state.x._replace(q=state.x.q.at[:, :, 7:].add(0.2 * rng.normal(size=state.x.q[:, :, 7:].shape)),
                         r=jnp.asarray(rng.normal(size=state.x.r.shape)))
    params = outer.task_params(setup, state, jax.random.PRNGKey(2), 0.0)
    clean = outer._samples(setup, x, params)
    reg, _ = jax.jit(lambda: outer._regress(setup, state, clean, params, state.gains, jax.random.PRNGKey(3)))()
    return reg.policy.norm, clean, symmetry.mirror_group(ch, ("y", "z"), 1)


def test_regression_learns_the_mirrored_copies(swimmer):
    """With outer.mirror the regression's samples (hence the normaliser fitted on them in
    warm-up) are closed under the group: its means are fixed points of every mirror
    (1e-5: the network and its normaliser are float32); without, they are not (> 1e-3). The train-error samples stay the real ones."""
    norm, clean, group = _regressed_normaliser(swimmer, ("y", "z"))
    for g in group:
        s, a = symmetry.apply(g, norm.s_mean, norm.a_mean)
        np.testing.assert_allclose(np.asarray(s), np.asarray(norm.s_mean), atol=1e-5)
        np.testing.assert_allclose(np.asarray(a), np.asarray(norm.a_mean), atol=1e-5)
    assert clean.inputs.shape[0] == 2 * 5  # N tasks × T steps: no mirrored copies
    plain, _, _ = _regressed_normaliser(swimmer, ())
    s, _ = symmetry.apply(group[0], plain.s_mean, plain.a_mean)
    assert np.max(np.abs(np.asarray(s) - np.asarray(plain.s_mean))) > 1e-3
