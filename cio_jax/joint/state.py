"""The joint method's configuration, static set-up and state.

    OuterConfig   the outer step's settings (the paper's constants and the schedules)
    Setup         everything static of a run: character, config, the augmented problem,
                  the segments, the weights, and the parts plugged into the step
    TrainState    everything that changes between outer steps (a pytree of fixed shape)
    OuterMetrics  what one outer step reports

Shapes: N segments, S = T + 1 steps, ds / da sizes of the policy's s / a.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from cio_jax import solver
from cio_jax.checks import at_least, in_choices, in_interval, non_negative, positive
from cio_jax.cio import problem as problem_lib
from cio_jax.cio.costs import CostWeights
from cio_jax.joint import coupling, observation, regression
from cio_jax.joint import policy as policy_lib
from cio_jax.joint import segments as segments_lib
from cio_jax.joint.segments import Segments
from cio_jax.model.character import Character
from cio_jax.model.trajectory import Trajectory


@dataclasses.dataclass(frozen=True)
class OuterConfig:
    horizon: int = 40  # T steps of 50 ms per segment
    n_memory: int = 4  # recurrent memory units r
    to_iterations: int = 2  # LM iterations per outer step (METHOD: 1–10)
    warmup: int = 150  # outer steps of plain CIO before the coupling starts
    alpha: float = 10.0  # coupling weight α
    eta: float = 1e-2  # proximal weight η
    sensor_noise: float = 1e-2  # σ_ε
    lam: float = 1e2  # λ of the feedback gains
    joint: bool = True  # False: ablation no_joint (trajectories never see the policy)
    use_gains: bool = True  # False: ablation no_gains (a_s = 0)
    gains_every: int = 1  # recompute a_s every this many outer steps (reused in between)
    order: str = "sequential"  # "sequential" (TO, then gains + regression) or "simultaneous"
    fit_warmup: int | None = None  # gains + regression only in the last k warm-up steps (None: all)
    mu0: float = 1e-2  # initial LM damping
    continuation_start: float = 1.0  # physics scale at LM iteration 0 (cio-optimize's continuation)
    continuation_ramp: int = 0  # LM iterations (outer steps × to_iterations) to reach scale 1
    # > 0: X̄ starts as one family of S goal turns (cio-train calls joint/family.py's
    # family_trajectories after init_state; the outer steps then skip the continuation); 0: from rest
    family_stages: int = 0
    family_iterations: int = 50  # LM iterations of each of those turns
    policy: policy_lib.PolicyConfig = policy_lib.PolicyConfig()
    regression: regression.RegressionConfig = regression.RegressionConfig()

    def validate(self) -> OuterConfig:
        for name in ("horizon", "to_iterations", "gains_every", "family_iterations"):
            at_least(name, getattr(self, name), 1)
        for name in ("n_memory", "warmup", "continuation_ramp", "family_stages"):
            at_least(name, getattr(self, name), 0)
        in_interval("continuation_start", self.continuation_start, 0, 1)
        for name in ("alpha", "eta", "sensor_noise"):
            non_negative(name, getattr(self, name))
        positive("lam", self.lam)
        if self.fit_warmup is not None:
            at_least("fit_warmup", self.fit_warmup, 1, "null (fit in every warm-up step) or ")
        in_choices("order", self.order, ("sequential", "simultaneous"))
        self.policy.validate()
        self.regression.validate()
        return self


class TrainState(NamedTuple):
    iteration: jax.Array  # [] int32: outer steps done
    policy: policy_lib.Policy
    opt_state: optax.OptState
    x: Trajectory  # [N] current trajectories X̄
    mu: jax.Array  # [N] LM damping of each task
    gains: jax.Array  # [N, T, da, ds]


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
    """Everything static of a training run (hashable by identity).

    `sample_sources`: parts that add clean samples to every regression pass (see
    `outer.SampleSource`; e.g. `experimental.goal_tangents.GoalTangents`)."""

    ch: Character
    config: OuterConfig
    problem: solver.BandedLeastSquares  # augmented problem, terms on CouplingParams
    segments: Segments
    weights: CostWeights
    sample_sources: tuple[Any, ...] = ()

    @property
    def sizes(self) -> observation.Sizes:
        return observation.sizes(self.ch, self.config.n_memory)


def make_setup(ch: Character, config: OuterConfig, segments: Segments, weights: CostWeights = CostWeights(),
               *, sample_sources: tuple = ()) -> Setup:
    config.validate()
    weights.validate()
    base = problem_lib.make_problem(ch, config.horizon, config.n_memory)
    return Setup(ch, config, coupling.augmented_problem(base, ch, config.policy), segments, weights,
                 tuple(sample_sources))


def init_state(setup: Setup, key, dtype=jnp.float64) -> TrainState:
    cfg, ch = setup.config, setup.ch
    ds, da = setup.sizes
    n = setup.segments.parent.shape[0]
    tasks, _ = segments_lib.initial_states(ch, setup.segments, None, cfg.n_memory, dtype)
    x = problem_lib.initial_trajectories(ch, tasks, cfg.horizon, cfg.n_memory)
    pol = policy_lib.init(cfg.policy, key, ds, da)
    opt_state = regression.optimizer(cfg.regression).init(pol.net)
    return TrainState(
        iteration=jnp.zeros((), jnp.int32), policy=pol, opt_state=opt_state, x=x,
        mu=jnp.full((n,), cfg.mu0, dtype), gains=jnp.zeros((n, cfg.horizon, da, ds), dtype))
