"""The scenarios (highway-env 1.12.1), the ground truth of every number: the paper's four
and the evaluation-only ``on_ramp`` (:func:`scenario_names` lists the trained ones unless
asked for all; a scenario's :func:`checkpoint_scenarios` say whose checkpoints run on it).

``make_env(name)`` builds a scenario; each is also a gymnasium id
``intent_decision/<name>-v0`` (registered by ``import intent_decision``, with the time limit
``max_episode_steps = duration * policy_frequency``: see
:func:`intent_decision.register_envs`). Observation: the vehicle table ``(1 + 8, 8)`` float32
(see :mod:`intent_decision.features.vehicle_table`). Action: ``Discrete(5)`` in the
paper's order 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER. ``info`` carries
``outcome`` (None/"success"/"collision"/"offroad"/"timeout"), ``time`` [s],
``reward_terms``, ``crashed``, ``on_road``.

Step costs per scenario: ``bench/bench_env_step.py`` and docs/benchmarks.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from intent_decision.scenarios.config import (
    SCENARIOS,
    ScenarioConfig,
    checkpoint_scenarios,
    get_scenario,
    scenario_names,
)

if TYPE_CHECKING:
    import gymnasium

__all__ = [
    "SCENARIOS",
    "ScenarioConfig",
    "checkpoint_scenarios",
    "get_scenario",
    "gym_id",
    "make_env",
    "scenario_names",
]


def gym_id(name: str) -> str:
    """The gymnasium id of scenario ``name`` (``intent_decision/<name>-v0``)."""
    get_scenario(name)
    return f"intent_decision/{name}-v0"


def make_env(name: str, render_mode: str | None = None, **overrides: Any) -> gymnasium.Env:
    """Build scenario ``name``.

    :param render_mode: ``None``, ``"rgb_array"`` (offscreen) or ``"human"``.
    :param overrides: :class:`ScenarioConfig` fields (e.g. ``duration=2.0``) or extra
        highway-env config entries (whole values, highway-env merges shallowly).
    :raises ValueError: for an unknown scenario.
    """
    from intent_decision.scenarios.envs import ENV_CLASSES

    scenario = get_scenario(name).with_overrides(**overrides)
    return ENV_CLASSES[name](scenario=scenario, render_mode=render_mode)
