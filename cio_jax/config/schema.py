"""The settings of the three CLIs as dataclasses, registered with Hydra's ConfigStore.

This is the one place the CLI's defaults live. Sections that configure a library object
are built from that object's own dataclass (`settings_of`): `weights` from
`cio.costs.CostWeights`, `policy` from `PolicyConfig`, `regression` from
`RegressionConfig`, `execution` from `ExecConfig`, `imitation` from `ImitationConfig`, `outer` from `OuterConfig` (less the
fields set at the top level: horizon, continuation, policy, regression), so a default
changed there changes here. Hydra needs mutable nodes and the library's dataclasses are
frozen, hence the generated copies. Struct mode: an unknown key is an error.

The YAML files in `experiments/` (installed as `cio_jax.experiments`) only override these:
`experiment/<character>.yaml`, `training/<character>.yaml`, `ablation/<name>.yaml`.
"""

from __future__ import annotations

import dataclasses
import pathlib
import types
import typing
from typing import Any, Dict, Optional

from hydra.core.config_store import ConfigStore

from cio_jax.cio.costs import CostWeights
from cio_jax.config.runtime import CLI_CACHE
from cio_jax.execution.execute import ExecConfig
from cio_jax.execution.imitation import ImitationConfig
from cio_jax.joint.policy import PolicyConfig
from cio_jax.joint.regression import RegressionConfig
from cio_jax.joint.state import OuterConfig

# set at the top level of the training config, not under `outer`
OUTER_TOP_LEVEL = ("horizon", "continuation_start", "continuation_ramp", "policy", "regression")

# overrides that left the training step (measured no benefit: docs/experiments.md)
REMOVED = {
    **{f"outer.{k}": "removed (measured no benefit; docs/experiments.md)" for k in (
        "mirror", "alpha_ramp", "alpha_ramp_start", "policy_branch_steps", "goal_sweep", "goal_sweep_start",
        "replay", "causal_gains", "goal_tangent_draws", "goal_tangent_derivative", "noise_units")},
    **{f"experimental.{k}": "removed (no benefit measured; docs/experiments.md §20)" for k in (
        "replanned_branches", "replanned_iterations")},
    "outer.goal_tangents": "moved to experimental.goal_tangents=<sigma m>",
    "policy_frame": "removed: the body frame measured worse (docs/experiments.md §30, §33); the policy's "
                    "axes are the goal's",
}


def _omegaconf_type(t):
    """`X | None` as Optional[X] (what OmegaConf reads)."""
    if isinstance(t, types.UnionType) or typing.get_origin(t) is typing.Union:
        args = [a for a in typing.get_args(t) if a is not type(None)]
        return Optional[args[0]] if len(args) == 1 else Any
    return t


def settings_of(cls, exclude: tuple[str, ...] = (), name: str | None = None):
    """A mutable dataclass with the fields and defaults of the dataclass `cls`."""
    hints = typing.get_type_hints(cls)
    fields = [(f.name, _omegaconf_type(hints[f.name]), dataclasses.field(default=f.default))
              for f in dataclasses.fields(cls) if f.name not in exclude]
    return dataclasses.make_dataclass(name or f"{cls.__name__}Settings", fields)


def overrides_of(cls, name: str):
    """A mutable dataclass with the fields of `cls`, each Optional and None by default: the
    settings a CLI may override on a saved run (None: keep the run's value)."""
    hints = typing.get_type_hints(cls)
    fields = [(f.name, Optional[_omegaconf_type(hints[f.name])], dataclasses.field(default=None))
              for f in dataclasses.fields(cls)]
    return dataclasses.make_dataclass(name, fields)


WeightsSettings = settings_of(CostWeights, name="WeightsSettings")
PolicySettings = settings_of(PolicyConfig, name="PolicySettings")
RegressionSettings = settings_of(RegressionConfig, name="RegressionSettings")
ExecutionSettings = settings_of(ExecConfig, name="ExecutionSettings")
ExecutionOverrides = overrides_of(ExecConfig, name="ExecutionOverrides")
OuterSettings = settings_of(OuterConfig, exclude=OUTER_TOP_LEVEL, name="OuterSettings")
ImitationSettings = settings_of(ImitationConfig, name="ImitationSettings")


@dataclasses.dataclass
class ContinuationSettings:
    """Physics scale ramp of CIO: from `start` to 1, geometrically, over `ramp_iterations` LM iterations."""

    start: float = OuterConfig.continuation_start
    ramp_iterations: int = OuterConfig.continuation_ramp


@dataclasses.dataclass
class ExperimentalSettings:
    """Parts of `cio_jax.experimental` (not the paper's)."""

    goal_tangents: float = 0.0  # σ_g > 0 (m): also learn every task moved to a random nearby goal; 0 = off


@dataclasses.dataclass
class OptimizeRender:
    n_tasks: int = 4  # tasks tiled into the video (0: none)
    format: str = "gif"  # gif | mp4
    width: int = 320
    height: int = 240


@dataclasses.dataclass
class OptimizeSettings:
    """cio-optimize: batched contact-invariant trajectory optimisation."""

    character: str = "biped"  # one of ours, or path/to/spec.yaml (cio_jax/model/characters/__init__.py)
    timestep: Optional[float] = None  # Δt (s) of the optimisation; null: the character spec's (50 ms)
    start_pose: Optional[str] = None  # reference | stand (the stance nearest it, model/standing.py); null: the spec's
    seed: int = 0
    n_tasks: int = 16
    horizon: int = OuterConfig.horizon  # T steps of the model timestep (50 ms)
    distance: float = 1.0  # m from the start to each goal
    max_heading_offset_deg: float = 45.0
    iterations: int = 150  # Levenberg–Marquardt iterations (all tasks in one vmap)
    restarts: int = 1  # rounds of restarting the tasks that fail `criteria` from the nearest passing one (cio/restarts.py; 0: off)
    restart_iterations: int = 150  # LM iterations of each restart round (full physics)
    mu0: float = OuterConfig.mu0  # initial Levenberg damping
    log_every: int = 10
    weights: WeightsSettings = dataclasses.field(default_factory=WeightsSettings)
    criteria: Dict[str, Any] = dataclasses.field(default_factory=dict)
    continuation: ContinuationSettings = dataclasses.field(default_factory=ContinuationSettings)
    render: OptimizeRender = dataclasses.field(default_factory=OptimizeRender)
    x64: bool = True  # float64 (recommended: the problems are stiff)
    compilation_cache: Optional[str] = CLI_CACHE
    export: bool = True  # keep the traced program beside the compilation cache: a warm start skips tracing (cio_jax/exported.py)


@dataclasses.dataclass
class TrainSettings:
    """cio-train: the joint method (trajectory optimisation + regression)."""

    character: str = "biped"  # one of ours, or path/to/spec.yaml
    timestep: Optional[float] = None  # Δt (s) of the optimisation and execution; null: the spec's (50 ms)
    ablation_name: str = "full"
    seed: int = 0
    start_pose: Optional[str] = None  # reference | stand (the stance nearest it, model/standing.py); null: the spec's
    horizon: int = OuterConfig.horizon
    distance: float = 1.0
    max_heading_offset_deg: float = 45.0
    n_trials: int = 8  # trials from the reference pose ...
    n_branches: int = 3  # ... each with this many branched segments: N = n_trials (1 + n_branches)
    outer_iterations: int = 300
    iterations: int = 150  # the experiment's CIO iterations (cio-eval's references)
    weights: WeightsSettings = dataclasses.field(default_factory=WeightsSettings)
    criteria: Dict[str, Any] = dataclasses.field(default_factory=dict)
    continuation: ContinuationSettings = dataclasses.field(default_factory=ContinuationSettings)
    outer: OuterSettings = dataclasses.field(default_factory=OuterSettings)
    policy: PolicySettings = dataclasses.field(default_factory=PolicySettings)
    regression: RegressionSettings = dataclasses.field(default_factory=RegressionSettings)
    execution: ExecutionSettings = dataclasses.field(default_factory=ExecutionSettings)
    # the last phase: the policy fitted to re-planning's executions (execution/imitation.py)
    imitation: ImitationSettings = dataclasses.field(default_factory=ImitationSettings)
    experimental: ExperimentalSettings = dataclasses.field(default_factory=ExperimentalSettings)
    checkpoint_every: int = 25  # also keeps checkpoints/iter_XXXXXX.msgpack (cio-eval's test-error curve)
    log_every: int = 1
    resume: bool = False  # continue <run dir>/checkpoint.msgpack (same seed: same result)
    x64: bool = True
    compilation_cache: Optional[str] = CLI_CACHE


@dataclasses.dataclass
class EvalRender:
    n_rollouts: int = 4
    format: str = "gif"
    width: int = 320
    height: int = 240


@dataclasses.dataclass
class EvalSettings:
    """cio-eval: held-out test rollouts of a trained policy."""

    checkpoint: Optional[str] = None
    seed: int = 1  # test cases are drawn from this seed (never the training draws)
    n_rollouts: int = 50
    steps: Optional[int] = None  # control steps per rollout (null: 2.5 × horizon)
    switch_step: Optional[int] = None  # the goal jumps here (null: at the horizon)
    success_radius: float = 0.2
    fall_ratio: float = 0.7
    joint_noise: float = 0.02
    n_reference: int = 16
    reference_iterations: Optional[int] = None  # null: the experiment's CIO `iterations`
    reference_cache: Optional[str] = "~/.cache/cio_jax/references"
    training_tasks: bool = True
    curve_checkpoints: int = 6
    # overrides of the training run's execution settings (null: the run's), e.g. execution.mode=mujoco
    execution: ExecutionOverrides = dataclasses.field(default_factory=ExecutionOverrides)
    render: EvalRender = dataclasses.field(default_factory=EvalRender)
    x64: bool = True
    compilation_cache: Optional[str] = CLI_CACHE


@dataclasses.dataclass
class PlayRender:
    format: str = "mp4"  # scripted mode's video: mp4 or gif
    width: int = 640
    height: int = 480


@dataclasses.dataclass
class PlaySettings:
    """cio-play: a trained policy steered live (viewer) or along a scripted goal path."""

    checkpoint: Optional[str] = None
    goals: Optional[str] = None  # a goals YAML file: scripted and headless; null: the viewer
    duration: Optional[float] = None  # s of simulated time (null: the goals file's; viewer: until closed)
    realtime: bool = True  # viewer: pace one control step per Δt of wall clock
    fall_ratio: float = 0.7
    screenshot: Optional[str] = None  # viewer: PNG of the X display at the end (e.g. under Xvfb)
    execution: ExecutionOverrides = dataclasses.field(default_factory=ExecutionOverrides)
    render: PlayRender = dataclasses.field(default_factory=PlayRender)
    x64: bool = True
    compilation_cache: Optional[str] = CLI_CACHE


SCHEMAS = {"optimize": OptimizeSettings, "train": TrainSettings, "eval": EvalSettings, "play": PlaySettings}


def register() -> None:
    """Store the schemas as `<name>_schema` (the YAML primary configs list them first), and
    the `character_name` resolver the run dirs use (a spec file's stem)."""
    from omegaconf import OmegaConf

    from cio_jax.model.characters import is_spec_file

    OmegaConf.register_new_resolver(
        "character_name", lambda c: pathlib.Path(str(c)).stem if is_spec_file(str(c)) else str(c), replace=True)
    cs = ConfigStore.instance()
    for name, node in SCHEMAS.items():
        cs.store(name=f"{name}_schema", node=node)


def with_kind_experiment(overrides: list[str]) -> list[str]:
    """`character=<spec.yaml>` without `experiment=`: add `experiment=<the kind's>` (walker:
    biped, swimmer: swimmer), so the kind picks the weights and criteria; overrides given
    on the command line still win. An explicit `experiment=` is kept."""
    from cio_jax.model.characters import KINDS, is_spec_file, spec_kind

    given = {o.split("=", 1)[0].lstrip("+~"): o.split("=", 1)[1] for o in overrides if "=" in o}
    if "experiment" in given or not is_spec_file(given.get("character", "")):
        return list(overrides)
    return [f"experiment={KINDS[spec_kind(given['character'])]}", *overrides]


def removed_override(overrides) -> str | None:
    """The message for the first override that names a removed setting, or None."""
    for o in overrides:
        key = o.split("=", 1)[0].lstrip("+~")
        if key in REMOVED:
            return f"{key}: {REMOVED[key]}"
    return None
