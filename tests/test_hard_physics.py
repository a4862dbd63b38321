"""Hard-physics execution (execution/hard_physics.py) against MuJoCo's own forward step.

Oracle: one T = 1 control step (`execute.track_step`) in the air, where no contact can act,
gives (v^t, f^t, q^{t+1}). Its generalized force τ (inverse dynamics of the step's
acceleration, less the fluid and contact forces) turned into controls and pushed through
`mj_step` — with the two forces MuJoCo's hard physics does not have, the step's small root
force and the forces at the (distant) contact points, added back as applied forces — must
land on the same state: both are semi-implicit Euler at Δt with the same dynamics (our RNE
and fluid plates against MuJoCo's C engine and NumPy), so they agree to round-off
(tolerance 1e-9 on velocities of order 1). Without those forces the simulator is what
cio-play and cio-eval run.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from cio_jax.cio.costs import CostWeights
from cio_jax.execution import execute, hard_physics
from cio_jax.joint import observation
from cio_jax.model import physics


def _free_fall_step(ch, seed=0):
    """A state in the air with moving joints, a desired change of the joint velocities, and
    the T = 1 step from it."""
    rng = np.random.default_rng(seed)
    q0 = np.array(ch.reference_qpos)
    if ch.n_contacts:
        q0[2] += 1.0  # feet 1 m above the ground
    v0 = np.zeros(ch.nv)
    v0[ch.actuated_dofs] = rng.normal(0, 0.5, ch.actuated_dofs.size)
    v_des = v0.copy()
    v_des[ch.actuated_dofs] += rng.normal(0, 1.0, ch.actuated_dofs.size)
    start = execute.start_state(ch, q0, 0)._replace(v_prev=jnp.asarray(v0))
    a_des = observation.act(ch, jnp.asarray(v_des), start.r, start.r, jnp.zeros((ch.n_contacts, 3)), 0.0)
    nxt, _ = jax.jit(lambda s, a: execute.track_step(ch, execute.ExecConfig(), CostWeights(), s, a,
                                                     jnp.zeros(3), 0.0))(start, a_des)
    return q0, v0, start, nxt


# the biped in make test-slow (62 s cold, the longest default test of the file); the swimmer
# (fluid forces and actuators through mj_step) keeps the oracle in make test
@pytest.mark.parametrize("name", [pytest.param("biped", marks=pytest.mark.slow), "swimmer"])
def test_torques_through_mj_step_reproduce_the_t1_step_in_the_air(name, request):
    ch = request.getfixturevalue(name)
    q0, v0, start, nxt = _free_fall_step(ch)
    acc = (nxt.v_prev - start.v_prev) / ch.dt
    tau = np.asarray(physics.step_features(ch, start.q, start.v_prev, acc, nxt.f_prev, nxt.v_prev)[0])
    sim = hard_physics.Simulator(ch, substeps=1)
    _, clipped = sim.controls(tau)
    assert clipped == 0.0  # the oracle needs the torques inside the actuator limits

    # the forces hard physics lacks, applied through MuJoCo's own mj_applyFT
    d = mujoco.MjData(sim.model)
    d.qpos[:] = q0
    mujoco.mj_forward(sim.model, d)  # mj_applyFT's Jacobians need the com positions too
    push = np.zeros(ch.nv)
    push[ch.root_dofs] = tau[ch.root_dofs]
    for c in range(ch.n_contacts):
        body = int(ch.contact_body[c])
        point = d.xpos[body] + d.xmat[body].reshape(3, 3) @ ch.contact_local_pos[c]
        mujoco.mj_applyFT(sim.model, d, np.asarray(nxt.f_prev[c]), np.zeros(3), point, body, push)

    sim.reset(q0, v0)
    q1, v1, _ = sim.advance(tau, push=push)
    np.testing.assert_allclose(v1, np.asarray(nxt.v_prev), atol=1e-9)
    np.testing.assert_allclose(q1, np.asarray(nxt.q), atol=1e-9)

    # what cio-play runs: the root force and the distant contact forces are simply missing
    sim.reset(q0, v0)
    _, v_hard, _ = sim.advance(tau)
    assert np.linalg.norm(v_hard - np.asarray(nxt.v_prev)) > 1e-6


def test_simulation_model_collides_with_the_ground_and_keeps_the_coordinates(biped, swimmer):
    model = hard_physics.simulation_model(biped, substeps=20, goal_marker=True)
    assert (model.nq, model.nv) == (biped.nq, biped.nv)
    assert model.opt.timestep == pytest.approx(biped.dt / 20)
    d = mujoco.MjData(model)
    d.qpos[:] = biped.reference_qpos
    d.qpos[2] -= 0.005  # the soles 5 mm into the floor: the feet's boxes touch it
    mujoco.mj_forward(model, d)
    geoms = {int(g) for c in d.contact[:d.ncon] for g in (c.geom1, c.geom2)}
    assert d.ncon >= 4 and model.geom("floor").id in geoms
    assert {model.geom("foot_l").id, model.geom("foot_r").id} <= geoms
    sm = hard_physics.simulation_model(swimmer, substeps=5)
    assert not sm.geom_contype.any() and not sm.geom_conaffinity.any()


def test_controls_clip_to_the_actuator_limits(biped):
    sim = hard_physics.Simulator(biped, substeps=2)
    tau = np.zeros(biped.nv)
    tau[sim.act.dof[0]] = 10 * sim.act.gear[0]  # ten times the first motor's limit
    tau[sim.act.dof[1]] = 0.5 * sim.act.gear[1]
    u, clipped = sim.controls(tau)
    assert u[0] == sim.act.high[0] and u[1] == pytest.approx(0.5)
    assert clipped == pytest.approx(1 / biped.mj_model.nu)


def test_an_unstable_simulation_is_reported_not_reset(biped):
    sim = hard_physics.Simulator(biped, substeps=2)
    sim.reset(biped.reference_qpos, np.zeros(biped.nv))
    with pytest.raises(hard_physics.SimulationDiverged, match="unstable"):
        sim.advance(np.zeros(biped.nv), push=np.full(biped.nv, np.nan))
