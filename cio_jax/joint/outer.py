"""The joint method's outer iteration as one compiled function (docs/method.md).

    outer_step(setup, state, key) -> (state, metrics)

    1. initial states and goals of every segment from the current trajectories X̄
       (`segments.initial_states`), sensor noise ε [N, T, ds] ~ N(0, σ_ε²)
    2. `to_iterations` Levenberg–Marquardt iterations of every task's augmented problem
       (CIO + √α((a + a_s ε) − π_θ̄(s + ε)) + √η(X ⊖ X̄)), vmapped over the N tasks
       and split over the devices (`devices.over_tasks`, as are the linearisations and gains)
    3. feedback gains a_s from the factor of the Hessian (`gains.py`)
    4. one regression pass over all (s + ε, a + a_s ε) with ε frozen (`regression.py`),
       and over the samples of the setup's sample sources (`SampleSource`)

Schedules (all static, so the step compiles once):
  * coupling from outer step `warmup` on: α = 0 before, plain CIO from the trivial
    initialisation (with cio-optimize's physics continuation when `continuation_ramp` > 0);
    the network's normaliser tracks the data until then and is frozen after;
  * `fit_warmup = k`: steps 3–4 (the "fit") only from k steps before the coupling starts
    (a `lax.cond`; the earlier steps are CIO alone, about half a step's time);
  * `gains_every = k`: a_s recomputed every k fitted steps, reused in between;
  * `order`: "sequential" (2, then 3–4 at the new trajectories: the paper's alternation) or
    "simultaneous" (3–4 at X̄ while 2 moves the trajectories against θ̄, as in the paper's
    distributed set-up; one linearisation at X̄ serves the gains and the first LM
    iteration, one Jacobian pass per step fewer).

The paper's ablations: `joint=False` (α = 0 throughout), `use_gains=False` (a_s = 0),
`sensor_noise = 0` with `policy.hidden_noise = 0`.

Shapes: N tasks, S = T + 1 steps, n tangent size, ds / da sizes of s / a.
"""

from __future__ import annotations

from typing import Protocol

import jax
import jax.numpy as jnp

from cio_jax import devices, solver
from cio_jax.cio import problem as problem_lib
from cio_jax.cio.costs import CostParams
from cio_jax.joint import coupling, regression
from cio_jax.joint import gains as gains_lib
from cio_jax.joint import policy as policy_lib
from cio_jax.joint import segments as segments_lib
from cio_jax.joint.state import OuterConfig, OuterMetrics, Setup, TrainState, init_state, make_setup

__all__ = [  # the joint method's front door: its state types and the step
    "OuterConfig", "OuterMetrics", "PARAM_AXES", "SampleSource", "Setup", "TrainState", "compiled_outer_step",
    "coupling_weight", "factors", "fit_start", "gains", "gains_at", "init_state", "iteration_key", "linearize",
    "make_setup", "outer_step", "regress", "samples", "task_params", "trajectory_optimisation",
]


class SampleSource(Protocol):
    """A part that adds samples to every regression pass: clean (s, a) [K·N·T] of K
    copies of the N tasks, in the core's task order (they get the same ε and gains).
    `factors` [N]: Cholesky factors of JᵀJ at x."""

    def __call__(self, setup: Setup, x, params, factors, key) -> regression.Samples: ...


# vmap axes of `task_params`'s result: per task except the shared policy and scalars
PARAM_AXES = coupling.CouplingParams(cost=CostParams(0, None, None), ptask=0, policy=None, noise=0,
                                      gains=0, reference=0, alpha=None, eta=None)


def task_params(setup: Setup, state: TrainState, key, alpha) -> coupling.CouplingParams:
    """Per-task `CouplingParams` [N] (policy shared) for this outer step, with ε drawn from `key`."""
    cfg, ch = setup.config, setup.ch
    ds, _ = setup.sizes
    n = state.mu.shape[0]
    dtype = state.mu.dtype
    tasks, ptask = segments_lib.initial_states(ch, setup.segments, state.x, cfg.n_memory, dtype)
    noise = cfg.sensor_noise * jax.random.normal(key, (n, cfg.horizon, ds), dtype)
    lm_iteration = state.iteration * cfg.to_iterations
    ramp = 0 if cfg.family_stages else cfg.continuation_ramp  # the family did the continuation at its root
    scale = jnp.asarray(problem_lib.continuation(lm_iteration, cfg.continuation_start, ramp), dtype)
    return coupling.CouplingParams(
        cost=CostParams(tasks, setup.weights, scale), ptask=ptask, policy=state.policy, noise=noise,
        gains=state.gains if cfg.use_gains else jnp.zeros_like(state.gains),
        reference=state.x, alpha=jnp.asarray(alpha, dtype), eta=jnp.asarray(cfg.eta, dtype))


def fit_start(config: OuterConfig) -> int:
    """The first outer step that computes gains and regresses."""
    return 0 if config.fit_warmup is None else max(config.warmup - config.fit_warmup, 0)


def coupling_weight(setup: Setup, iteration) -> jax.Array:
    """α of outer step `iteration`: 0 in the warm-up (and throughout for no_joint), then α."""
    coupled = (iteration >= setup.config.warmup) & setup.config.joint
    return jnp.where(coupled, jnp.asarray(setup.config.alpha), 0.0)


def _working_set(setup: Setup) -> int:
    """One task's bytes in the batched stages: they run in chunks sized by it (`devices.task_chunk`)."""
    return solver.task_working_set(setup.problem)


def trajectory_optimisation(setup: Setup, x, mu, params, lin=None) -> solver.SolverState:
    """`to_iterations` LM iterations of every task (vmapped); the first one from `lin`
    (the linearisations at x) when given."""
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
        st, _ = jax.lax.scan(lambda s, _: (solver.iterate(prob, s, p), None), st, None, length=n)
        return st

    batched = devices.over_tasks(one, in_axes=(0, 0, PARAM_AXES, 0), working_set=_working_set(setup))
    return batched(x, mu, params, lin)  # lin None: an empty pytree


def linearize(setup: Setup, x, params) -> solver.Linearization:
    """Every task's linearisation at x (vmapped)."""
    return devices.over_tasks(lambda xi, p: solver.linearize(setup.problem, xi, p), in_axes=(0, PARAM_AXES),
                              working_set=_working_set(setup))(x, params)


def factors(setup: Setup, x, params, lin=None):
    """Cholesky factors of every task's JᵀJ at x (`lin`: the linearisations at x, or None)."""
    return devices.over_tasks(lambda xi, p, li: solver.hessian_factor(setup.problem, xi, p, lin=li),
                              in_axes=(0, PARAM_AXES, 0), working_set=_working_set(setup))(x, params, lin)


def gains(setup: Setup, state: TrainState, x, params, factors_at_x) -> jax.Array:
    """a_s [N, T, da, ds] at x (every `gains_every` fitted steps; the previous ones
    otherwise); `factors_at_x()` gives `factors` at x, called only where gains are computed."""
    cfg = setup.config
    if not cfg.use_gains:
        return jnp.zeros_like(state.gains)
    task_gains = lambda xi, p, f: gains_lib.feedback_gains(setup.problem, setup.ch, xi, p, f, cfg.lam)  # noqa: E731
    compute = lambda: devices.over_tasks(task_gains, in_axes=(0, PARAM_AXES, 0),
                                          working_set=_working_set(setup))(x, params, factors_at_x())  # noqa: E731
    if cfg.gains_every == 1:
        return compute()
    # a real branch (the predicate is one scalar): the skipped steps cost nothing
    return jax.lax.cond((state.iteration - fit_start(cfg)) % cfg.gains_every == 0, compute, lambda: state.gains)


def gains_at(setup: Setup, state: TrainState, lam) -> jax.Array:
    """The feedback gains [N, T, da, ds] of a run's current trajectories at any λ
    (diagnostics: `benchmarks/gain_response.py`, `feedback_replay.py`)."""
    params = task_params(setup, state, jax.random.PRNGKey(0), setup.config.alpha)
    f = factors(setup, state.x, params)
    return jax.vmap(lambda xi, p, fi: gains_lib.feedback_gains(setup.problem, setup.ch, xi, p, fi, lam),
                    in_axes=(0, PARAM_AXES, 0))(state.x, params, f)


def samples(setup: Setup, x, params) -> regression.Samples:
    """The clean samples (s, a) [N·T, ds / da] of the trajectories x."""
    s, a = jax.vmap(lambda xi, p: coupling.state_action(setup.ch, xi, p), in_axes=(0, PARAM_AXES))(x, params)
    return regression.Samples(s.reshape(-1, s.shape[-1]), a.reshape(-1, a.shape[-1]))


def regress(setup: Setup, state: TrainState, clean: regression.Samples, params, gains_now, key,
            extra: regression.Samples | None = None) -> regression.PassResult:
    """One regression pass on the noisy samples of `clean` and of `extra` (K copies of the
    same tasks' samples, stacked: the sample sources'), all with the same ε and gains."""
    cfg = setup.config
    s, a = clean
    noise = params.noise.reshape(s.shape)
    g = gains_now.reshape(-1, *gains_now.shape[-2:])
    if extra is not None:
        copies = 1 + extra.inputs.shape[0] // s.shape[0]
        s, a = jnp.concatenate([s, extra.inputs]), jnp.concatenate([a, extra.targets])
        noise, g = jnp.concatenate([noise] * copies), jnp.concatenate([g] * copies)
    track = state.iteration < jnp.maximum(cfg.warmup, 1)
    fresh = policy_lib.normalizer(s, a, cfg.policy.std_floor, state.policy.norm.a_mean.dtype)
    norm = jax.tree.map(lambda f, o: jnp.where(track, f, o), fresh, state.policy.norm)
    pol = policy_lib.Policy(net=state.policy.net, norm=norm)
    noisy = regression.noisy_samples(s, a, noise, g)
    return regression.regression_pass(cfg.policy, cfg.regression, pol, state.opt_state, noisy, key,
                                      cfg.alpha, cfg.eta)


def _fit(setup: Setup, state: TrainState, x, params, lin, key):
    """Gains and one regression pass at x, or (with `fit_warmup`, early in the warm-up)
    neither: (gains, PassResult, clean samples of x, fitted)."""
    clean = samples(setup, x, params)

    def run():
        if not setup.sample_sources:
            g = gains(setup, state, x, params, lambda: factors(setup, x, params, lin))
            return g, regress(setup, state, clean, params, g, key)
        k_reg, *k_sources = jax.random.split(key, 1 + len(setup.sample_sources))
        # one linearisation at x serves the gains and every source
        f = factors(setup, x, params, linearize(setup, x, params) if lin is None else lin)
        g = gains(setup, state, x, params, lambda: f)
        drawn = [source(setup, x, params, f, k) for source, k in zip(setup.sample_sources, k_sources)]
        extra = regression.Samples(*(jnp.concatenate(parts) for parts in zip(*drawn)))
        return g, regress(setup, state, clean, params, g, k_reg, extra)

    if setup.config.fit_warmup is None:
        return (*run(), clean, jnp.asarray(True))
    fitted = state.iteration >= fit_start(setup.config)
    skip = lambda: (state.gains, regression.PassResult(state.policy, state.opt_state,  # noqa: E731
                                                       jnp.zeros((), state.mu.dtype)))
    return (*jax.lax.cond(fitted, run, skip), clean, fitted)


def outer_step(setup: Setup, state: TrainState, key) -> tuple[TrainState, OuterMetrics]:
    """One outer iteration (pure; jit with `compiled_outer_step`)."""
    cfg, prob = setup.config, setup.problem
    k_noise, k_reg = jax.random.split(key)
    alpha = coupling_weight(setup, state.iteration)
    params = task_params(setup, state, k_noise, alpha)

    if cfg.order == "simultaneous":  # gains and regression at X̄, TO against θ̄
        lin = linearize(setup, state.x, params)
        new_gains, reg, clean, fitted = _fit(setup, state, state.x, params, lin, k_reg)
        st = trajectory_optimisation(setup, state.x, state.mu, params, lin)
    else:  # sequential: TO, then gains and regression at the new trajectories
        st = trajectory_optimisation(setup, state.x, state.mu, params)
        new_gains, reg, clean, fitted = _fit(setup, state, st.x, params, None, k_reg)

    terms = jax.vmap(lambda xi, p: solver.term_costs(prob, xi, p), in_axes=(0, PARAM_AXES))(st.x, params)
    coupling_cost = sum(terms[k] for k in ("policy", "policy_start") if k in terms)
    extra = coupling_cost + terms["proximal"] + terms.get("initial_memory", 0.0)
    new_state = TrainState(iteration=state.iteration + 1, policy=reg.policy, opt_state=reg.opt_state,
                           x=st.x, mu=st.mu, gains=new_gains)
    metrics = OuterMetrics(
        iteration=state.iteration, cost=st.cost, cio_cost=st.cost - extra, coupling_cost=coupling_cost,
        train_error=regression.error(cfg.policy, reg.policy, clean), regression_loss=reg.loss,
        gain_norm=jnp.sqrt(jnp.mean(new_gains**2)), alpha=alpha, fitted=fitted)
    return new_state, metrics


def compiled_outer_step(setup: Setup):
    """jit(outer_step) for this setup: (state, key) → (state, metrics), its arguments
    placed on all devices (`devices.on_mesh`). Donates nothing, so a caller may keep the
    previous state (checkpoints)."""
    return devices.on_mesh(jax.jit(lambda state, key: outer_step(setup, state, key)))


def iteration_key(seed: int, iteration: int):
    """The key of outer step `iteration`: a run resumed at any step draws the same noise."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), iteration)
