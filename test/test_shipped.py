"""The shipped checkpoints load, match their scenario, act, and refuse another scenario."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.models.checkpoint import CheckpointMismatchError
from intent_decision.resources import default_checkpoint
from intent_decision.scenarios import make_env, scenario_names

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p for p in (ROOT / "checkpoints").glob("*/*") if p.suffix in (".pt", ".zip"))


def test_every_scenario_ships_our_default_checkpoint():
    for scenario in scenario_names():
        path = default_checkpoint(scenario)
        assert path.is_file(), f"no shipped checkpoint of ours for {scenario}"


def test_the_nodes_default_to_the_best_table_row_of_each_scenario():
    """``methods.SHIPPED`` is the best row of the shipped Table II among the rows a
    planner can run (success, then safety, then efficiency), and the nodes' default
    checkpoint is its base method's."""
    import csv

    from intent_decision import methods

    rows = list(csv.DictReader((ROOT / "results" / "table2.csv").open()))
    candidates = ("ours_shield", "ours_plan_shield", "ours_plan_interactive")
    for scenario in scenario_names():
        scored = {
            r["method"]: (
                float(r["success_mean"]),
                float(r["safety_mean"]),
                float(r["efficiency_mean"]),
            )
            for r in rows
            if r["scenario"] == scenario and r["method"] in candidates
        }
        assert set(scored) == set(candidates), f"{scenario}: rows {sorted(scored)}"
        assert methods.SHIPPED[scenario] == max(scored, key=scored.get), (scenario, scored)
        base = methods.REGISTRY[methods.SHIPPED[scenario]].base
        assert default_checkpoint(scenario).name == f"{base}_seed1.pt"


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_shipped_checkpoint_loads_acts_and_refuses_other_scenarios(path):
    scenario = path.parent.name
    policy = load_policy(str(path), scenario)
    env = make_env(scenario)
    try:
        table, _ = env.reset(seed=123)
        policy.reset(123)
        actions = [policy.act(table)]
        for _ in range(3):
            table, *_ = env.step(actions[-1])
            actions.append(policy.act(table))
    finally:
        env.close()
    assert all(a in range(5) for a in actions)
    other = next(s for s in scenario_names() if s != scenario)
    with pytest.raises(CheckpointMismatchError):
        load_policy(str(path), other)
    assert np.isfinite(table).all()


RESIDUAL = sorted((ROOT / "checkpoints" / "experiments" / "residual_cv").glob("*.pt"))


@pytest.mark.parametrize("path", RESIDUAL, ids=lambda p: p.stem)
def test_residual_cv_experiment_checkpoints_decode_alike_in_both_backends(path):
    """The side experiment's checkpoints (used by scripts/experiments/residual_cv_prediction.sh)."""
    from intent_decision.planning.pipeline import IntentAgentPolicy

    scenario = path.stem.rsplit("_ours", 1)[0]
    pols = [IntentAgentPolicy.from_checkpoint(path, scenario, b) for b in ("numpy", "torch")]
    assert pols[0].agent.model.config.residual_cv
    env = make_env(scenario)
    try:
        table, _ = env.reset(seed=123)
        for pol in pols:
            pol.reset(123)
            pol.decode_at_inference = True
        for _ in range(20):
            actions = [pol.act(table) for pol in pols]
            assert actions[0] == actions[1]
            table, *_ = env.step(actions[0])
    finally:
        env.close()
    np.testing.assert_allclose(pols[0].last_trajectories, pols[1].last_trajectories, atol=2e-3)


@pytest.mark.parametrize(
    "scenario", ["straight_road", "intersection_v0", "intersection_v1", "roundabout"]
)
def test_shipped_runtime_weights_are_their_checkpoints(scenario):
    """The runtime weights the nodes load by default (``.npz`` beside the shipped ``.pt``)
    are the fused arrays of that checkpoint, array for array (re-export them with
    ``intent-decision export CKPT --out CKPT.npz`` after retraining)."""
    from intent_decision.models.checkpoint import load_checkpoint
    from intent_decision.models.runtime import load_runtime, runtime_weights
    from intent_decision.resources import default_checkpoint
    from intent_decision.ros.checkpoints import resolve_checkpoint

    pt = default_checkpoint(scenario)
    assert resolve_checkpoint("", scenario) == str(pt.with_suffix(".npz"))
    shipped = load_runtime(pt.with_suffix(".npz"), scenario)
    fresh = runtime_weights(load_checkpoint(pt, scenario))
    assert shipped.crc32 == fresh.crc32 and shipped.source == pt.name
    assert shipped.model_config == fresh.model_config
