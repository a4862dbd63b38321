"""Character + horizon + tasks → a `BandedLeastSquares` problem; solve N tasks at once.

Steps S = T + 1 (T = `horizon`). Terms (width, steps they start at):
    initial   (2, {0})            soft initial pose and velocity
    dynamics  (3, {0 … T−2})      physics at t = 1 … T−1 (uses q^{t−1}, q^t, q^{t+1}, f^t)
    step      (1, {0 … T})        force, joint-limit, posture and memory regularisers
    final     (2, {T−1})          goal position, heading, final velocity
so the Gauss–Newton Hessian is block-banded with bandwidth 2.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import devices, exported, solver
from cio_jax.checks import at_least
from cio_jax.cio import costs
from cio_jax.cio import tasks as tasks_lib
from cio_jax.cio.costs import CostParams, CostWeights, TaskData
from cio_jax.model import trajectory
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory


def make_problem(ch: Character, horizon: int, n_memory: int = 0) -> solver.BandedLeastSquares:
    """The trajectory optimisation problem of `ch` over T = `horizon` steps."""
    horizon, n_memory = at_least("horizon", horizon, 2, unit=" steps"), at_least("n_memory", n_memory, 0)
    T, nv, nf = horizon, ch.nv, 3 * ch.n_contacts
    n = trajectory.tangent_size(ch, n_memory)
    q_only = np.zeros(n, bool)
    q_only[:nv] = True
    q_and_f = q_only.copy()
    q_and_f[nv:nv + nf] = True
    terms = (
        solver.WindowTerm("initial", 2, (0,), functools.partial(costs.initial_residual, ch),
                          np.stack([q_only, q_only])),
        solver.WindowTerm("dynamics", 3, tuple(range(T - 1)), functools.partial(costs.dynamics_residual, ch),
                          np.stack([q_only, q_and_f, q_only])),
        solver.WindowTerm("step", 1, tuple(range(T + 1)), functools.partial(costs.step_residual, ch, T)),
        solver.WindowTerm("final", 2, (T - 1,), functools.partial(costs.final_residual, ch),
                          np.stack([q_only, q_only])),
    )
    return solver.BandedLeastSquares(
        n_steps=T + 1,
        tangent_size=n,
        retract=functools.partial(trajectory.retract, ch),
        terms=terms,
    )


def continuation(iteration, start: float, ramp_iterations: int):
    """Physics scale: geometric ramp from `start` to 1 over `ramp_iterations` (ours).
    A Python int gives a float; a traced iteration (inside jit) gives an array."""
    if ramp_iterations <= 0 or start >= 1.0:
        return 1.0
    if isinstance(iteration, int):
        return float(min(1.0, start ** max(0.0, 1.0 - iteration / ramp_iterations)))
    return jnp.minimum(1.0, start ** jnp.maximum(0.0, 1.0 - iteration / ramp_iterations))


def batched_iterate(problem: solver.BandedLeastSquares, export_key: str | None = None):
    """jit(vmap(iterate)) over tasks, split over the devices (`devices.over_tasks`):
    (state[N], tasks[N], weights, scale) → state[N]. `export_key`: see `compiled_steps`."""

    def one(state, task, weights, scale):
        return solver.iterate(problem, state, CostParams(task, weights, scale))

    return devices.on_mesh(_jit(devices.over_tasks(one, in_axes=(0, 0, None, None),
                                                   working_set=solver.task_working_set(problem)), "lm_iterate", export_key))


def batched_init(problem: solver.BandedLeastSquares, export_key: str | None = None):
    def one(x, task, weights, scale, mu):
        return solver.init(problem, x, CostParams(task, weights, scale), mu)

    return devices.on_mesh(_jit(devices.over_tasks(one, in_axes=(0, 0, None, None, None),
                                                   working_set=solver.task_working_set(problem)), "lm_init", export_key))


def initial_trajectories(ch: Character, tasks: TaskData, horizon: int, n_memory: int = 0) -> Trajectory:
    """Trivial initialisation for every task: stand still at q_init, no forces."""
    return jax.vmap(lambda q: trajectory.standing(ch, q, horizon, n_memory))(tasks.q_init)


@functools.lru_cache(maxsize=16)
def compiled_steps(problem: solver.BandedLeastSquares, export_key: str | None = None):
    """(init, iterate) for a batch of tasks, jitted once per problem. With `export_key`
    (every static input of `problem`: `exported.character_key(ch)` and the horizon), each
    is traced and lowered once across runs (`cio_jax/exported.py`: a warm start)."""
    return batched_init(problem, export_key), batched_iterate(problem, export_key)


def _jit(fn, name: str, export_key: str | None):
    return jax.jit(fn) if export_key is None else exported.cached(fn, name, export_key)


def initial_state(x0: Trajectory, mu0: float, dtype) -> solver.SolverState:
    """The batch's LM state before its first iteration, made without a program: the cost
    unset (inf: the first iteration linearises at x0 and measures it there), damping
    `mu0`. The compiled iteration is then the only program a run needs (with `init`'s
    too, a cold `cio-optimize experiment=biped` compiled in 18.3 s instead of 16.0 s,
    experiments §39)."""
    n = jax.tree.leaves(x0)[0].shape[0]
    unset = jnp.full((n,), jnp.inf, dtype)
    state = solver.SolverState(x=x0, cost=unset, mu=jnp.full((n,), mu0, dtype), gradient_norm=unset,
                               accepted=jnp.ones((n,), bool))
    # committed to a device, as the iteration's own outputs are: a call with only
    # uncommitted arguments is a different program to jit (compiled twice otherwise)
    return jax.device_put(state, jax.local_devices()[0])


def optimize_tasks(problem: solver.BandedLeastSquares, ch: Character, tasks: TaskData,
                   weights: CostWeights = CostWeights(), iterations: int = 100,
                   continuation_start: float = 1.0, ramp_iterations: int = 0, mu0: float = 1e-2,
                   x0: Trajectory | None = None, callback=None, export_key: str | None = None) -> solver.SolverState:
    """Optimise all tasks at once from the trivial initialisation (or `x0`).

    Each iteration is one call of the compiled, vmapped LM step. `callback(k, state,
    physics_scale)` runs after iteration k (progress, logging); a non-finite cost stops
    the run with an error naming the iteration and the tasks. `export_key`: see
    `compiled_steps`.
    """
    weights.validate()
    tasks_lib.check_tasks(tasks)
    if not isinstance(iterations, int) or iterations < 0:
        raise ValueError(f"iterations: must be an integer >= 0, got {iterations!r}")
    horizon = problem.n_steps - 1
    if x0 is None:
        x0 = initial_trajectories(ch, tasks, horizon, int(problem.tangent_size - trajectory.tangent_size(ch, 0)))
    init, step = compiled_steps(problem, export_key)
    dtype = tasks.goal.dtype
    if iterations == 0:  # the costs of x0 (the only case that needs init's program)
        scale0 = continuation(0, continuation_start, ramp_iterations)
        return init(x0, tasks, weights, jnp.asarray(scale0, dtype), jnp.asarray(mu0, dtype))
    state = initial_state(x0, mu0, dtype)
    for k in range(iterations):
        scale = continuation(k, continuation_start, ramp_iterations)
        state = step(state, tasks, weights, jnp.asarray(scale, dtype))
        bad = ~np.isfinite(np.asarray(state.cost))
        if bad.any():
            raise FloatingPointError(
                f"non-finite cost at iteration {k} in tasks {np.flatnonzero(bad).tolist()}")
        if callback is not None:
            callback(k, state, scale)
    return state
