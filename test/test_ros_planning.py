"""The planners over ROS give the episodes of ``evaluate``: the shield (split and fused
layouts), held maneuvers, and ``plan_features`` checkpoints with and without the shield
and the predictor (both layouts); replay scores the shielded stack's own planner.

Its own module (and DDS domains) so it runs beside test_ros_stack.py under pytest-xdist.
"""

from __future__ import annotations

import os

import pytest
from ros_helpers import assert_bag_complete

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from intent_decision.ros import bags, contracts
from intent_decision.ros.replay import analyse_bag
from intent_decision.ros.stack import run_stack

SHIELD_RUN = ("intersection_v0", "checkpoints/intersection_v0/ours_seed1.pt", {"duration": 6.0})


def _shield_stack(tmp, layout: str, domain_id: int) -> dict:
    scenario, ckpt, overrides = SHIELD_RUN
    config = tmp / f"stack_{layout}.yaml"
    config.write_text(
        f"stack:\n  layout: {layout}\n"
        "planner:\n  ros__parameters:\n    shield: true\n    intention_timeout_s: 5.0\n"
        "sim_bridge:\n  ros__parameters:\n    mode: lockstep\n"
    )
    return run_stack(
        config_path=str(config),
        scenario=scenario,
        checkpoint=ckpt,
        episodes=2,
        seed=0,
        bag=str(tmp / f"bag_{layout}"),
        processes=True,
        domain_id=domain_id,
        bridge_overrides=overrides,
        quiet=True,
        timeout_s=150,
    )


@pytest.fixture(scope="module")
def shielded_split(tmp_path_factory):
    """The split stack with the planner's shield parameters (shield:=true)."""
    return _shield_stack(tmp_path_factory.mktemp("shield"), "split", 76)


def _episodes(out: dict) -> list[tuple]:
    return [(r["seed"], r["outcome"], r["steps"], r["return"]) for r in out["results"]]


def test_shielded_planner_over_ros_matches_evaluate(shielded_split):
    """planner_node with shield:=true drives the same episodes as ``evaluate`` with the
    policy spec shield:CKPT (its own SV histories, decoded futures and tracking)."""
    from intent_decision.evaluation.evaluate import evaluate

    scenario, ckpt, overrides = SHIELD_RUN
    out = shielded_split
    rep = evaluate(scenario, f"shield:{ckpt}", episodes=2, seed=0, progress=False, **overrides)
    got = _episodes(out)
    want = [(r["seed"], r["outcome"], r["steps"], r["return"]) for r in rep["episodes"]]
    assert got == want
    plain = evaluate(scenario, ckpt, episodes=2, seed=0, progress=False, **overrides)
    assert [r["return"] for r in plain["episodes"]] != [r[3] for r in want]  # it vetoed


def _vetoes(out: dict, status: str) -> list[int]:
    return [
        int(d[status]["shield_vetoes"])
        for r in bags.read_bag(out["bag"]).records
        if r.topic == contracts.TOPIC_DIAGNOSTICS
        and status in (d := contracts.diagnostics_counts(bags.deserialize(r)))
    ]


def test_fused_decision_node_honours_the_shield_as_planner_node(shielded_split, tmp_path):
    """--layout fused with the planner's shield parameters: decision_node (the shield stage
    shared with planner_node) drives the same episodes as the split stack, vetoes the same
    number of maneuvers, and loses nothing from the bag."""
    out = _shield_stack(tmp_path, "fused", 75)
    assert out["layout"] == "fused" and shielded_split["layout"] == "split"
    assert _episodes(out) == _episodes(shielded_split)
    assert_bag_complete(out)
    fused, split = (
        _vetoes(out, "decision: contracts"),
        _vetoes(shielded_split, "planner: contracts"),
    )
    assert fused and fused[0] == 0 and fused[-1] > 0
    assert fused[-1] == split[-1]


def test_held_maneuvers_over_ros_match_evaluate(tmp_path):
    """A checkpoint with decision_period 3: planner_node holds each decision for 3 states
    of an episode (by the states' episode/step indices) exactly as ``evaluate`` does."""
    import dataclasses

    from intent_decision.evaluation.evaluate import evaluate
    from intent_decision.models.checkpoint import load_checkpoint, save_checkpoint

    scenario, overrides = "straight_road", {"duration": 6.0}
    src = load_checkpoint(f"checkpoints/{scenario}/ours_seed1.pt", scenario)
    src.model.config = dataclasses.replace(src.model.config, decision_period=3)
    ckpt = str(tmp_path / "held3.pt")
    save_checkpoint(
        ckpt, src.model, scenario=scenario, method=src.method, state_matrix=src.state_matrix
    )
    out = run_stack(
        scenario=scenario,
        checkpoint=ckpt,
        episodes=2,
        seed=0,
        processes=True,
        domain_id=77,
        bridge_overrides=overrides,
        quiet=True,
        timeout_s=150,
    )
    rep = evaluate(scenario, ckpt, episodes=2, seed=0, progress=False, **overrides)
    want = [(r["seed"], r["outcome"], r["steps"], r["return"]) for r in rep["episodes"]]
    assert _episodes(out) == want
    every_step = evaluate(
        scenario,
        f"checkpoints/{scenario}/ours_seed1.pt",
        episodes=2,
        seed=0,
        progress=False,
        **overrides,
    )
    assert [r["return"] for r in every_step["episodes"]] != [r[3] for r in want]


@pytest.mark.parametrize(
    ("layout", "shield", "predictor"),
    [
        ("split", False, True),
        ("fused", False, True),
        ("split", True, True),
        ("fused", True, True),
        ("split", False, False),
        ("fused", False, False),
    ],
)
def test_plan_features_over_ros_match_evaluate(tmp_path, layout, shield, predictor):
    """A plan_features checkpoint: planner_node (its own histories and decoded futures)
    and decision_node (its one pass) feed the policy the candidates' checks as
    ``evaluate`` does, tracking the maneuvers they published: the same episodes; with
    the shield on top (config/demo.yaml), fed the same decoded futures, those of
    ``evaluate --policy shield:CKPT``. Without the predictor (``ppo_ablation_plan``) the
    checks on constant velocity alone, the same episodes too."""
    import dataclasses

    import torch

    from intent_decision.evaluation.evaluate import evaluate
    from intent_decision.models.checkpoint import load_checkpoint, save_checkpoint

    scenario, overrides = "intersection_v0", {"duration": 6.0}
    src = load_checkpoint(f"checkpoints/{scenario}/ours_seed1.pt", scenario)
    with torch.no_grad():  # make the intention slot (where the ego row's plan goes) count
        src.model.actor.encoder[0].weight[:, 7:12] *= 30.0
    paths = {}
    alone = {} if predictor else {"use_intentions": False, "plan_predictions": "cv"}
    base = src.model.config
    for plan in (True, False):  # (without the checks: the same weights, with the predictor)
        src.model.config = dataclasses.replace(base, plan_features=plan, **(alone if plan else {}))
        paths[plan] = str(tmp_path / f"plan_{plan}.pt")
        save_checkpoint(
            paths[plan],
            src.model,
            scenario=scenario,
            method="ppo_ablation" if plan and alone else src.method,
            state_matrix=src.state_matrix,
        )
    ckpt = paths[True]
    out = run_stack(
        config_path="config/demo.yaml" if shield else None,
        scenario=scenario,
        checkpoint=ckpt,
        episodes=2,
        seed=3,
        bag=str(tmp_path / "bag") if shield else "",
        processes=True,
        domain_id=(78 if layout == "split" else 79)
        + (2 if shield else 0)
        + (0 if predictor else 4),
        bridge_overrides=overrides,
        quiet=True,
        timeout_s=150,
        layout=layout,
    )
    policy = f"shield:{ckpt}" if shield else ckpt
    rep = evaluate(scenario, policy, episodes=2, seed=3, progress=False, **overrides)
    want = [(r["seed"], r["outcome"], r["steps"], r["return"]) for r in rep["episodes"]]
    assert _episodes(out) == want
    # the same weights without the checks drive otherwise
    paper = evaluate(scenario, paths[False], episodes=2, seed=3, progress=False, **overrides)
    assert [r["return"] for r in paper["episodes"]] != [r[3] for r in want]
    if shield:  # replay scores what the stack ran: the shield over the checks, every state
        rep = analyse_bag(tmp_path / "bag", scenario, None, f"shield:{ckpt}")
        assert rep["agreement"]["compared"] == rep["states"] > 0
        assert rep["agreement"]["agreement"] == 1.0


def test_interactive_planner_over_ros_matches_evaluate(tmp_path):
    """planner_node with ``interactive:=true`` (the interactive planner as the pipeline's
    safety layer, the checkpoint proposing) drives the episodes of ``evaluate --policy
    interactive:CKPT``."""
    import yaml

    from intent_decision.evaluation.evaluate import evaluate

    scenario, ckpt, overrides = (
        "intersection_v0",
        "checkpoints/intersection_v0/ours_plan_seed1.pt",
        {"duration": 6.0},
    )
    config = tmp_path / "interactive.yaml"
    config.write_text(
        yaml.safe_dump(
            {"planner": {"ros__parameters": {"interactive": True, "intention_timeout_s": 5.0}}}
        )
    )
    out = run_stack(
        config_path=str(config),
        scenario=scenario,
        checkpoint=ckpt,
        episodes=2,
        seed=5,
        bag="",
        processes=True,
        domain_id=86,
        bridge_overrides=overrides,
        quiet=True,
        timeout_s=240,
    )
    rep = evaluate(scenario, f"interactive:{ckpt}", episodes=2, seed=5, progress=False, **overrides)
    want = [(r["seed"], r["outcome"], r["steps"], r["return"]) for r in rep["episodes"]]
    assert _episodes(out) == want
