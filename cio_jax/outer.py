"""The joint method's outer iteration as one compiled function.

    outer_step(state, key) -> (state, metrics)

    1. initial states and goals of every segment from the current trajectories X̄
       (`segments.initial_states`), sensor noise ε [N, T, ds] ~ N(0, σ_ε²)
    2. `to_iterations` Levenberg–Marquardt iterations of every task's augmented problem
       (CIO + √α((a + a_s ε) − π_θ̄(s + ε)) + √η(X ⊖ X̄)), vmapped over the N tasks
    3. feedback gains a_s from the factor of the Hessian (`gains.py`), every `gains_every`
       steps (between, the last ones are reused: they cost as much as an LM iteration)
    4. one regression pass over all (s + ε, a + a_s ε) with ε frozen (`regression.py`),
       and over their mirrored copies when `mirror` names planes (`symmetry.py`); with
       `goal_tangents = σ_g` > 0 also over every task moved to `goal_tangent_draws` random
       goals g + δ, δ ~ N(0, σ_g²), to first order (`goal_tangents.py`, from the gains'
       factor of JᵀJ); with `replay = R` > 0 every minibatch also replays as many samples
       of the last R passes (`Replay`: what it learned of goals the sweep has left)

3 and 4 (the "fit") run in every step, or with `fit_warmup = k` only from k steps before
the coupling starts: the earlier warm-up steps are CIO alone (a `lax.cond`, so they skip
the gains and the regression, about half of a step's time), and the network is first
fitted to nearly converged trajectories instead of to the warm-up's moving targets.

`order="sequential"` (default): 2, then 3 and 4 at the new trajectories (the paper's
alternation). `order="simultaneous"`: 3 and 4 at X̄ while 2 moves the trajectories
against θ̄ — both update from (X̄, θ̄), as in the paper's distributed set-up where the
network trains on its own machine while the trajectory optimisers run — so one
linearisation at X̄ serves the gains and the first LM iteration (one Jacobian pass per
outer step fewer). Measured: fine on the biped; on the swimmer its coupling cost grew
instead of falling (README).

`goal_sweep` = ω > 0 (degrees per outer step): from `goal_sweep_start` on (default the
first fitted step) every segment's goal turns about its own axis, and the warm-started
trajectories follow it (`segments_at`, goal_sweep.py): a continuum of goals instead of N.

`policy_branch_steps` = k > 0: once coupled, a branched segment starts where the policy gets
in k steps from its parent's trajectory instead of on it (`policy_branches.py`, DAgger-style).

Coupling starts after `warmup` outer steps (optionally ramped in over `alpha_ramp` steps;
α = 0 before: plain CIO from the trivial
initialisation, the paper's "optimal trajectories" to start from, with cio-optimize's
physics continuation if `continuation_ramp` > 0); the normaliser of
the network tracks the data until then and is frozen after. Everything that changes
between iterations is a leaf of `TrainState` or the key, so the step compiles once.

Shapes: N tasks, S = T + 1 steps, n tangent size, ds / da sizes of s / a.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from cio_jax import coupling, execute, gains as gains_lib, goal_sweep, goal_tangents, observation, policy as policy_lib
from cio_jax import policy_branches
from cio_jax import problem as problem_lib
from cio_jax import regression, segments as segments_lib, solver, symmetry, trajectory
from cio_jax.character import Character
from cio_jax.costs import CostParams, CostWeights
from cio_jax.segments import Segments
from cio_jax.trajectory import Trajectory


@dataclasses.dataclass(frozen=True)
class OuterConfig:
    horizon: int = 40
    n_memory: int = 4
    to_iterations: int = 2  # LM iterations per outer step (METHOD: 1–10)
    warmup: int = 100  # outer steps of plain CIO before the coupling starts
    alpha: float = 10.0  # coupling weight α
    alpha_ramp: int = 0  # k > 0: α grows geometrically from alpha_ramp_start·α to α over the first k coupled steps
    alpha_ramp_start: float = 1e-2
    eta: float = 1e-2  # proximal weight η
    sensor_noise: float = 1e-2  # σ_ε
    lam: float = 1e2  # λ of the feedback gains
    joint: bool = True  # False: ablation no_joint (trajectories never see the policy)
    use_gains: bool = True  # False: ablation no_gains (a_s = 0)
    gains_every: int = 1  # recompute a_s every this many outer steps (reused in between)
    causal_gains: bool = False  # True: gains with the past fixed (gains.py; ours), False: the paper's
    order: str = "sequential"  # "sequential" (TO, then gains + regression) or "simultaneous"
    policy_branch_steps: int = 0  # k > 0: children start k policy steps off their parent (policy_branches.py)
    mirror: tuple[str, ...] = ()  # planes of the character's mirror symmetry: the regression also
    #                               learns every mirrored sample (symmetry.py); () = none
    fit_warmup: int | None = None  # gains + regression only in the last k warm-up steps (None: all)
    goal_tangents: float = 0.0  # σ_g > 0 (m): the regression also learns each task moved to a goal
    #                             offset δ ~ N(0, σ_g²) to first order (goal_tangents.py); 0 = off
    goal_tangent_draws: int = 1  # δ per task and outer step
    goal_tangent_derivative: str = "exact"  # ∂_g∇C: "exact" (forward over reverse, per δ) or
    #                                         "gauss_newton" (Jᵀ∂r/∂g from the Jacobian pass: cheap)
    goal_sweep: float = 0.0  # ω > 0 (degrees per outer step): every goal turns about its own axis
    #                          from step `goal_sweep_start` on (goal_sweep.py); 0 = fixed goals
    goal_sweep_start: int | None = None  # k₀ (None: the first fitted step, `fit_start`)
    replay: int = 0  # R > 0: the regression also replays the noisy samples of the last R fitted
    #                  steps (half of every minibatch; `Replay`); 0 = the current samples only
    mu0: float = 1e-2
    continuation_start: float = 1.0  # physics scale at LM iteration 0 (cio-optimize's continuation)
    continuation_ramp: int = 0  # LM iterations (outer steps × to_iterations) to reach scale 1
    policy: policy_lib.PolicyConfig = policy_lib.PolicyConfig()
    regression: regression.RegressionConfig = regression.RegressionConfig()

    def __post_init__(self):
        object.__setattr__(self, "mirror", tuple(self.mirror))  # a YAML list is fine

    def validate(self) -> "OuterConfig":
        for name in ("horizon", "to_iterations", "gains_every", "goal_tangent_draws"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name}: must be an integer >= 1, got {v!r}")
        if not 0 < self.continuation_start <= 1:
            raise ValueError(f"continuation_start: must be in (0, 1], got {self.continuation_start}")
        if not 0 < self.alpha_ramp_start <= 1:
            raise ValueError(f"alpha_ramp_start: must be in (0, 1], got {self.alpha_ramp_start}")
        for name in ("n_memory", "warmup", "continuation_ramp", "policy_branch_steps", "alpha_ramp", "replay"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"{name}: must be an integer >= 0, got {v!r}")
        for name in ("alpha", "eta", "sensor_noise", "goal_tangents", "goal_sweep"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}: must be >= 0, got {getattr(self, name)}")
        if not self.lam > 0:
            raise ValueError(f"lam: must be > 0, got {self.lam}")
        if self.fit_warmup is not None and not (isinstance(self.fit_warmup, int) and self.fit_warmup >= 1):
            raise ValueError(f"fit_warmup: must be null (fit in every warm-up step) or an integer >= 1 (the "
                             f"normaliser is set from the data of the warm-up's fitted steps), got {self.fit_warmup!r}")
        if self.goal_sweep_start is not None and not (isinstance(self.goal_sweep_start, int)
                                                      and self.goal_sweep_start >= 0):
            raise ValueError(f"goal_sweep_start: must be null (the first fitted step) or an integer >= 0, "
                             f"got {self.goal_sweep_start!r}")
        if self.replay and self.mirror:
            raise ValueError(f"replay: stores the samples before mirroring, so it cannot be used with mirror="
                             f"{list(self.mirror)}; set replay=0 or mirror=[]")
        if self.goal_tangent_derivative not in ("exact", "gauss_newton"):
            raise ValueError(f"goal_tangent_derivative: must be 'exact' or 'gauss_newton', "
                             f"got {self.goal_tangent_derivative!r}")
        if self.order not in ("sequential", "simultaneous"):
            raise ValueError(f"order: must be 'sequential' or 'simultaneous', got {self.order!r}")
        self.policy.validate()
        self.regression.validate()
        return self


class Replay(NamedTuple):
    """The noisy samples (s + ε, a + a_s ε) of the trajectories of the last R fitted steps,
    a ring buffer (`replay = R`): slot count mod R is overwritten next."""

    inputs: jax.Array  # [R, N·T, ds]
    targets: jax.Array  # [R, N·T, da]
    count: jax.Array  # [] int32: passes stored so far


class TrainState(NamedTuple):
    iteration: jax.Array  # [] int32: outer steps done
    policy: policy_lib.Policy
    opt_state: optax.OptState
    x: Trajectory  # [N] current trajectories X̄
    mu: jax.Array  # [N] LM damping of each task
    gains: jax.Array  # [N, T, da, ds]
    replay: Replay | None = None  # with `replay` > 0


class OuterMetrics(NamedTuple):
    iteration: jax.Array
    cost: jax.Array  # [N] augmented cost after the TO iterations
    cio_cost: jax.Array  # [N] CIO part of it
    coupling_cost: jax.Array  # [N] ½‖policy residual‖² (α-weighted)
    train_error: jax.Array  # [] mean ‖a − π(s)‖² (noiseless) over all samples
    regression_loss: jax.Array  # [] mean minibatch loss of the pass
    gain_norm: jax.Array  # [] RMS of a_s
    alpha: jax.Array  # [] coupling weight in use
    fitted: jax.Array  # [] bool: gains and regression ran in this step (`fit_warmup`)


@dataclasses.dataclass(frozen=True, eq=False)
class Setup:
    """Everything static of a training run (hashable by identity)."""

    ch: Character
    config: OuterConfig
    problem: solver.BandedLeastSquares  # augmented problem, terms on CouplingParams
    segments: Segments
    weights: CostWeights
    mirrors: tuple[symmetry.Mirror, ...] = ()  # the non-identity elements of config.mirror's group
    execution: execute.ExecConfig = execute.ExecConfig()  # the policy's rollouts (policy_branches)

    @property
    def sizes(self) -> observation.Sizes:
        return observation.sizes(self.ch, self.config.n_memory)


def make_setup(ch: Character, config: OuterConfig, segments: Segments,
               weights: CostWeights = CostWeights(), execution: execute.ExecConfig = execute.ExecConfig()) -> Setup:
    config.validate()
    weights.validate()
    execution.validate()
    if config.goal_sweep and segments.sweep_axis is None:
        raise ValueError("goal_sweep: needs the segments' sweep_axis (segments.make_segments draws it), got None")
    base = problem_lib.make_problem(ch, config.horizon, config.n_memory)
    mirrors = symmetry.mirror_group(ch, config.mirror, config.n_memory)
    return Setup(ch, config, coupling.augmented_problem(base, ch, config.policy), segments, weights, mirrors,
                 execution)


def init_state(setup: Setup, key, dtype=jnp.float64) -> TrainState:
    cfg, ch = setup.config, setup.ch
    ds, da = setup.sizes
    n = setup.segments.parent.shape[0]
    tasks, _ = segments_lib.initial_states(ch, setup.segments, None, cfg.n_memory, dtype)
    x = problem_lib.initial_trajectories(ch, tasks, cfg.horizon, cfg.n_memory)
    pol = policy_lib.init(cfg.policy, key, ds, da)
    opt_state = regression.optimizer(cfg.regression).init(pol.net)
    replay = None
    if cfg.replay:
        m = n * cfg.horizon
        replay = Replay(jnp.zeros((cfg.replay, m, ds), dtype), jnp.zeros((cfg.replay, m, da), dtype),
                        jnp.zeros((), jnp.int32))
    return TrainState(
        iteration=jnp.zeros((), jnp.int32), policy=pol, opt_state=opt_state, x=x,
        mu=jnp.full((n,), cfg.mu0, dtype), gains=jnp.zeros((n, cfg.horizon, da, ds), dtype), replay=replay)


def task_params(setup: Setup, state: TrainState, key, alpha):
    """Per-task `CouplingParams` [N] (policy shared) for this outer step, and ε."""
    cfg, ch = setup.config, setup.ch
    ds, _ = setup.sizes
    n = state.mu.shape[0]
    dtype = state.mu.dtype
    segments = segments_at(setup, state.iteration)
    tasks, ptask = segments_lib.initial_states(ch, segments, state.x, cfg.n_memory, dtype)
    if cfg.policy_branch_steps:
        moved = lambda: policy_branches.policy_starts(ch, cfg.policy, setup.execution, setup.weights, state.policy,
                                                      segments, state.x, tasks, ptask, cfg.policy_branch_steps)
        tasks, ptask = jax.lax.cond(_coupled(setup, state.iteration), moved, lambda: (tasks, ptask))
    noise = cfg.sensor_noise * jax.random.normal(key, (n, cfg.horizon, ds), dtype)
    lm_iteration = state.iteration * cfg.to_iterations
    scale = jnp.asarray(problem_lib.continuation(lm_iteration, cfg.continuation_start, cfg.continuation_ramp), dtype)
    params = coupling.CouplingParams(
        cost=CostParams(tasks, setup.weights, scale), ptask=ptask, policy=state.policy, noise=noise,
        gains=state.gains if cfg.use_gains else jnp.zeros_like(state.gains),
        reference=state.x, alpha=jnp.asarray(alpha, dtype), eta=jnp.asarray(cfg.eta, dtype))
    return params


# vmap axes of `task_params`'s result: per task except the shared policy and scalars
PARAM_AXES = coupling.CouplingParams(cost=CostParams(0, None, None), ptask=0, policy=None, noise=0,
                                      gains=0, reference=0, alpha=None, eta=None)


def _coupled(setup: Setup, iteration) -> jax.Array:
    return (iteration >= setup.config.warmup) & setup.config.joint


def fit_start(config: OuterConfig) -> int:
    """The first outer step that computes gains and regresses."""
    return 0 if config.fit_warmup is None else max(config.warmup - config.fit_warmup, 0)


def segments_at(setup: Setup, iteration) -> Segments:
    """The segments of outer step `iteration`: `setup.segments` with their goal offsets
    turned by the goal sweep (goal_sweep.py), or unchanged when it is off."""
    cfg, segs = setup.config, setup.segments
    if not cfg.goal_sweep:
        return segs
    start = fit_start(cfg) if cfg.goal_sweep_start is None else cfg.goal_sweep_start
    angle = goal_sweep.sweep_angle(iteration, cfg.goal_sweep, start).astype(segs.offset.dtype)
    return segs._replace(offset=goal_sweep.rotate(segs.offset, segs.sweep_axis, angle))


def coupling_weight(setup: Setup, iteration) -> jax.Array:
    """α of outer step `iteration`: 0 in warm-up, then α — or with `alpha_ramp = k`
    α · start^(1 − j/k) in coupled step j = 1 … k (geometric, like the physics continuation:
    the young network first pulls the trajectories gently), α after."""
    cfg = setup.config
    alpha = jnp.asarray(cfg.alpha)
    if cfg.alpha_ramp:
        frac = jnp.clip((iteration - cfg.warmup + 1) / cfg.alpha_ramp, 0.0, 1.0)
        alpha = alpha * jnp.asarray(cfg.alpha_ramp_start) ** (1.0 - frac)
    return jnp.where(_coupled(setup, iteration), alpha, 0.0)


def _optimise(setup: Setup, x, mu, params, lin):
    """`to_iterations` LM iterations of every task (vmapped); the first one from `lin`
    (the linearisation at x) when given."""
    cfg, prob = setup.config, setup.problem

    def one(xi, mui, p, li):
        if li is None:
            st = solver.init(prob, xi, p, 1.0)._replace(mu=mui)
            n = cfg.to_iterations
        else:
            st = solver.SolverState(x=xi, cost=li.cost, mu=mui, gradient_norm=jnp.inf * li.cost,
                                    accepted=jnp.asarray(True))
            st = solver.iterate(prob, st, p, lin=li)
            n = cfg.to_iterations - 1

        def body(s, _):
            return solver.iterate(prob, s, p), None

        st, _ = jax.lax.scan(body, st, None, length=n)
        return st

    return jax.vmap(one, in_axes=(0, 0, PARAM_AXES, 0))(x, mu, params, lin)  # lin None: an empty pytree


def _gauss_newton_goal_tangents(config: OuterConfig) -> bool:
    return config.goal_tangents > 0 and config.goal_tangent_derivative == "gauss_newton"


def _linearize(setup: Setup, x, params):
    """Every task's linearisation at x (vmapped), with Jᵀ∂r/∂g when the goal tangents use it."""
    if _gauss_newton_goal_tangents(setup.config):
        one = lambda xi, p: goal_tangents.linearize(setup.problem, xi, p)  # noqa: E731
    else:
        one = lambda xi, p: solver.linearize(setup.problem, xi, p)  # noqa: E731
    return jax.vmap(one, in_axes=(0, PARAM_AXES))(x, params)


def _factors(setup: Setup, x, params, lin, reverse: bool = False):
    """Cholesky factors of every task's JᵀJ at x (`lin`: the linearisations at x, or None),
    or with `reverse` of JᵀJ in reverse step order (causal gains)."""
    prob = setup.problem
    return jax.vmap(lambda xi, p, li: solver.hessian_factor(prob, xi, p, lin=li, reverse=reverse),
                    in_axes=(0, PARAM_AXES, 0))(x, params, lin)


def _gain_factors(setup: Setup, x, params, lin, factors=None):
    """The factors `_gains` needs: `factors` (those of JᵀJ at x) for the paper's gains, the
    reversed ones for causal gains."""
    if setup.config.causal_gains:
        return _factors(setup, x, params, lin, reverse=True)
    return _factors(setup, x, params, lin) if factors is None else factors


def _gains(setup: Setup, state: TrainState, x, params, factors):
    """a_s [N, T, da, ds] at x (every `gains_every` steps; the previous ones otherwise);
    `factors()` gives the `_gain_factors` at x (called only in the steps that compute gains)."""
    cfg, ch, prob = setup.config, setup.ch, setup.problem
    if not cfg.use_gains:
        return jnp.zeros_like(state.gains)

    task_gains = lambda xi, p, f: gains_lib.feedback_gains(prob, ch, xi, p, f, cfg.lam,  # noqa: E731
                                                           causal=cfg.causal_gains)
    compute = lambda: jax.vmap(task_gains, in_axes=(0, PARAM_AXES, 0))(x, params, factors())
    if cfg.gains_every == 1:
        return compute()
    # a real branch (the predicate is one scalar): the skipped steps cost nothing
    return jax.lax.cond((state.iteration - fit_start(cfg)) % cfg.gains_every == 0, compute, lambda: state.gains)


def gains_at(setup: Setup, state: TrainState, lam, causal: bool = False) -> jax.Array:
    """The feedback gains [N, T, da, ds] of a run's current trajectories at any λ, the
    paper's or causal ones (diagnostics: `benchmarks/gain_response.py`, `feedback_replay.py`)."""
    params = task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)
    factors = _factors(setup, state.x, params, None, reverse=causal)
    return jax.vmap(lambda xi, p, f: gains_lib.feedback_gains(setup.problem, setup.ch, xi, p, f, lam, causal=causal),
                    in_axes=(0, PARAM_AXES, 0))(state.x, params, factors)


def _samples(setup: Setup, x, params) -> regression.Samples:
    """The clean samples (s, a) [N·T, ds / da] of the trajectories x."""
    s, a = jax.vmap(lambda xi, p: coupling.state_action(setup.ch, xi, p), in_axes=(0, PARAM_AXES))(x, params)
    return regression.Samples(s.reshape(-1, s.shape[-1]), a.reshape(-1, a.shape[-1]))


def _goal_tangent_samples(setup: Setup, x, params, factors, key, parameter_jacobian=None) -> regression.Samples:
    """Clean samples [K·N·T] (draw-major) of every task moved to K = `goal_tangent_draws`
    random nearby goals (goal_tangents.py): with the exact ∂_g∇C, or with its Gauss–Newton
    part when `parameter_jacobian` [N, S, n, 3] (Jᵀ∂r/∂g at x) is given."""
    cfg, prob = setup.config, setup.problem
    n, k = x.q.shape[0], cfg.goal_tangent_draws
    delta = goal_tangents.goal_offsets(setup.ch, key, k * n, cfg.goal_tangents, x.q.dtype).reshape(k, n, 3)
    if parameter_jacobian is None:
        exact = lambda xi, p, f, d: goal_tangents.goal_step(prob, xi, p, f, d)  # noqa: E731
        steps = jax.vmap(lambda d: jax.vmap(exact, in_axes=(0, PARAM_AXES, 0, 0))(x, params, factors, d))(delta)
    else:
        x_g = jax.vmap(goal_tangents.goal_jacobian)(factors, parameter_jacobian)  # [N, S, n, 3]
        steps = jnp.einsum("isnp,kip->kisn", x_g, delta)
    move = jax.vmap(lambda xi, p, st, d: goal_tangents.moved(prob, xi, p, st, d),
                    in_axes=(0, PARAM_AXES, 0, 0), out_axes=(0, PARAM_AXES))
    drawn = [_samples(setup, *move(x, params, steps[j], delta[j])) for j in range(k)]
    return regression.Samples(jnp.concatenate([d.inputs for d in drawn]),
                              jnp.concatenate([d.targets for d in drawn]))


def _stored(replay: Replay, noisy: regression.Samples) -> Replay:
    """`replay` with this pass's noisy samples [N·T] in its oldest slot."""
    slot = replay.count % replay.inputs.shape[0]
    put = lambda buf, new: jax.lax.dynamic_update_index_in_dim(buf, new, slot, 0)  # noqa: E731
    return Replay(put(replay.inputs, noisy.inputs), put(replay.targets, noisy.targets), replay.count + 1)


def _regress(setup: Setup, state: TrainState, clean: regression.Samples, params, gains, key,
             extra: regression.Samples | None = None) -> tuple[regression.PassResult, Replay | None]:
    """One regression pass on the noisy samples of `clean` (and of `extra`, K copies of the
    same tasks' samples, stacked, with the same ε and gains: the goal tangents) and their
    mirrored copies, with the replayed samples of earlier passes; and the replay buffer
    with `clean`'s noisy samples stored."""
    cfg = setup.config
    s, a = clean
    m = s.shape[0]
    noise = params.noise.reshape(s.shape)
    gains = gains.reshape(-1, *gains.shape[-2:])
    if extra is not None:
        copies = 1 + extra.inputs.shape[0] // s.shape[0]
        s, a = jnp.concatenate([s, extra.inputs]), jnp.concatenate([a, extra.targets])
        noise, gains = jnp.concatenate([noise] * copies), jnp.concatenate([gains] * copies)
    track = state.iteration < jnp.maximum(cfg.warmup, 1)
    fresh = policy_lib.normalizer(*symmetry.augment(setup.mirrors, s, a), cfg.policy.std_floor,
                                  state.policy.norm.a_mean.dtype)
    norm = jax.tree.map(lambda f, o: jnp.where(track, f, o), fresh, state.policy.norm)
    pol = policy_lib.Policy(net=state.policy.net, norm=norm)
    noisy = regression.noisy_samples(s, a, noise, gains)
    samples = regression.Samples(*symmetry.augment(setup.mirrors, noisy.inputs, noisy.targets))
    if state.replay is None:
        return regression.regression_pass(cfg.policy, cfg.regression, pol, state.opt_state, samples, key,
                                          cfg.alpha, cfg.eta), None
    r = state.replay
    slots = r.inputs.shape[0]
    pool = regression.Samples(r.inputs.reshape(slots * m, -1), r.targets.reshape(slots * m, -1))
    result = regression.regression_pass(cfg.policy, cfg.regression, pol, state.opt_state, samples, key,
                                        cfg.alpha, cfg.eta, pool, jnp.minimum(r.count, slots) * m)
    return result, _stored(r, regression.Samples(noisy.inputs[:m], noisy.targets[:m]))


def _fit(setup: Setup, state: TrainState, x, params, lin, key):
    """Gains and one regression pass at x, or (with `fit_warmup`, early in the warm-up)
    neither: (gains, PassResult, replay buffer, clean samples of x, fitted)."""
    clean = _samples(setup, x, params)

    def run():
        if not setup.config.goal_tangents:
            gains = _gains(setup, state, x, params, lambda: _gain_factors(setup, x, params, lin))
            return gains, *_regress(setup, state, clean, params, gains, key)
        k_reg, k_goal = jax.random.split(key)
        # one linearisation at x serves both factors (and Jᵀ∂r/∂g, Gauss–Newton tangents)
        lin_x = _linearize(setup, x, params) if lin is None else lin
        factors = _factors(setup, x, params, lin_x)
        gains = _gains(setup, state, x, params, lambda: _gain_factors(setup, x, params, lin_x, factors))
        extra = _goal_tangent_samples(setup, x, params, factors, k_goal, lin_x.parameter_jacobian)
        return gains, *_regress(setup, state, clean, params, gains, k_reg, extra)

    if setup.config.fit_warmup is None:
        return (*run(), clean, jnp.asarray(True))
    fitted = state.iteration >= fit_start(setup.config)
    skip = lambda: (state.gains, regression.PassResult(state.policy, state.opt_state,  # noqa: E731
                                                       jnp.zeros((), state.mu.dtype)),  # loss: trajectory precision
                    state.replay)
    return (*jax.lax.cond(fitted, run, skip), clean, fitted)


def outer_step(setup: Setup, state: TrainState, key) -> tuple[TrainState, OuterMetrics]:
    """One outer iteration (pure; jit with `compiled_outer_step`)."""
    cfg, prob = setup.config, setup.problem
    k_noise, k_reg = jax.random.split(key)
    alpha = coupling_weight(setup, state.iteration)
    params = task_params(setup, state, k_noise, alpha)

    if cfg.order == "simultaneous":
        # gains and regression at X̄, TO against θ̄: one linearisation at X̄ serves the gains
        # and the first LM iteration
        lin = _linearize(setup, state.x, params)
        new_gains, reg, replay, clean, fitted = _fit(setup, state, state.x, params, lin, k_reg)
        st = _optimise(setup, state.x, state.mu, params, lin)
    else:  # sequential: TO, then gains and regression at the new trajectories
        st = _optimise(setup, state.x, state.mu, params, None)
        new_gains, reg, replay, clean, fitted = _fit(setup, state, st.x, params, None, k_reg)
    x = st.x

    terms = jax.vmap(lambda xi, p: solver.term_costs(prob, xi, p), in_axes=(0, PARAM_AXES))(x, params)
    coupling_cost = sum(terms[k] for k in ("policy", "policy_start") if k in terms)
    extra = coupling_cost + terms["proximal"] + terms.get("initial_memory", 0.0)
    new_state = TrainState(iteration=state.iteration + 1, policy=reg.policy, opt_state=reg.opt_state,
                           x=x, mu=st.mu, gains=new_gains, replay=replay)
    metrics = OuterMetrics(
        iteration=state.iteration, cost=st.cost, cio_cost=st.cost - extra, coupling_cost=coupling_cost,
        train_error=regression.error(cfg.policy, reg.policy, clean), regression_loss=reg.loss,
        gain_norm=jnp.sqrt(jnp.mean(new_gains**2)), alpha=alpha, fitted=fitted)
    return new_state, metrics


def compiled_outer_step(setup: Setup):
    """jit(outer_step) for this setup: (state, key) → (state, metrics). Donates nothing,
    so a caller may keep the previous state (checkpoints)."""
    return jax.jit(lambda state, key: outer_step(setup, state, key))


def iteration_key(seed: int, iteration: int):
    """The key of outer step `iteration`: a run resumed at any step draws the same noise."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), iteration)
