"""The four evaluation scenarios (highway-env 1.12.1), the ground truth of every number.

``make_env(name)`` builds a scenario; each is also a gymnasium id
``intent_decision/<name>-v0`` (registered by ``import intent_decision``, with the time limit
``max_episode_steps = duration * policy_frequency``: see
:func:`intent_decision.register_envs`). Observation: the vehicle table ``(1 + 8, 8)`` float32
(see :mod:`intent_decision.features.vehicle_table`). Action: ``Discrete(5)`` in the
paper's order 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER. ``info`` carries
``outcome`` (None/"success"/"collision"/"offroad"/"timeout"), ``time`` [s],
``reward_terms``, ``crashed``, ``on_road``.

Step cost (decision steps per second), random policy, one process on a shared 2-core CPU
machine; policy 5 Hz, simulation 15 Hz, resets included. "loaded": load average ~4-5
(seeds 10000..10011); "lighter": an earlier run at lower load (seeds 0..5):

===============  ========  ========
scenario         loaded    lighter
===============  ========  ========
straight_road    ~260      ~300
intersection_v0  ~100      ~130
intersection_v1  ~40-60    ~105
roundabout       ~65-75    ~140
===============  ========  ========

(Measured before 0.4.0.) intersection_v1 was the slowest: highway-env's
``get_closest_lane_index`` scans all 40 lanes of the two-lane network for every vehicle at
every 15 Hz frame (~60 % of the time). Since 0.4.0 the scenarios run on
:func:`~intent_decision.scenarios.roads.fast_road` (every lane at once, each vehicle's
right-of-way path once per pass; the same episodes bit for bit): a step of intersection_v0
/ intersection_v1 / the roundabout 2.1× / 3.1× / 1.9× faster (``bench/bench_env_step.py
--plain-road``).
"""

from __future__ import annotations

from typing import Any

import gymnasium

from intent_decision.scenarios.config import (
    SCENARIOS,
    ScenarioConfig,
    get_scenario,
    scenario_names,
)

__all__ = [
    "SCENARIOS",
    "ScenarioConfig",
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
