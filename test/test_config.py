"""The training config tree: the ``model`` section, YAML merging, saved configs."""

import dataclasses

import pytest
import yaml

from intent_decision.features.spectral import SpectralConfig
from intent_decision.learning.config import (
    JointPPOConfig,
    dump_config,
    load_config,
    merge_config,
)
from intent_decision.models.networks import ModelConfig
from intent_decision.scenarios import SCENARIOS

#: The default spectral features of a run (``model.spectral``, less ``dt``).
SPECTRAL_DEFAULTS = {
    "horizon": 16,
    "n_fft": 8,
    "hop_length": 2,
    "window": "hann",
    "position_scale": 50.0,
    "velocity_scale": 20.0,
}
#: The default network widths of a run (``model``).
ARCHITECTURE_DEFAULTS = {
    "d_model": 32,
    "n_heads": 4,
    "intention_dim": 16,
    "pred_hidden": 128,
    "policy_hidden": 64,
    "policy_heads": 4,
}

#: The defaults of a training run before the architecture moved into ``model``: the
#: flat form (as the shipped checkpoints keep it in ``training["config"]``).
FLAT_DEFAULTS = {
    "scenario": "straight_road",
    "method": "ours",
    "total_timesteps": 200_000,
    "seed": 0,
    "torch_threads": 1,
    "n_envs": 2,
    "n_steps": 1024,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "learning_rate": 5e-4,
    "batch_size": 64,
    "n_epochs": 10,
    "clip_coef": 0.2,
    "ent_coef": 0.0,
    "vf_coef": 0.5,
    "max_grad_norm": 0.5,
    "norm_adv": True,
    "target_kl": None,
    "pred_lr": 5e-4,
    "pred_max_svs": 256,
    "pred_subprocess": True,
    "env_layout": "collectors",
    **SPECTRAL_DEFAULTS,
    **ARCHITECTURE_DEFAULTS,
    "decision_period": 1,
    "residual_cv": False,
    "plan_features": False,
    "plan_keep_clear": False,
    "plan_predictions": "both",
    "reward": {},
    "init_checkpoint": None,
    "decode_at_inference": False,
    "checkpoint_every": 10,
    "progress_bar": True,
}


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
@pytest.mark.parametrize("method", ["ours", "ppo_ablation"])
def test_a_default_run_builds_the_model_config_of_before(scenario, method):
    sc = SCENARIOS[scenario]
    n_svs, dt = sc.n_svs, 1.0 / sc.policy_frequency
    got = JointPPOConfig(scenario=scenario, method=method).model_config(n_svs, dt)
    want = ModelConfig(
        n_svs=n_svs,
        spectral=SpectralConfig(**SPECTRAL_DEFAULTS, dt=dt),
        **ARCHITECTURE_DEFAULTS,
        use_intentions=method == "ours",
        decision_period=1,
        residual_cv=False,
        plan_features=False,
    )
    assert got == want
    assert got.to_dict() == {  # the checkpoint format of the model config
        "n_svs": n_svs,
        "spectral": {**SPECTRAL_DEFAULTS, "dt": dt},
        **ARCHITECTURE_DEFAULTS,
        "use_intentions": method == "ours",
        "decision_period": 1,
        "residual_cv": False,
        "plan_features": False,
        "plan_keep_clear": False,
        "plan_predictions": "both",
    }


def test_the_defaults_of_before_in_the_nested_layout():
    cfg = JointPPOConfig()
    assert JointPPOConfig.from_dict(FLAT_DEFAULTS) == cfg
    data = cfg.to_dict()
    model = data.pop("model")
    spectral = model.pop("spectral")
    flat = {**data, **model, **spectral}
    assert flat == FLAT_DEFAULTS
    assert list(data) == [k for k in FLAT_DEFAULTS if k in data]  # the order of before
    assert load_config("config/train_default.yaml") == cfg


def test_yaml_model_section_merges_key_by_key(tmp_path):
    path = tmp_path / "a.yaml"
    path.write_text("n_steps: 256\nmodel:\n  d_model: 16\n  n_heads: 2\n  spectral: {n_fft: 4}\n")
    cfg = load_config(path, {"model": {"policy_hidden": 32}, "model.spectral.hop_length": 1})
    default = JointPPOConfig().model
    assert cfg.n_steps == 256
    assert cfg.model == dataclasses.replace(
        default,
        d_model=16,
        n_heads=2,
        policy_hidden=32,
        spectral=dataclasses.replace(default.spectral, n_fft=4, hop_length=1),
    )
    # overrides over the file, a later key over an earlier one
    again = merge_config(cfg, {"model.d_model": 8, "model": {"n_heads": 1}})
    assert (again.model.d_model, again.model.n_heads, again.model.policy_hidden) == (8, 1, 32)
    for plan in ("model: {plan_features: true}", "model:\n  plan_features: true"):
        (tmp_path / "p.yaml").write_text(plan + "\n")
        assert load_config(tmp_path / "p.yaml").model.plan_features
    assert JointPPOConfig(model={"decision_period": 5}).model.decision_period == 5
    assert JointPPOConfig(model=ModelConfig(d_model=16)).model.d_model == 16


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("model:\n  spectral:\n    hop: 3\n", "a.yaml: unknown config key(s): model.spectral.hop"),
        ("model: {d_modle: 3}\n", "a.yaml: unknown config key(s): model.d_modle"),
        ("n_epoch: 3\n", "a.yaml: unknown config key(s): n_epoch"),
        ("plan_features: true\n", "plan_features (the field is model.plan_features)"),
        ("model: {horizon: 8}\n", "model.horizon (the field is model.spectral.horizon)"),
        ("model: {n_svs: 4}\n", "a.yaml: model.n_svs is not set in a training config"),
        ("model: {use_intentions: false}\n", "model.use_intentions is not set"),
        ("model: {spectral: {dt: 0.1}}\n", "model.spectral.dt is not set"),
        ("model: 5\n", "a.yaml: model must be a mapping of its fields"),
        ("model: {spectral: {hop_length: 8}}\n", "breaks invertibility"),
    ],
)
def test_yaml_errors_name_the_key_path(tmp_path, text, message):
    path = tmp_path / "a.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_config(path)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_model_fields_of_the_scenario_and_method_are_not_config_fields():
    with pytest.raises(ValueError, match=r"model\.n_svs is not set"):
        JointPPOConfig(model=ModelConfig(n_svs=5))
    with pytest.raises(ValueError, match=r"model\.n_svs is not set"):
        merge_config(JointPPOConfig(), {"model.n_svs": 5})
    with pytest.raises(ValueError, match="plan_predictions must be cv"):
        JointPPOConfig(method="ppo_ablation", model={"plan_features": True})
    alone = {"plan_features": True, "plan_predictions": "cv"}  # ppo_ablation_plan
    assert (
        not JointPPOConfig(method="ppo_ablation", model=alone).model_config(5, 0.1).use_intentions
    )
    cfg = JointPPOConfig(method="ppo_ablation")
    built = cfg.model_config(5, 0.1)
    assert (built.n_svs, built.use_intentions, built.spectral.dt) == (5, False, 0.1)
    assert "n_svs" not in cfg.to_dict()["model"]
    assert "use_intentions" not in cfg.to_dict()["model"]
    assert "dt" not in cfg.to_dict()["model"]["spectral"]


def test_dumped_config_loads_back(tmp_path):
    cfg = JointPPOConfig(
        seed=3,
        reward={"w_col": -20.0},
        model={"decision_period": 5, "residual_cv": True, "spectral": {"n_fft": 4}},
    )
    dump_config(cfg, tmp_path / "config.yaml")
    data = yaml.safe_load((tmp_path / "config.yaml").read_text())
    assert data["model"]["decision_period"] == 5 and data["model"]["spectral"]["n_fft"] == 4
    assert load_config(tmp_path / "config.yaml") == cfg
    assert JointPPOConfig.from_dict(cfg.to_dict()) == cfg


def test_saved_configs_of_both_forms():
    """``from_dict`` reads a saved ``training["config"]``: nested, or flat (earlier
    versions); keys no longer known are dropped."""
    flat = {**FLAT_DEFAULTS, "d_model": 16, "n_heads": 2, "n_fft": 4, "seed": 7, "old": 1}
    cfg = JointPPOConfig.from_dict(flat)
    assert (cfg.seed, cfg.model.d_model, cfg.model.n_heads, cfg.model.spectral.n_fft) == (
        7,
        16,
        2,
        4,
    )
    assert JointPPOConfig.from_dict(cfg.to_dict()) == cfg
    nested = {**cfg.to_dict(), "model": {**cfg.to_dict()["model"], "n_svs": 5, "gone": 1}}
    assert JointPPOConfig.from_dict(nested) == cfg
    assert JointPPOConfig.from_dict({}) == JointPPOConfig()


def test_method_registry_config_is_a_nested_section():
    from intent_decision.distributed.runs import RunSpec, joint_config

    spec = RunSpec("ours_plan", "straight_road", 1, 64, "/tmp/x", config={"model.d_model": 16})
    cfg = joint_config(spec)
    assert cfg.model.plan_features and cfg.model.d_model == 16 and cfg.method == "ours"
    spec = dataclasses.replace(spec, config={"model": {"d_model": 16}})
    assert joint_config(spec) == cfg
