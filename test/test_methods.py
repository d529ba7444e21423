"""The method registry (intent_decision/methods.py): one list every consumer derives from."""

from __future__ import annotations

import csv

import pytest

from intent_decision import methods
from intent_decision.distributed import plan
from intent_decision.distributed import reproduce as rp
from intent_decision.distributed.runs import RUN_METHODS, RunSpec, joint_config
from intent_decision.evaluation import tables
from intent_decision.learning import commands


def test_registry_is_consistent_and_consumers_derive_from_it():
    reg = methods.REGISTRY
    assert set(methods.TRAINED) | set(methods.DERIVED) == set(reg)
    for m in reg.values():
        assert m.family in methods.FAMILIES
        if m.family == "derived":
            assert reg[m.base].trained and m.policy_prefix
        if m.family == "joint":
            assert m.learner in ("ours", "ppo_ablation")
    assert RUN_METHODS == methods.TRAINED and rp.METHODS == methods.METHODS
    assert plan.SUFFIX["sb3_dqn"] == ".zip" and plan.SUFFIX["ours_plan"] == ".pt"
    with open(tables.default_paper_table()) as fh:
        paper_rows = {row["method"] for row in csv.DictReader(fh)}
    assert {m.paper_row for m in reg.values()} <= paper_rows
    with pytest.raises(ValueError, match=r"unknown method 'ours_x'.*ours_plan"):
        methods.get_method("ours_x")


def test_a_joint_method_trains_its_learner_with_its_config(tmp_path):
    spec = RunSpec("ours_plan", "intersection_v0", 1, 1000, str(tmp_path))
    cfg = joint_config(spec)
    assert cfg.method == "ours" and cfg.model.plan_features
    assert not joint_config(
        RunSpec("ours", "intersection_v0", 1, 1000, str(tmp_path))
    ).model.plan_features
    import argparse

    sub = argparse.ArgumentParser().add_subparsers()
    commands.register(sub)
    train = sub.choices["train"]
    choices = next(a for a in train._actions if a.dest == "method").choices
    assert tuple(choices) == methods.TRAINED


def test_teacher_fields_per_scenario():
    """A teacher field given per scenario takes the scenario's entry, else its default;
    ours_teacher's rounds hold about as many decisions on the straight road (about 120
    per teacher episode) as on the other scenarios (50 episodes)."""
    from intent_decision.learning.teacher import teacher_config

    teacher = methods.get_method("ours_teacher").teacher
    assert teacher_config(teacher, "intersection_v0").episodes_per_round == 50
    assert teacher_config(teacher, "roundabout").episodes_per_round == 50
    assert teacher_config(teacher, "straight_road").episodes_per_round == 20
    assert teacher_config(teacher, "straight_road").rounds == 4
    with pytest.raises(ValueError, match="no entry for roundabout and no default"):
        teacher_config({"episodes_per_round": {"straight_road": 8}}, "roundabout")


def _tiny_teacher(monkeypatch, method: str, epochs: int) -> None:
    """``method`` with a one-episode ``idle`` teacher (a fast warm start)."""
    import dataclasses

    teacher = {"teacher": "idle", "rounds": 1, "episodes_per_round": 1, "epochs": epochs}
    monkeypatch.setitem(
        methods.REGISTRY, method, dataclasses.replace(methods.REGISTRY[method], teacher=teacher)
    )


def test_a_method_with_a_teacher_trains_its_student_first(tmp_path, monkeypatch):
    """A method with a ``teacher`` warm-starts a student in the run dir, and PPO starts
    from it (``init_checkpoint``); a finished run collects nothing again."""
    from model_sizes import SMALL

    from intent_decision.distributed.runs import train_run
    from intent_decision.learning.teacher import TEACHER_NAME
    from intent_decision.models.checkpoint import load_checkpoint

    _tiny_teacher(monkeypatch, "ours_plan", epochs=40)
    run_dir = tmp_path / "run"
    spec = RunSpec(
        "ours_plan", "straight_road", 1, 8, str(run_dir), config={"model": SMALL, "n_steps": 8}
    )
    train_run(spec)
    student = load_checkpoint(run_dir / TEACHER_NAME, "straight_road")
    assert student.training["teacher"]["rounds"][0]["teacher/accuracy"] == 1.0
    assert student.model.config.plan_features
    cfg = joint_config(spec)
    assert cfg.init_checkpoint is None  # the spec's own config: the run sets it
    saved = (run_dir / "config.yaml").read_text()
    assert f"init_checkpoint: {run_dir / TEACHER_NAME}" in saved
    final = load_checkpoint(run_dir / "final.pt", "straight_road")
    assert final.model.config == student.model.config
    # a finished run is not trained again, its student not collected again
    mtime = (run_dir / TEACHER_NAME).stat().st_mtime_ns
    train_run(spec)
    assert (run_dir / TEACHER_NAME).stat().st_mtime_ns == mtime


def test_train_command_of_a_method_with_a_teacher(tmp_path, monkeypatch, capsys):
    """``intent-decision train --method ours_teacher`` into a run dir that does not exist
    yet: the student, then PPO from it; a bad --workers exits with one line."""
    import yaml
    from model_sizes import SMALL

    from intent_decision.cli import main
    from intent_decision.learning.teacher import TEACHER_NAME
    from intent_decision.models.checkpoint import load_checkpoint

    _tiny_teacher(monkeypatch, "ours_teacher", epochs=5)
    config = tmp_path / "small.yaml"
    config.write_text(yaml.safe_dump({"model": SMALL, "n_steps": 8, "progress_bar": False}))
    run_dir = tmp_path / "new" / "run"
    argv = ["train", "--method", "ours_teacher", "--scenario", "straight_road"]
    argv += ["--timesteps", "8", "--seed", "1", "--config", str(config)]
    assert main([*argv, "--run-dir", str(run_dir)]) == 0
    assert load_checkpoint(run_dir / TEACHER_NAME, "straight_road").model.config.plan_features
    assert (run_dir / "final.pt").is_file()
    capsys.readouterr()
    assert main([*argv, "--run-dir", str(tmp_path / "other"), "--workers", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["intent-decision train: error: --workers must be >= 1, got 0"]


def test_method_attributes_agree_with_their_configs():
    """``plan_check`` is what a joint method's model config says (``plan_features``) and
    every SB3 method names its algorithm; the learners are the joint methods'."""
    from intent_decision.learning import baselines
    from intent_decision.methods import JOINT, LEARNERS, REGISTRY, SB3

    for name in JOINT:
        m = REGISTRY[name]
        assert m.plan_check == bool(m.config.get("model", {}).get("plan_features", False))
    assert all(REGISTRY[n].algorithm in ("DQN", "A2C", "PPO") for n in SB3)
    assert baselines.METHODS == SB3 and baselines.PLAN_METHODS == ("sb3_ppo_plan",)
    assert LEARNERS == ("ppo_ablation", "ours")


def test_checkpoint_policy_names_come_from_the_registry():
    """``IntentAgentPolicy.name``: the registered row of what the checkpoint reads and its
    safety layer; ``<base>_<layer>`` where no row is registered."""
    from intent_decision.methods import REGISTRY, policy_name

    assert policy_name(True, False) == "ours" and policy_name(True, True) == "ours_plan"
    assert policy_name(False, True) == "ppo_ablation_plan"
    assert policy_name(True, True, "shield") == "ours_plan_shield"
    assert policy_name(True, True, "interactive") == "ours_plan_interactive"
    assert policy_name(False, False, "shield") == "ppo_ablation_shield" not in REGISTRY
    for name in ("ours_shield", "ours_plan_shield", "ours_plan_interactive"):
        m = REGISTRY[name]
        assert policy_name(True, m.base == "ours_plan", m.policy_prefix[:-1]) == name
