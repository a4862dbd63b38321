"""Config → library objects, for the CLI and for anything that reopens a run.

    compose(name, overrides)        the Hydra config of cio-<name> (optimize | train | eval), as the CLI composes it
    build_weights(overrides)        CostWeights from a `weights:` mapping
    character_spec(cfg)             the CharacterSpec of `character`, with the spec fields the config overrides
    build_setup(cfg)                (outer.Setup, ExecConfig) of a training config
    imitation_config(cfg)           the ImitationConfig of a training config (its last phase)
    load_run(checkpoint, execution) (config, setup, ExecConfig, TrainState, meta) of a saved run

`cfg` is a training config as composed by Hydra (`cio_jax.config.schema.TrainSettings`
plus the experiment's overrides) or any mapping with the same keys, such as the config a
checkpoint stores. Bad values raise `ConfigError`, whose message names the field and its
allowed values.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from omegaconf import DictConfig, OmegaConf

from cio_jax.checks import ConfigError


def compose(name: str, overrides=()) -> DictConfig:
    """The config cio-<name> would run with these command-line overrides (no run dir)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    from cio_jax.config import schema

    message = schema.removed_override(overrides)
    if message:
        raise ConfigError(message)
    schema.register()
    with initialize_config_module("cio_jax.experiments", version_base="1.3"):
        return hydra_compose(config_name=name, overrides=list(overrides))


def _plain(section) -> dict[str, Any]:
    if isinstance(section, DictConfig):
        return dict(OmegaConf.to_container(section, resolve=True))
    return dict(section or {})


def build_weights(overrides) -> CostWeights:  # noqa: F821
    from cio_jax.cio.costs import CostWeights

    overrides = _plain(overrides)
    known = {f.name for f in dataclasses.fields(CostWeights)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ConfigError(f"weights: unknown field(s) {unknown}; the weights are {sorted(known)}")
    try:
        return CostWeights(**{k: float(v) for k, v in overrides.items()}).validate()
    except (TypeError, ValueError) as e:
        raise ConfigError(str(e)) from None


def character_spec(cfg):
    """The `CharacterSpec` of `cfg.character` (one of ours or a spec file), with the spec
    field that a config may set at its top level replaced where given (not null):
    `start_pose` (cio-optimize, cio-train), checked by `load_character`. A run saved with
    the removed `policy_frame=body` is refused by name (its policy reads other inputs)."""
    from cio_jax.model.characters import spec_by_name

    frame = OmegaConf.select(cfg, "policy_frame", default=None)
    if frame not in (None, "goal"):
        raise ConfigError(f"policy_frame: {frame!r} was removed (measured worse: docs/experiments.md §30, §33); "
                          "only runs in the goal frame load")
    spec = spec_by_name(cfg.character)
    pose = OmegaConf.select(cfg, "start_pose", default=None)
    return spec if pose is None else dataclasses.replace(spec, start_pose=str(pose))


def build_setup(cfg):
    """The library objects of a training config: (outer.Setup, execute.ExecConfig)."""
    import jax

    from cio_jax.checks import at_least
    from cio_jax.execution import execute
    from cio_jax.experimental.goal_tangents import GoalTangents
    from cio_jax.joint import outer, policy, regression, segments
    from cio_jax.model.character import load_character

    cfg = cfg if isinstance(cfg, DictConfig) else OmegaConf.create(cfg)
    try:
        for name in ("n_trials", "outer_iterations", "horizon"):
            at_least(name, cfg[name], 1)
        at_least("n_branches", cfg.n_branches, 0)
        ch = load_character(character_spec(cfg), OmegaConf.select(cfg, "timestep", default=None))
        weights = build_weights(cfg.weights)
        ocfg = outer.OuterConfig(horizon=cfg.horizon, policy=policy.PolicyConfig(**_plain(cfg.policy)),
                                 regression=regression.RegressionConfig(**_plain(cfg.regression)),
                                 continuation_start=float(OmegaConf.select(cfg, "continuation.start", default=1.0)),
                                 continuation_ramp=int(OmegaConf.select(cfg, "continuation.ramp_iterations", default=0)),
                                 **_plain(cfg.outer))
        ecfg = execute.ExecConfig(**_plain(cfg.execution)).validate()
        sigma = float(OmegaConf.select(cfg, "experimental.goal_tangents", default=0.0) or 0.0)
        sources = (GoalTangents(sigma),) if sigma else ()
        segs = segments.make_segments(ch, jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 1), cfg.n_trials,
                                      cfg.n_branches, cfg.horizon, cfg.distance, cfg.max_heading_offset_deg)
        setup = outer.make_setup(ch, ocfg, segs, weights, sample_sources=sources)
    except (ValueError, TypeError, NotImplementedError) as e:
        raise ConfigError(str(e)) from None
    return setup, ecfg


def imitation_config(cfg):
    """The `imitation` section of a training config (defaults where a saved run has none)."""
    from cio_jax.execution.imitation import ImitationConfig

    cfg = cfg if isinstance(cfg, DictConfig) else OmegaConf.create(cfg)
    section = OmegaConf.select(cfg, "imitation", default=None)
    try:
        return ImitationConfig(**({} if section is None else _plain(section))).validate()
    except (ValueError, TypeError) as e:
        raise ConfigError(str(e)) from None


def load_run(checkpoint, execution: dict | None = None):
    """(training config, setup, execution config, TrainState, checkpoint meta) of a saved
    run: the setup rebuilt from the config stored in the checkpoint; `execution`
    overrides its execution settings."""
    import jax

    from cio_jax import devices
    from cio_jax.joint import checkpoint as checkpoint_lib
    from cio_jax.joint import outer

    meta = checkpoint_lib.load_metadata(checkpoint)
    cfg = OmegaConf.create(meta["config"])
    if execution is not None:
        given = {k: v for k, v in _plain(execution).items() if v is not None}
        cfg.execution = OmegaConf.merge(cfg.execution, given)
    setup, ecfg = build_setup(cfg)
    state, meta = checkpoint_lib.load(checkpoint, outer.init_state(setup, jax.random.PRNGKey(0)))
    return cfg, setup, ecfg, devices.place(state), meta
