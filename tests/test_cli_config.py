"""Config errors of the training CLI name the field and the allowed values (no XLA
tracebacks): Hydra's composed config → `cio_jax.cli.train.build_setup`."""

import pytest
from hydra import compose, initialize_config_dir

from cio_jax.cli.common import CONFIG_DIR
from cio_jax.cli.train import build_setup


def _cfg(*overrides):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name="train", overrides=list(overrides))


def test_defaults_compose():
    cfg = _cfg("experiment=swimmer", "ablation=no_gains")
    assert cfg.character == "swimmer" and cfg.outer.use_gains is False and cfg.ablation_name == "no_gains"
    assert _cfg("ablation=no_noise").policy.hidden_noise == 0.0
    assert _cfg("ablation=no_joint").outer.joint is False
    assert build_setup(_cfg("experiment=swimmer", "outer.fit_warmup=20"))[0].config.fit_warmup == 20
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        ev = compose(config_name="eval", overrides=["training_tasks=false", "reference_cache=null"])
    assert ev.training_tasks is False and ev.reference_cache is None


@pytest.mark.parametrize("override,message", [
    ("n_branches=-1", "n_branches must be an integer >= 0"),
    ("n_trials=0", "n_trials must be an integer >= 1"),
    ("policy.hidden=0", "policy.hidden: must be an integer >= 1"),
    ("outer.lam=0", "lam: must be > 0"),
    ("outer.alpha=-1", "alpha: must be >= 0"),
    ("regression.batch_size=0", "regression.batch_size"),
    ("regression.epochs=0", "regression.epochs"),
    ("weights.scuff=-1", "weights.scuff: must be a number >= 0"),
    ("+weights.wings=1", "weights: unknown field(s) ['wings']"),
    ("execution.iterations=0", "execution.iterations"),
    ("outer.gains_every=0", "gains_every: must be an integer >= 1"),
    ("policy_frame=wing", "policy_frame: must be 'goal' or 'body'"),
    ("outer.mirror=[w]", "mirror: unknown plane 'w'"),
    ("outer.policy_branch_steps=-1", "policy_branch_steps: must be an integer >= 0"),
    ("outer.fit_warmup=0", "fit_warmup: must be null"),
    ("outer.alpha_ramp_start=2", "alpha_ramp_start: must be in (0, 1]"),
    ("outer.mirror=[x]", "geom 'nose' has no mirror partner"),
])
def test_bad_values_are_named(override, message):
    cfg = _cfg("experiment=swimmer", override)
    with pytest.raises(SystemExit, match="config error") as err:
        build_setup(cfg)
    assert message in str(err.value)


def test_every_weight_is_overridable():
    """experiments/weights/default.yaml lists every CostWeights field at its default, so
    `weights.<name>=<value>` works for any of them (cio-optimize and cio-train)."""
    import dataclasses

    from cio_jax.costs import CostWeights

    cfg = _cfg("experiment=swimmer")
    for f in dataclasses.fields(CostWeights):
        if f.name not in ("height", "upright", "acceleration"):  # the swimmer's own values
            assert cfg.weights[f.name] == f.default, f.name
    assert cfg.weights.height == 0.0
    assert _cfg("experiment=biped", "weights.scuff=100").weights.scuff == 100.0
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        opt = compose(config_name="optimize", overrides=["weights.torque=0.5"])
    assert opt.weights.torque == 0.5 and opt.weights.flight == 1e4


def test_policy_frame_override():
    setup, _ = build_setup(_cfg("experiment=swimmer", "policy_frame=goal"))
    assert setup.ch.spec.policy_frame == "goal"
    assert build_setup(_cfg("experiment=swimmer", "policy_frame=body"))[0].ch.spec.policy_frame == "body"
    with pytest.raises(SystemExit, match="'body' needs goal_space='3d'"):
        build_setup(_cfg("experiment=biped", "policy_frame=body"))


def test_mirror_override():
    setup, _ = build_setup(_cfg("experiment=swimmer", "outer.mirror=[y,z]"))
    assert setup.config.mirror == ("y", "z") and len(setup.mirrors) == 3
    assert build_setup(_cfg("experiment=swimmer", "outer.mirror=[]"))[0].mirrors == ()
    with pytest.raises(SystemExit, match="only plane 'y'"):
        build_setup(_cfg("experiment=biped", "outer.mirror=[z]"))
