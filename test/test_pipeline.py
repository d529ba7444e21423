"""The decision pipeline's safety layers (planning/pipeline.py): the interactive planner
lands in every host through it, as the shield does."""

from __future__ import annotations

import pytest
from episodes import drive

from intent_decision.evaluation.policy_specs import PolicySpecError, load_policy
from intent_decision.planning.interactive import InteractivePolicy

CKPT = "checkpoints/intersection_v0/ours_plan_seed1.pt"


def _drive(policy, seed: int) -> list[int]:
    return drive(policy, "intersection_v0", seed, 40)


def test_interactive_spec_decides_as_the_planner_over_its_proposer():
    """``interactive:CKPT`` (the pipeline: the checkpoint proposes, held, the planner as the
    safety layer) sends the maneuvers of the planner driven by hand over the same proposer."""
    pipeline = load_policy(f"interactive:{CKPT}", "intersection_v0")
    assert pipeline.name == "ours_plan_interactive"
    by_hand = InteractivePolicy("intersection_v0", load_policy(CKPT, "intersection_v0"))
    got, want = _drive(pipeline, 900002), _drive(by_hand, 900002)
    assert got == want and len(got) > 5
    assert pipeline.pipeline.vetoes == by_hand.planner.stats.overrides


def test_interactive_spec_options_and_errors():
    pol = load_policy(f"interactive:{CKPT},hypotheses=true,horizon_s=3", "intersection_v0")
    planner = pol.pipeline.safety.planner
    assert planner.config.hypotheses is True and planner.config.horizon_s == 3.0  # not defaults
    spec = f"interactive:{CKPT},risk_budget=0.2,prune_distance=none"
    config = load_policy(spec, "intersection_v0").pipeline.safety.planner.config
    assert config.risk_budget == 0.2 and config.prune_distance is None
    for bad in (
        "interactive:",
        f"interactive:{CKPT},nope=1",
        f"interactive:{CKPT},reactive=2",
        f"interactive:{CKPT},reactive=none",
    ):
        with pytest.raises(PolicySpecError):
            load_policy(bad, "intersection_v0")
    from intent_decision.models.agent import IntentAgent
    from intent_decision.planning.interactive import InteractiveConfig
    from intent_decision.planning.pipeline import DecisionPipeline
    from intent_decision.planning.shield import ShieldConfig

    with pytest.raises(ValueError, match="one safety layer"):
        DecisionPipeline(IntentAgent.load(CKPT), ShieldConfig(), planner=InteractiveConfig())


def test_planning_on_the_shipped_map_gives_the_same_episodes(tmp_path):
    """route.use_map: the shield and the plan check on the shipped Lanelet2 map of
    intersection_v0 drive the episodes they drive on the scenario's own road; a map that
    does not load is refused in one line, and None goes back to the scenario's road."""
    from intent_decision.maps import shipped_map
    from intent_decision.planning import route

    spec = f"shield:{CKPT}"
    want = [_drive(load_policy(spec, "intersection_v0"), s) for s in (900003, 900004)]
    route.use_map("intersection_v0", str(shipped_map("intersection_v0")))
    try:
        assert type(route.road_network("intersection_v0")).__name__ == "MapRoad"
        got = [_drive(load_policy(spec, "intersection_v0"), s) for s in (900003, 900004)]
    finally:
        route.use_map("intersection_v0", None)
    assert got == want
    assert type(route.road_network("intersection_v0")).__name__ != "MapRoad"
    bad = tmp_path / "bad.osm"
    bad.write_text("<osm></osm>")
    with pytest.raises(ValueError):
        route.use_map("intersection_v0", str(bad))
    assert type(route.road_network("intersection_v0")).__name__ != "MapRoad"
