"""Settings: the schema (cio_jax.config.schema) composes with the experiment YAMLs, and
config errors name the field and the allowed values (no XLA tracebacks): Hydra's composed
config → `cio_jax.config.build.build_setup`."""

import dataclasses

import pytest
from hydra import compose, initialize_config_module

from cio_jax.cio.costs import CostWeights
from cio_jax.config import schema
from cio_jax.config.build import ConfigError, build_setup, imitation_config
from cio_jax.execution.imitation import ImitationConfig
from cio_jax.joint.state import OuterConfig

schema.register()


def _cfg(*overrides, name="train"):
    with initialize_config_module("cio_jax.experiments", version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def test_defaults_compose():
    cfg = _cfg("experiment=swimmer", "ablation=no_gains")
    assert cfg.character == "swimmer" and cfg.outer.use_gains is False and cfg.ablation_name == "no_gains"
    assert _cfg("ablation=no_noise").policy.hidden_noise == 0.0
    assert _cfg("ablation=no_joint").outer.joint is False
    assert build_setup(_cfg("experiment=swimmer", "outer.fit_warmup=20"))[0].config.fit_warmup == 20
    assert build_setup(_cfg("experiment=swimmer", "outer.family_stages=12"))[0].config.family_stages == 12
    ev = _cfg("training_tasks=false", "reference_cache=null", name="eval")
    assert ev.training_tasks is False and ev.reference_cache is None


def test_schema_defaults_are_the_library_defaults():
    """The schema's sections are generated from the library's dataclasses: one place."""
    cfg = _cfg("experiment=swimmer", "training=swimmer")
    for f in dataclasses.fields(OuterConfig):
        if f.name not in schema.OUTER_TOP_LEVEL and f.name != "warmup":  # training/swimmer.yaml sets warmup
            assert cfg.outer[f.name] == f.default, f.name
    assert cfg.horizon == OuterConfig.horizon and cfg.continuation.start == OuterConfig.continuation_start


@pytest.mark.parametrize("override,message", [
    ("n_branches=-1", "n_branches: must be an integer >= 0"),
    ("n_trials=0", "n_trials: must be an integer >= 1"),
    ("policy.hidden=0", "policy.hidden: must be an integer >= 1"),
    ("outer.lam=0", "lam: must be a finite number > 0"),
    ("outer.alpha=-1", "alpha: must be a finite number >= 0"),
    ("outer.order=parallel", "order: must be 'sequential' or 'simultaneous'"),
    ("regression.batch_size=0", "regression.batch_size"),
    ("regression.epochs=0", "regression.epochs"),
    ("weights.scuff=-1", "weights.scuff: must be a finite number >= 0"),
    ("+weights.wings=1", "weights: unknown field(s) ['wings']"),
    ("execution.iterations=0", "execution.iterations"),
    ("outer.gains_every=0", "gains_every: must be an integer >= 1"),
    ("outer.fit_warmup=0", "fit_warmup: must be null"),
    ("outer.family_stages=-1", "family_stages: must be an integer >= 0"),
    ("outer.family_iterations=0", "family_iterations: must be an integer >= 1"),
    ("experimental.goal_tangents=-0.1", "experimental.goal_tangents: must be > 0"),
])
def test_bad_values_are_named(override, message):
    cfg = _cfg("experiment=swimmer", override)
    with pytest.raises(ConfigError) as err:
        build_setup(cfg)
    assert message in str(err.value)


def test_the_imitation_phase_per_character():
    """On for every character (the swimmer's and the biped's training configs, which the
    others inherit), off by the library's default."""
    assert imitation_config(_cfg("experiment=swimmer")).epochs == 3000
    assert imitation_config(_cfg("experiment=bird")).epochs == 3000
    assert imitation_config(_cfg("experiment=dog")).rounds == 3
    assert ImitationConfig.epochs == 0 and imitation_config(_cfg("experiment=swimmer", "imitation.epochs=0")).epochs == 0
    assert imitation_config({"seed": 0}) == ImitationConfig()  # a saved run from before the phase
    for override, message in (("imitation.iterations=0", "imitation.iterations: must be an integer >= 1"),
                              ("imitation.max_cost_ratio=0", "imitation.max_cost_ratio"),
                              ("imitation.kicked=-1", "imitation.kicked: must be an integer >= 0"),
                              ("imitation.kick=0", "imitation.kick: must be a finite number > 0"),
                              ("imitation.kick_sizes=0", "imitation.kick_sizes: must be an integer >= 1"),
                              ("imitation.sensor_noise=-0.01", "imitation.sensor_noise: must be a finite number >= 0"),
                              ("imitation.final_learning_rate=0", "imitation.final_learning_rate: must be")):
        with pytest.raises(ConfigError, match=message):
            imitation_config(_cfg("experiment=swimmer", override))


def test_unknown_and_mistyped_keys_are_refused_by_the_schema():
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException):
        _cfg("outer.bogus=1")
    with pytest.raises(ConfigCompositionException):
        _cfg("n_trials=abc")


def test_removed_options_say_where_they_went():
    assert "measured no benefit" in schema.removed_override(["experiment=swimmer", "outer.mirror=[y,z]"])
    assert "experimental.goal_tangents" in schema.removed_override(["outer.goal_tangents=0.1"])
    assert schema.removed_override(["outer.alpha=3"]) is None


def test_every_weight_is_overridable():
    cfg = _cfg("experiment=swimmer")
    for f in dataclasses.fields(CostWeights):
        if f.name not in ("height", "upright", "acceleration"):  # the swimmer's own values
            assert cfg.weights[f.name] == f.default, f.name
    assert cfg.weights.height == 0.0
    assert _cfg("experiment=biped", "weights.scuff=100").weights.scuff == 100.0
    opt = _cfg("weights.torque=0.5", name="optimize")
    assert opt.weights.torque == 0.5 and opt.weights.flight == 1e4


def test_the_removed_body_frame_is_refused_by_name():
    """`policy_frame=body` left (docs/experiments.md §33): the override says so, a run saved
    with it is refused by name, and one saved in the goal frame still builds."""
    from omegaconf import OmegaConf

    assert "body frame measured worse" in schema.removed_override(["policy_frame=body"])
    saved = OmegaConf.to_container(_cfg("experiment=swimmer"))
    with pytest.raises(ConfigError, match="policy_frame: 'body' was removed"):
        build_setup({**saved, "policy_frame": "body"})
    assert build_setup({**saved, "policy_frame": "goal"})[0].ch.name == "swimmer"


def test_goal_tangents_plug_in_as_a_sample_source():
    from cio_jax.experimental.goal_tangents import GoalTangents

    setup, _ = build_setup(_cfg("experiment=swimmer", "experimental.goal_tangents=0.15"))
    assert setup.sample_sources == (GoalTangents(0.15),)
    assert build_setup(_cfg("experiment=swimmer"))[0].sample_sources == ()


def test_an_explicit_cache_folder_beats_the_environment(tmp_path, monkeypatch):
    import jax

    from cio_jax.config import runtime

    monkeypatch.setenv(runtime.ENV_CACHE, str(tmp_path / "from_env"))
    assert runtime.cache_folder(str(tmp_path / "given")) == str(tmp_path / "given")
    assert runtime.cache_folder() == str(tmp_path / "from_env")
    assert runtime.cache_folder("off") is None
    # the CLI: compilation_cache=<dir> beats the variable; left out, the variable moves the default
    for name in ("optimize", "train", "eval", "play"):
        assert _cfg(name=name).compilation_cache == str(tmp_path / "from_env"), name
        assert _cfg(f"compilation_cache={tmp_path / 'given'}", name=name).compilation_cache == str(tmp_path / "given")
    monkeypatch.setenv(runtime.ENV_CACHE, "off")
    assert runtime.cache_folder() is None and runtime.cache_folder(str(tmp_path / "given")) == str(tmp_path / "given")
    assert _cfg(name="optimize").compilation_cache == "off"
    monkeypatch.delenv(runtime.ENV_CACHE)
    assert runtime.cache_folder() == runtime.os.path.expanduser(runtime.DEFAULT_CACHE)
    assert _cfg(name="optimize").compilation_cache == runtime.DEFAULT_CACHE
    # and JAX gets the explicit folder (the suite's own cache settings restored after)
    monkeypatch.setenv(runtime.ENV_CACHE, str(tmp_path / "from_env"))
    saved = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    try:
        assert runtime.enable_compilation_cache(str(tmp_path / "given")) == str(tmp_path / "given")
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "given") and (tmp_path / "given").is_dir()
        assert not (tmp_path / "from_env").exists()
    finally:
        jax.config.update("jax_compilation_cache_dir", saved[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", saved[1])
