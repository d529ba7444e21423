"""SB3 baselines: Table I config, training on a scenario, checkpoint -> Policy, refusal."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from intent_decision.evaluation.evaluate import evaluate
from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.learning import CSV_COLUMNS
from intent_decision.learning import baselines as bl
from intent_decision.models.checkpoint import CheckpointMismatchError
from intent_decision.scenarios import get_scenario, make_env
from intent_decision.seeding import TRAIN_SEED_BASE

SCENARIO = "straight_road"
#: tiny budgets: PPO/A2C rollouts of 64 steps per env, DQN learning after 64 steps
TINY = {
    "sb3_dqn": {"learning_starts": 64, "buffer_size": 1000, "net_arch": [32, 32]},
    "sb3_a2c": {"n_steps": 64, "net_arch": [32, 32]},
    "sb3_ppo": {"n_steps": 64, "n_epochs": 2, "net_arch": [32, 32]},
    "sb3_ppo_plan": {"n_steps": 64, "n_epochs": 2, "net_arch": [32, 32]},
}
STEPS = 256


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("baselines")
    paths = {}
    for method in bl.METHODS:
        paths[method] = bl.train_baseline(
            method,
            SCENARIO,
            STEPS,
            seed=3,
            run_dir=root / method,
            config=TINY[method],
            progress=False,
        )
    return paths


def test_table1_hyperparameters():
    for method in bl.METHODS:
        cfg = bl.load_method_params(method)
        assert cfg["gamma"] == 0.99 and cfg["learning_rate"] == 5e-4
    dqn = bl.load_method_params("sb3_dqn")
    assert dqn["batch_size"] == 64
    assert dqn["exploration_final_eps"] == 0.1
    assert dqn["target_update_interval"] == 5000
    for method in ("sb3_a2c", "sb3_ppo"):
        cfg = bl.load_method_params(method)
        assert (cfg["ent_coef"], cfg["vf_coef"], cfg["n_steps"]) == (0.0, 0.5, 1024)
    assert bl.load_method_params("sb3_ppo")["batch_size"] == 64
    assert bl.load_method_params("sb3_a2c")["use_rms_prop"] is False  # Adam
    with pytest.raises(ValueError):
        bl.load_method_params("sb3_sac")


def test_wrappers_state_matrix_and_training_seeds():
    env = bl.make_training_env(SCENARIO, run_seed=5, env_index=0)
    obs, _ = env.reset(seed=123)  # an outside seed is ignored
    assert obs.shape == (9, 7) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    inner = env.env  # Monitor -> TrainingSeedReset
    first = inner.last_seed
    assert first >= TRAIN_SEED_BASE
    env.reset()
    assert inner.last_seed >= TRAIN_SEED_BASE and inner.last_seed != first
    raw = make_env(SCENARIO)
    table, _ = raw.reset(seed=first)
    again = bl.make_training_env(SCENARIO, run_seed=5, env_index=0)
    obs2, _ = again.reset()
    from intent_decision.features import state_matrix

    np.testing.assert_allclose(obs2, state_matrix(table, get_scenario(SCENARIO).state_matrix))


def test_training_writes_run_dir(trained):
    for method, path in trained.items():
        assert path.name == "final.zip" and path.is_file()
        meta = json.loads(path.with_suffix(".json").read_text())
        assert meta["method"] == method and meta["scenario"] == SCENARIO
        # sb3_ppo_plan: the ego's row with the check's five columns
        shape = [1, 12] if method in bl.PLAN_METHODS else [9, 7]
        assert meta["obs_shape"] == shape and meta["n_svs"] == 8
        assert meta["timesteps"] >= STEPS and meta["seed"] == 3
        assert meta["wall_time_s"] > 0
        run_dir = path.parent
        assert (run_dir / "config.yaml").is_file()
        assert any((run_dir / "tb").iterdir())
        with (run_dir / "metrics.csv").open() as fh:
            rows = list(csv.reader(fh))
        assert tuple(rows[0]) == CSV_COLUMNS
        assert len(rows) >= 2
        last = dict(zip(rows[0], rows[-1]))
        assert int(last["global_step"]) == meta["timesteps"]
        assert float(last["charts/sps"]) > 0


def test_checkpoint_evaluates_through_load_policy(trained):
    for method, path in trained.items():
        policy = load_policy(str(path), SCENARIO)
        assert policy.name == method
        env = make_env(SCENARIO)
        table, _ = env.reset(seed=10000)
        assert 0 <= policy.act(table) < 5
        report = evaluate(SCENARIO, policy, episodes=2, seed=10000, progress=False, duration=3.0)
        assert report["summary"]["episodes"] == 2


def test_checkpoint_refuses_other_scenario(trained, tmp_path):
    path = trained["sb3_ppo"]
    with pytest.raises(CheckpointMismatchError, match="trained on scenario 'straight_road'"):
        load_policy(str(path), "roundabout")
    # same scenario name, different observation shape
    meta = json.loads(path.with_suffix(".json").read_text())
    meta["obs_shape"] = [5, 7]
    bad = tmp_path / "bad.zip"
    bad.write_bytes(path.read_bytes())
    bad.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(bl.BaselineCheckpointMismatchError, match="shape"):
        bl.SB3Policy.from_checkpoint(bad, SCENARIO)


@pytest.mark.parametrize("observation", ["state_check", "ego_check"])
def test_plan_baseline_reads_the_check_of_ppo_ablation_plan(observation):
    """sb3_ppo_plan's extra columns: the check of ppo_ablation_plan's model config, on the
    ego row, tracked with the maneuvers stepped; zeros on the SV rows (``state_check``),
    the ego's row alone (``ego_check``)."""
    from intent_decision.distributed.runs import RunSpec, joint_config
    from intent_decision.learning.joint_ppo import _scenario_info
    from intent_decision.planning.shield import plan_checker

    scenario = "intersection_v0"
    spec = RunSpec("ppo_ablation_plan", scenario, 1, 100, "/nonexistent")
    n_svs, dt, _ = _scenario_info(scenario)
    reference = plan_checker(scenario, joint_config(spec).model_config(n_svs, dt))
    plan = bl.PlanInput(scenario)
    assert plan.check.config == reference.config and plan.check.dt == reference.dt

    env = bl.make_training_env(scenario, run_seed=5, env_index=0, observation=observation)
    rows = 9 if observation == "state_check" else 1
    assert env.observation_space.shape == (rows, 12) == bl.expected_obs_shape(scenario, observation)
    obs, _ = env.reset()
    raw = make_env(scenario)
    table, _ = raw.reset(seed=env.env.last_seed)
    reference.reset()
    sm = get_scenario(scenario).state_matrix
    from intent_decision.features import state_matrix

    actions = [1, 1, 0, 2, 1, 1, 0, 0, 1, 2, 1, 1]  # FASTER, IDLE, SLOWER: the check moves
    seen = set()
    for action in actions:
        assert obs.shape == (rows, 12)
        np.testing.assert_allclose(obs[:, :7], state_matrix(table, sm)[:rows])
        np.testing.assert_array_equal(obs[0, 7:], reference.clearances(table, None))
        assert not obs[1:, 7:].any()
        seen.add(tuple(obs[0, 7:]))
        reference.follow(action)
        obs, _, term, trunc, _ = env.step(action)
        table, *_ = raw.step(action)
        if term or trunc:
            break
    assert len(seen) > 1  # the check is not constant over these steps


def test_plan_baseline_policy_tracks_its_episode(trained):
    """SB3Policy of sb3_ppo_plan: the same episode gives the same maneuvers after reset
    (the check starts afresh); an observation that does not fit the method is refused."""
    policy = load_policy(str(trained["sb3_ppo_plan"]), SCENARIO)
    env = make_env(SCENARIO)

    def episode() -> list[int]:
        policy.reset()
        table, _ = env.reset(seed=10001)
        out = []
        for _ in range(15):
            out.append(policy.act(table))
            table, _, term, trunc, _ = env.step(out[-1])
            if term or trunc:
                break
        return out

    assert episode() == episode()
    _model, wrap_env = bl.load_baseline(trained["sb3_ppo_plan"])
    assert wrap_env(make_env(SCENARIO)).observation_space.shape == (1, 12)
    with pytest.raises(ValueError, match="observation must be state_check or ego_check"):
        bl.build_model("sb3_ppo_plan", SCENARIO, 1, {**TINY["sb3_ppo"], "observation": "state"})
    with pytest.raises(ValueError, match="observation must be state, got 'ego_check'"):
        bl.build_model("sb3_ppo", SCENARIO, 1, {**TINY["sb3_ppo"], "observation": "ego_check"})
    with pytest.raises(ValueError, match="one of state, state_check, ego_check"):
        bl.build_model("sb3_ppo_plan", SCENARIO, 1, {**TINY["sb3_ppo"], "observation": "ego"})


def test_plan_baseline_sidecar_observation_is_checked(trained, tmp_path):
    """A sidecar whose observation does not fit its shape or method is refused on load."""
    path = trained["sb3_ppo_plan"]
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["config"]["observation"] == "ego_check"
    for observation, match in (("state_check", "shape"), ("state", "observation must be")):
        meta["config"]["observation"] = observation
        bad = tmp_path / f"{observation}.zip"
        bad.write_bytes(path.read_bytes())
        bad.with_suffix(".json").write_text(json.dumps(meta))
        with pytest.raises(bl.BaselineCheckpointMismatchError, match=match):
            bl.SB3Policy.from_checkpoint(bad, SCENARIO)


def test_train_config_file_overrides_a_baseline(tmp_path):
    """``train --config`` for a baseline: keys of its section; anything else is refused."""
    good = tmp_path / "good.yaml"
    good.write_text("observation: state_check\nn_steps: 64\n")
    assert bl.read_overrides("sb3_ppo_plan", good) == {"observation": "state_check", "n_steps": 64}
    bad = tmp_path / "bad.yaml"
    bad.write_text("observaton: state_check\n")
    with pytest.raises(ValueError, match="has no parameter 'observaton'"):
        bl.read_overrides("sb3_ppo_plan", bad)
    bad.write_text("- a list\n")
    with pytest.raises(ValueError, match="expected a mapping"):
        bl.read_overrides("sb3_ppo_plan", bad)
