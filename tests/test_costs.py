"""The kinds of cost terms (`costs.TERM_KINDS`, said on `CostWeights`' fields): every
weight has one, and each stage reads exactly the weights of its kinds, found from the
traced programs (which weights a residual's jaxpr uses), not from a second list.

    dynamics_residual            physics and effort terms
    step_residual                step terms
    initial_ and final_residual  task terms
    execute.track_step           physics terms only (the execution drops the effort terms)
"""

import dataclasses

import jax
import jax.numpy as jnp
import pytest

from cio_jax.cio import costs
from cio_jax.cio.costs import CostParams, CostWeights, TaskData
from cio_jax.execution import execute
from cio_jax.model import trajectory

NAMES = tuple(f.name for f in dataclasses.fields(CostWeights))


def _weights_read(fn, weights: CostWeights) -> set[str]:
    """The CostWeights fields that the traced program of `fn(weights)` uses."""
    closed = jax.make_jaxpr(fn)(weights)
    jaxpr = closed.jaxpr
    used = {id(v) for eqn in jaxpr.eqns for v in eqn.invars} | {id(v) for v in jaxpr.outvars}
    paths = [jax.tree_util.keystr(p, simple=True, separator=".")
             for p, _ in jax.tree_util.tree_flatten_with_path(weights)[0]]
    assert sorted(paths) == sorted(NAMES)  # every weight is a leaf
    return {name for name, var in zip(paths, jaxpr.invars) if id(var) in used}


def test_every_weight_says_its_kind():
    for f in dataclasses.fields(CostWeights):
        assert f.metadata.get("kind") in costs.TERM_KINDS, f.name
    kinds = [costs.terms_of(k) for k in costs.TERM_KINDS]
    assert sorted(sum(kinds, ())) == sorted(NAMES)  # each field in exactly one kind
    assert costs.EFFORT_TERMS == execute.EFFORT_TERMS == costs.terms_of("effort")
    assert set(costs.EFFORT_TERMS) == {"torque", "acceleration", "scuff", "flight", "clearance"}
    assert set(costs.PHYSICS_TERMS) == {"root", "penetration", "complementarity", "friction", "slip"}
    with pytest.raises(ValueError, match="kind: must be one of"):
        costs.terms_of("gait")


def test_physics_weights_keep_only_the_physics_terms():
    w = execute.physics_weights(CostWeights(flight=2.0, clearance=3.0))
    for name in NAMES:
        expect = getattr(CostWeights(), name) if name in costs.PHYSICS_TERMS else 0.0
        assert getattr(w, name) == expect, name


@pytest.fixture(scope="module")
def window(hopper):
    ch = hopper
    q0 = jnp.asarray(ch.reference_qpos)
    x = trajectory.standing(ch, q0, 4)
    task = TaskData(q_init=q0, v_init=jnp.zeros(ch.nv), goal=jnp.array([0.3, 0.0, 0.0]), heading=jnp.asarray(0.2))
    return ch, x, task


def test_each_residual_reads_the_weights_of_its_kinds(window):
    ch, x, task = window
    one = jnp.asarray(1.0)

    def read(residual, *args):
        return _weights_read(lambda w: residual(ch, *args, CostParams(task, w, one)), CostWeights())

    sub = lambda a, b: jax.tree.map(lambda leaf: leaf[a:b], x)
    assert read(costs.dynamics_residual, sub(0, 3), 1) == set(costs.PHYSICS_TERMS + costs.EFFORT_TERMS)
    assert read(lambda ch, *a: costs.step_residual(ch, 4, *a), sub(1, 2), 1) == set(costs.terms_of("step"))
    task_terms = read(costs.initial_residual, sub(0, 2), 0) | read(costs.final_residual, sub(3, 5), 3)
    assert task_terms == set(costs.terms_of("task"))


def test_the_execution_reads_only_the_physics_weights(window):
    ch, x, task = window
    state = execute.start_state(ch, x.q[0], 0)
    a_des = jnp.zeros(ch.nv + 3 * ch.n_contacts)
    read = _weights_read(lambda w: execute.track_step(ch, execute.ExecConfig(), w, state, a_des, task.goal,
                                                      task.heading), CostWeights())
    assert read == set(costs.PHYSICS_TERMS)
