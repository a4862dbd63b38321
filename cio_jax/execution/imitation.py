"""The policy fitted to re-planning: the last phase of `cio-train` (issue 27).

The joint method leaves trajectories X̄ [N] of the training segments, and a network that
does not reproduce them in closed loop: the linear feedback of its targets a + a_s ε does
not hold the T = 1 execution, while re-planning at every control step does
(docs/experiments.md §20, §24, §27). This phase turns re-planning into the policy's data:

1. **re-planning acts** on every training segment (`mpc.mpc_rollout`: at control step t
   the rest of the segment re-optimised from the executed state, `iterations` LM
   iterations warm-started from the previous plan, its first action a*^t executed); the
   executed states s^t and actions a*^t are the samples. A sample whose re-plan costs more
   than `max_cost_ratio` × X̄'s own cost (+1) is dropped (a re-plan that blew up). With
   `kicked` = K > 0 (walkers), re-planning also acts from K starts per segment whose root
   horizontal velocity is changed in random directions by `kick` m/s (with `kick_sizes`
   = J > 1, the draws cycle over the sizes kick · j / J, j = 1 … J): the tube of states
   re-planning holds around each segment, and its corrections there;
2. **the fit**: a new network of the run's size, its normaliser from these samples, fitted
   for `epochs` sweeps (Adam at `learning_rate`, decayed to `final_learning_rate` over the
   fit when that is set; the run's batch size), the sensor noise `sensor_noise` (default the
   run's σ_ε) on the inputs and σ_γ in the hidden layers;
3. **coupled DAgger rounds** (`rounds`): the policy acts, every state it reaches is
   labelled by a re-plan carrying the coupling √α (a − π(s)) to the acting policy at every
   step (α = `coupling`: the label is the best correction near the policy's own action;
   uncoupled labels are corrections the network cannot reach, §27), and the network is
   refitted (`epochs`) on all samples so far.

Only the training segments' starts and goals are used: every execution starts at the
task's own start (`mpc.segment_start`, as cio-eval's `training_tasks` and its tests do), not
at X̄'s first pose. Shapes: N segments, T steps, ds / da sizes of s / a; samples [M, ds/da].
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cio_jax import devices, solver
from cio_jax.checks import ConfigError, at_least, non_negative, positive
from cio_jax.execution import execute, mpc
from cio_jax.joint import coupling, outer, regression, replanning
from cio_jax.joint import policy as policy_lib


@dataclasses.dataclass(frozen=True)
class ImitationConfig:
    epochs: int = 0  # sweeps of each fit; 0: no imitation phase (the joint method's policy as it is)
    iterations: int = 20  # LM iterations of each re-plan (re-planning acting, and each label)
    rounds: int = 0  # coupled DAgger rounds after the first fit
    coupling: float = 1e3  # α of the labelling re-plans' √α (a − π(s)) (§27: 1e3 best of 0 … 1e3)
    max_cost_ratio: float = 3.0  # a sample whose re-plan costs more than this × X̄'s (+1) is dropped
    learning_rate: float = 1e-3  # Adam's step of the fits (the run's 1e-4 is per outer step)
    final_learning_rate: float | None = None  # cosine decay to this over each fit; None: constant
    kicked: int = 0  # re-planning also acts from this many kicked starts per segment (walkers)
    kick: float = 0.1  # m/s: the kicked starts' change of root horizontal velocity (the largest)
    sensor_noise: float | None = None  # σ_ε of the fits' inputs (drawn once); None: the run's (§44: 0 for the biped)
    kick_sizes: int = 1  # the draws cycle over kick · j / kick_sizes, j = 1 … kick_sizes (§44)

    def validate(self) -> ImitationConfig:
        non_negative("imitation.epochs", self.epochs)
        at_least("imitation.iterations", self.iterations, 1)
        non_negative("imitation.rounds", self.rounds)
        non_negative("imitation.coupling", self.coupling)
        positive("imitation.max_cost_ratio", self.max_cost_ratio)
        positive("imitation.learning_rate", self.learning_rate)
        if self.final_learning_rate is not None:
            positive("imitation.final_learning_rate", self.final_learning_rate)
        at_least("imitation.kicked", self.kicked, 0)
        positive("imitation.kick", self.kick)
        at_least("imitation.kick_sizes", self.kick_sizes, 1)
        if self.sensor_noise is not None:
            non_negative("imitation.sensor_noise", self.sensor_noise)
        return self


class Rollouts(NamedTuple):
    """Executions of the N training segments with their re-plans' labels."""
    q: np.ndarray  # [N, S, nq] executed poses
    states: np.ndarray  # [N, T, ds] sensed states
    labels: np.ndarray  # [N, T, da] re-planned first actions there
    kept: np.ndarray  # [N, T] bool: the label is data (finite, re-plan cost within max_cost_ratio)


class Segments:
    """The training segments of a run's state (X̄, their parameters, X̄'s own re-planning
    cost) and the compiled rollouts over them."""

    def __init__(self, setup: outer.Setup, state: outer.TrainState, econfig: execute.ExecConfig,
                 config: ImitationConfig):
        cfg, ch = setup.config, setup.ch
        self.setup, self.econfig, self.config = setup, econfig, config.validate()
        if config.kicked and (ch.spec.goal_space != "horizontal" or len(ch.root_dofs) < 6):
            raise ConfigError(f"imitation.kicked: kicked starts need a walker with a free root joint "
                              f"(goal_space 'horizontal'); {ch.name} has goal_space {ch.spec.goal_space!r} "
                              f"and {len(ch.root_dofs)} root dofs: use imitation.kicked=0")
        self.pinned, _ = replanning.make_problem(ch, cfg.horizon, cfg.n_memory)
        self.x = state.x
        self.params = outer.task_params(setup, state, jax.random.PRNGKey(0), cfg.alpha)
        self.own_cost = np.asarray(jax.jit(jax.vmap(
            lambda xi, p: solver.cost(self.pinned, xi, replanning.pin_params(p, xi, 0)),
            in_axes=(0, outer.PARAM_AXES)))(self.x, self.params))
        # the re-plans in the solver's task chunks (one biped segment at a time, four of the
        # swimmer's; split over the devices when there are several): 1.18-1.65x faster than
        # one vmap over the segments (experiments §43)
        self._working_set = solver.task_working_set(self.pinned)
        self._experts = {}  # one compiled rollout per acting policy's config (None: re-planning acts)
        self._alone = jax.jit(jax.vmap(self._alone_one, in_axes=(0, outer.PARAM_AXES, None, None)),
                              static_argnums=(2,))
        self._kicked = devices.on_mesh(jax.jit(devices.over_tasks(
            lambda xi, p, kick: self._one(xi, kicked_start(ch, p, kick), None, None),
            in_axes=(0, outer.PARAM_AXES, 0), working_set=self._working_set)))

    def _expert(self, pconfig: policy_lib.PolicyConfig | None):
        """The compiled rollouts with `pconfig`'s policy acting (None: re-planning acts), once per config."""
        if pconfig not in self._experts:
            self._experts[pconfig] = devices.on_mesh(jax.jit(devices.over_tasks(
                lambda xi, p, pol: self._one(xi, p, pconfig, pol), in_axes=(0, outer.PARAM_AXES, None),
                working_set=self._working_set)))
        return self._experts[pconfig]

    def _one(self, xi, p, pconfig, pol):
        policy = None if pconfig is None else (pconfig, pol)
        alpha = None if pconfig is None else jnp.asarray(self.config.coupling, xi.q.dtype)
        return mpc.mpc_rollout(self.pinned, self.setup.ch, self.econfig, self.setup.weights, xi, p,
                               self.config.iterations, policy=policy, alpha=alpha)

    def rollouts(self, pconfig: policy_lib.PolicyConfig | None = None,
                 pol: policy_lib.Policy | None = None) -> Rollouts:
        """Re-planning acting (no policy), or the policy acting with coupled re-plans labelling."""
        return self.labelled(self.mpc_rollouts(pconfig, pol))

    def mpc_rollouts(self, pconfig: policy_lib.PolicyConfig | None = None,
                     pol: policy_lib.Policy | None = None) -> mpc.MPCRollout:
        """`rollouts`' executions with every re-plan's own cost [N, T], nothing dropped yet."""
        return self._expert(pconfig)(self.x, self.params, pol)

    def kicked_rollouts(self, key) -> Rollouts:
        """Re-planning acting from `config.kicked` starts per segment, each start's root
        horizontal velocity changed by `kick_sizes(config)` m/s in a random direction (`key`):
        Rollouts with a leading draws axis [K, N, …]."""
        k, n = self.config.kicked, self.x.q.shape[0]
        kicks = random_kicks(key, kick_sizes(self.config), k, n, self.x.q.dtype)
        # the K × N kicked executions as one batch of tasks (draw-major), then [K, N, …]
        tiled = lambda a: jnp.tile(a, (k,) + (1,) * (a.ndim - 1))  # noqa: E731
        params = jax.tree.map(lambda ax, sub: sub if ax is None else jax.tree.map(tiled, sub),
                              outer.PARAM_AXES, self.params, is_leaf=lambda v: v is None)
        roll = self._kicked(jax.tree.map(tiled, self.x), params, kicks.reshape(k * n, -1))
        return self.labelled(jax.tree.map(lambda a: a.reshape(k, n, *a.shape[1:]), roll))

    def labelled(self, roll: mpc.MPCRollout) -> Rollouts:
        """The rollouts ([N, …], or [K, N, …]) with the labels that are data marked `kept`:
        finite, and the re-plan's cost within `max_cost_ratio` × X̄'s own (+1)."""
        labels, cost, states = np.asarray(roll.labels), np.asarray(roll.cost), np.asarray(roll.states)
        kept = np.isfinite(cost) & (cost <= self.config.max_cost_ratio * self.own_cost[:, None] + 1.0)
        kept &= np.all(np.isfinite(labels), axis=-1) & np.all(np.isfinite(states), axis=-1)
        return Rollouts(q=np.asarray(roll.q), states=states, labels=labels, kept=kept)

    def _alone_one(self, xi, p, pconfig, pol):
        return policy_alone(self.setup, self.econfig, xi, p, pconfig, pol)

    def policy_executions(self, pconfig: policy_lib.PolicyConfig, pol: policy_lib.Policy) -> np.ndarray:
        """The policy alone on every segment (T = 1 execution, no re-plans): poses [N, S, nq]."""
        return np.asarray(self._alone(self.x, self.params, pconfig, pol))


def policy_alone(setup: outer.Setup, econfig: execute.ExecConfig, xi, p, pconfig: policy_lib.PolicyConfig,
                 pol: policy_lib.Policy) -> jax.Array:
    """One segment driven by the policy alone (T = 1 execution, no re-plans) from the
    task's own start (`mpc.segment_start`): poses [S, nq]."""
    start = mpc.segment_start(p)
    T, task = xi.q.shape[0] - 1, p.cost.task
    return execute.rollout(setup.ch, pconfig, econfig, setup.weights, pol, start,
                           jnp.tile(task.goal, (T, 1)), jnp.full((T,), task.heading)).q


def kick_sizes(config: ImitationConfig) -> np.ndarray:
    """[kicked]: each kicked draw's size in m/s, cycling over kick · j / kick_sizes."""
    sizes = config.kick * np.arange(1, config.kick_sizes + 1) / config.kick_sizes
    return np.resize(sizes, config.kicked)


def random_kicks(key, sigma, draws: int, n: int, dtype) -> jax.Array:
    """[draws, N, 2]: σ m/s (a number, or one per draw [draws]) in uniformly random
    horizontal directions."""
    angle = jax.random.uniform(key, (draws, n), minval=0, maxval=2 * jnp.pi)
    sigma = jnp.reshape(jnp.asarray(sigma, dtype), (-1, 1, 1))
    return (sigma * jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)).astype(dtype)


def kicked_start(ch, p: coupling.CouplingParams, kick) -> coupling.CouplingParams:
    """One segment's parameters with its start's root horizontal velocity (the free joint's
    linear x, y) changed by kick [2] m/s: as the execution and the re-plans read it."""
    horizontal = np.asarray(ch.root_dofs)[:2]
    return p._replace(ptask=p.ptask._replace(v_prev=p.ptask.v_prev.at[horizontal].add(kick)))


def load_rollouts(path) -> Rollouts:
    """Rollouts from an .npz written by cio-train's phase or the benchmarks (any other
    arrays in it, such as the settings cio-train saves beside them, left out)."""
    with np.load(path) as saved:
        return Rollouts(**{k: saved[k] for k in Rollouts._fields})


def samples(roll: Rollouts) -> regression.Samples:
    """The kept (s, a*) of some rollouts, flat [M, ds / da]."""
    return regression.Samples(roll.states[roll.kept], roll.labels[roll.kept])


def new_policy(pconfig: policy_lib.PolicyConfig, data: regression.Samples, key, dtype) -> policy_lib.Policy:
    """A network of the run's size (parameters in `dtype`) with its normaliser from `data`."""
    inputs, targets = jnp.asarray(data.inputs), jnp.asarray(data.targets)
    norm = policy_lib.normalizer(inputs, targets, pconfig.std_floor, dtype)
    return policy_lib.init(pconfig, key, inputs.shape[1], targets.shape[1], norm=norm, dtype=dtype)


# one trace per (network, regression) config, step decay and data shape, not one per fit
_regression_pass = jax.jit(regression.regression_pass, static_argnums=(0, 1, 8))


def fit(setup: outer.Setup, config: ImitationConfig, pol: policy_lib.Policy, data: regression.Samples,
        key, noise: float | None = None) -> tuple[policy_lib.Policy, float]:
    """`config.epochs` sweeps of Adam over `data` (its step decayed to
    `config.final_learning_rate` over them when set), σ_ε (`noise`, default
    `config.sensor_noise`, else the run's) on the
    inputs (drawn once) and σ_γ in the hidden layers: (the policy, its noiseless mean
    squared error on `data`). The samples keep their own precision (float64 from the
    optimiser, as in the outer step's regression), whatever the network's."""
    cfg = setup.config
    if noise is None:
        noise = cfg.sensor_noise if config.sensor_noise is None else config.sensor_noise
    rconfig = dataclasses.replace(cfg.regression, epochs=config.epochs, learning_rate=config.learning_rate)
    inputs, targets = jnp.asarray(data.inputs), jnp.asarray(data.targets)
    k_noise, k_pass = jax.random.split(key)
    noisy = regression.Samples(inputs + noise * jax.random.normal(k_noise, inputs.shape, inputs.dtype), targets)
    opt_state = regression.optimizer(rconfig, 1, config.final_learning_rate).init(pol.net)
    out = _regression_pass(cfg.policy, rconfig, pol, opt_state, noisy, k_pass, 1.0, 0.0, config.final_learning_rate)
    err = float(regression.error(cfg.policy, out.policy, regression.Samples(inputs, targets)))
    return out.policy, err


def kicks_key(key):
    """The kicked starts' directions, from the phase's key (`imitate`)."""
    return jax.random.fold_in(key, 1)


class Stage(NamedTuple):
    """One stage's report: the executions it ran (re-planning's, the previous fit's policy
    acting with labels, or the last fit's policy alone), the samples so far and the fit's
    train error (NaN for the last, which fits nothing)."""
    name: str
    q: np.ndarray  # [N, S, nq] executed poses
    labels_kept: int
    n_samples: int
    train_error: float


def imitate(segments: Segments, policy: policy_lib.Policy, key, expert: Rollouts | None = None,
            on_stage=None, kicked: Rollouts | None = None) -> policy_lib.Policy:
    """The phase: re-planning's executions (`expert`, or run here) and, with
    `config.kicked`, its executions from kicked starts (`kicked`, or run here), a new
    network fitted to them, `rounds` coupled DAgger rounds, then the last fit's policy
    alone on the segments. `policy` gives the dtype (and is replaced); `on_stage(Stage)`
    after each stage (progress). Returns the last fit."""
    setup, config = segments.setup, segments.config
    pconfig, dtype = setup.config.policy, policy.norm.a_mean.dtype
    roll = segments.rollouts() if expert is None else expert
    data = samples(roll)
    if config.kicked:
        tube = samples(segments.kicked_rollouts(kicks_key(key)) if kicked is None else kicked)
        data = regression.Samples(np.concatenate([data.inputs, tube.inputs]),
                                  np.concatenate([data.targets, tube.targets]))
    if data.inputs.shape[0] == 0:
        raise FloatingPointError("imitation: every re-plan of the training segments blew up (no sample kept)")
    k_init, key = jax.random.split(key)
    pol = new_policy(pconfig, data, k_init, dtype)
    for k in range(config.rounds + 1):
        if k:
            roll = segments.rollouts(pconfig, pol)  # the last fit acts; coupled re-plans label its states
            new = samples(roll)
            data = regression.Samples(np.concatenate([data.inputs, new.inputs]),
                                      np.concatenate([data.targets, new.targets]))
        key, k_fit = jax.random.split(key)
        pol, err = fit(setup, config, pol, data, k_fit)
        name = "re-planning acts" if k == 0 else f"DAgger round {k}: the policy acts, re-plans label"
        if not np.isfinite(err):
            raise FloatingPointError(f"imitation: the fit after '{name}' gave a non-finite train error ({err})")
        if on_stage is not None:
            on_stage(Stage(name, roll.q, int(roll.kept.sum()), int(data.inputs.shape[0]), err))
    if on_stage is not None:
        on_stage(Stage("the policy alone", segments.policy_executions(pconfig, pol), 0,
                       int(data.inputs.shape[0]), float("nan")))
    return pol
