"""Typed description of the scenarios: the paper's four (Section IV-A) and an
evaluation-only fifth road.

Every number that shapes an episode lives in a :class:`ScenarioConfig`: the number of
surrounding vehicles (SVs), frequencies, duration, the efficiency thresholds
``t_min``/``t_max`` and every reward weight. The paper names the reward terms per scenario
but gives no weights; the weights below are ours (documented per field).

Efficiency thresholds (``efficiency = (t_max - t) / (t_max - t_min)`` over successful
episodes, clipped to [0, 1]):

=================  ======  ======  ==================================================
scenario           t_min   t_max   reasoning
=================  ======  ======  ==================================================
straight_road      20 s    60 s    600 m at the top target speed 30 m/s; time limit
intersection_v0    8 s     20 s    fastest unobstructed left turn at 9 m/s; time limit
intersection_v1    8 s     20 s    same route and speeds as v0
roundabout         7 s     25 s    fastest passage (FASTER from the start, ~7.2 s); limit
on_ramp            20 s    60 s    as straight_road (the same task on another road)
=================  ======  ======  ==================================================

``on_ramp`` is **evaluation-only** (:attr:`ScenarioConfig.evaluation_only`): highway-env's
``merge-v0`` road with three main lanes, 8 SVs of which 2 or 3 come up the on-ramp, the
straight road's task. Nothing is trained on it: :func:`scenario_names` lists the trained
scenarios only unless asked for the others, and the checkpoints that run on it are the
straight road's (:attr:`ScenarioConfig.checkpoints_from`, zero-shot).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from intent_decision.features.state_matrix import StateMatrixConfig


@dataclass(frozen=True)
class ScenarioConfig:
    """One scenario: road, traffic, termination and reward.

    Reward per decision step (all weights are fields, penalties are negative weights)::

        r = r_Rel + r_R + r_col + r_LC + r_speed + r_OfR + r_TO
        r_Rel   = w_rel * [success]
        r_R     = w_right * lane_index / (n_lanes - 1)           (0 = leftmost lane)
        r_col   = w_col * [crashed] * (1 + col_speed_gain * v / v_top)   ("r_col(v, N)")
        r_LC    = w_lc * [action in {LANE_LEFT, LANE_RIGHT}]
        r_speed = w_speed * clip((v - v_lo) / (v_hi - v_lo), 0, 1)
                  + w_overspeed * [v > speed_limit]
        r_OfR   = w_offroad * [not on road]
        r_TO    = w_timeout * [timeout]

    ``v`` is the forward speed on the straight road and the speed elsewhere; ``v_top`` the
    top target speed. The per-term values go into ``info["reward_terms"]``.
    """

    name: str
    """Registry key, e.g. ``"straight_road"``."""
    base_env: str
    """highway-env environment the scenario is built on (documentation only)."""
    duration: float
    """Time limit [s]; reaching it truncates the episode (outcome ``"timeout"``)."""
    t_min: float
    """Completion time that scores efficiency 1 [s]."""
    t_max: float
    """Completion time that scores efficiency 0 [s]."""
    evaluation_only: bool = False
    """Not trained on: no training config, no shipped checkpoints, no Table II row (left
    out of :func:`scenario_names` unless ``include_evaluation_only``)."""
    checkpoints_from: str | None = None
    """The trained scenario whose checkpoints run on this one (zero-shot; the checkpoint
    check accepts them: :func:`checkpoint_scenarios`)."""
    n_svs: int = 8
    """Number of surrounding vehicles (also the number of SV rows of the observation)."""
    policy_frequency: int = 5
    """Decision frequency [Hz]."""
    simulation_frequency: int = 15
    """Physics frequency [Hz]."""
    target_speeds: tuple[float, ...] = (20.0, 25.0, 30.0)
    """Speeds the FASTER/SLOWER maneuvers switch between [m/s]."""
    perception_distance: float = 200.0
    """SVs farther than this from the ego are not observed [m]."""
    # --- task ---
    success_distance: float | None = None
    """straight_road: distance to travel for success [m] (None elsewhere)."""
    destination: str | None = None
    """Road-network node of the designated exit (intersections, roundabout)."""
    exit_distance: float = 25.0
    """How far along the exit road the ego must be for success [m]."""
    lanes_per_direction: int = 1
    """Intersections: lanes per approach/exit (2 for intersection_v1)."""
    spawn_probability: float = 0.6
    """Intersections: probability per step to spawn an SV while fewer than ``n_svs``."""
    # --- traffic perturbations (robustness checks; 1 = the scenario's own traffic) ---
    idm_scale: float = 1.0
    """The SVs' IDM parameters (maximum and comfort accelerations [m/s2], jam distance
    [m], time headway [s]) times this factor, e.g. 0.8 / 1.2 for -/+20 %."""
    regulation_period_scale: float = 1.0
    """Intersections: the time between two passes of the right-of-way rule (highway-env's
    ``RegulatedRoad``, 1/2 s rounded to whole frames: 7 frames at 15 Hz) times this
    factor."""
    # --- reward weights ---
    w_rel: float = 5.0
    """r_Rel: task completion (paid once, at success)."""
    w_right: float = 0.0
    """r_R: right-lane reward per step (straight road only)."""
    w_col: float = -5.0
    """r_col: collision penalty (paid once, at the collision)."""
    col_speed_gain: float = 0.0
    """r_col(v, N): extra collision penalty proportional to the ego speed."""
    w_lc: float = 0.0
    """r_LC: penalty per lane-change maneuver."""
    w_speed: float = 0.1
    """r_speed: reward per step at or above the top of ``reward_speed_range``."""
    reward_speed_range: tuple[float, float] = (20.0, 30.0)
    """Speeds mapped to 0 and 1 by r_speed [m/s]."""
    speed_limit: float = 30.0
    """Speed above which r_speed adds ``w_overspeed`` [m/s]."""
    w_overspeed: float = -0.1
    """r_speed: penalty per step above ``speed_limit``."""
    w_offroad: float = 0.0
    """r_OfR: off-road penalty (paid once, off road terminates)."""
    w_timeout: float = 0.0
    """r_TO: timeout penalty (paid once, at truncation)."""
    state_matrix: StateMatrixConfig = field(default_factory=StateMatrixConfig)
    """How the policy normalises this scenario's vehicle table."""
    highway_config: dict[str, Any] = field(default_factory=dict)
    """Extra highway-env config entries (merged over :meth:`env_config`; give whole
    nested dicts, highway-env merges shallowly)."""

    def env_config(self) -> dict[str, Any]:
        """The complete highway-env config dict of this scenario."""
        base: dict[str, Any] = {
            "observation": {"type": "Kinematics"},  # replaced by the vehicle table
            "action": {
                "type": "DiscreteMetaAction",
                "longitudinal": True,
                "lateral": True,
                "target_speeds": list(self.target_speeds),
            },
            "simulation_frequency": self.simulation_frequency,
            "policy_frequency": self.policy_frequency,
            "duration": self.duration,
            "other_vehicles_type": _sv_class_path(self.name, self.idm_scale),
            "offroad_terminal": True,
            "normalize_reward": False,
        }
        if self.destination is not None:
            base["destination"] = self.destination
        if self.name.startswith("intersection"):
            base["spawn_probability"] = self.spawn_probability
            base["initial_vehicle_count"] = self.n_svs
        if self.name == "straight_road":
            base["vehicles_count"] = self.n_svs
        base.update(self.highway_config)
        return base

    def with_overrides(self, **overrides: Any) -> ScenarioConfig:
        """A copy with ``overrides``: field names replace fields, anything else goes into
        ``highway_config`` (a whole value per key)."""
        names = {f.name for f in dataclasses.fields(self)}
        fields_ = {k: v for k, v in overrides.items() if k in names}
        extra = {k: v for k, v in overrides.items() if k not in names}
        if "name" in fields_ and fields_["name"] != self.name:
            raise ValueError("cannot override a scenario's name")
        if extra:
            fields_["highway_config"] = {**self.highway_config, **extra}
        return dataclasses.replace(self, **fields_)


_IDM_CLASSES: dict[str, str] = {
    "straight_road": "StraightRoadIDM",
    "intersection_v0": "IntersectionV0IDM",
    "intersection_v1": "IntersectionV1IDM",
    "roundabout": "RoundaboutIDM",
    "on_ramp": "OnRampIDM",
}
"""The SV class of each scenario (in :mod:`~intent_decision.scenarios.vehicles`)."""


def _sv_class_path(scenario: str, idm_scale: float) -> str:
    """highway-env's ``other_vehicles_type`` of ``scenario``: the dotted path of its SV
    class, scaled by ``idm_scale`` (highway-env is imported only here, when an env is
    configured: the configs themselves are read without it)."""
    from intent_decision.scenarios import vehicles

    base = getattr(vehicles, _IDM_CLASSES[scenario])
    return vehicles.dotted_path(vehicles.scaled(base, idm_scale))


_HIGHWAY = dict(
    duration=60.0,
    t_min=20.0,
    t_max=60.0,
    target_speeds=(20.0, 25.0, 30.0),
    success_distance=600.0,
    w_right=0.05,
    w_lc=-0.05,
    reward_speed_range=(20.0, 30.0),
    speed_limit=30.0,
    state_matrix=StateMatrixConfig(position_scale=100.0, velocity_scale=30.0),
)
"""The highway task (straight_road, on_ramp): drive 600 m in 60 s, keep right."""

_JUNCTION = dict(
    col_speed_gain=0.5,
    w_offroad=-1.0,
    state_matrix=StateMatrixConfig(position_scale=100.0, velocity_scale=20.0),
)
"""What the junctions (intersections, roundabout) share: the collision penalty grows with
the ego's speed, leaving the road is penalised, velocities scaled by 20 m/s."""

_INTERSECTION = dict(
    _JUNCTION,
    duration=20.0,
    t_min=8.0,
    t_max=20.0,
    target_speeds=(0.0, 4.5, 9.0),
    destination="o1",
    exit_distance=25.0,
    reward_speed_range=(7.0, 9.0),
    speed_limit=10.0,
)

ON_RAMP_ROAD: dict[str, int] = {
    "lanes_count": 3,
    "before_merge_length": 150,
    "converge_merge_length": 80,
    "parallel_merge_length": 80,
    "after_merge_length": 500,
}
"""highway-env's ``MergeGenericEnv`` road of ``on_ramp`` [m]: three main lanes (y = 0, 4,
8 m) from x = 0 to 810 m; the ramp runs at y = 18.5 m to x = 150 m, bends (a sine) onto
y = 12 m by x = 230 m and is an acceleration lane beside the main lanes to x = 310 m."""

SCENARIOS: dict[str, ScenarioConfig] = {
    "straight_road": ScenarioConfig(
        name="straight_road",
        base_env="highway-v0",
        highway_config={"lanes_count": 4, "vehicles_density": 1.0, "ego_spacing": 1.5},
        **_HIGHWAY,
    ),
    "intersection_v0": ScenarioConfig(
        name="intersection_v0", base_env="intersection-v0", **_INTERSECTION
    ),
    "intersection_v1": ScenarioConfig(
        name="intersection_v1",
        base_env="intersection-v0 (custom two-lane road network)",
        lanes_per_direction=2,
        w_lc=-0.05,
        **_INTERSECTION,
    ),
    "roundabout": ScenarioConfig(
        name="roundabout",
        base_env="roundabout-v0",
        duration=25.0,
        t_min=7.0,
        t_max=25.0,
        target_speeds=(0.0, 8.0, 16.0),
        destination="nxr",
        exit_distance=5.0,
        w_lc=-0.05,
        reward_speed_range=(8.0, 16.0),
        speed_limit=16.5,
        w_timeout=-2.0,
        **_JUNCTION,
    ),
    "on_ramp": ScenarioConfig(
        name="on_ramp",
        base_env="merge-v0 (MergeGenericEnv: three main lanes, a longer road)",
        evaluation_only=True,
        checkpoints_from="straight_road",
        highway_config=dict(ON_RAMP_ROAD),
        **_HIGHWAY,
    ),
}
"""Every scenario, by name: the paper's four, then the evaluation-only ``on_ramp``."""


REWARD_FIELDS: tuple[str, ...] = (
    "w_rel",
    "w_right",
    "w_col",
    "col_speed_gain",
    "w_lc",
    "w_speed",
    "w_overspeed",
    "w_offroad",
    "w_timeout",
)
"""The reward weights of :class:`ScenarioConfig` a training run may override (the
success / efficiency / safety metrics do not depend on them)."""


def check_reward_overrides(overrides: dict[str, Any]) -> dict[str, float]:
    """``overrides`` as ``{field: float}``; :raises ValueError: for a key that is not one
    of :data:`REWARD_FIELDS` or a value that is not a number."""
    out = {}
    for key, value in (overrides or {}).items():
        if key not in REWARD_FIELDS:
            raise ValueError(
                f"unknown reward weight {key!r}; valid ones: {', '.join(REWARD_FIELDS)}"
            )
        try:
            out[key] = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"reward weight {key} must be a number, got {value!r}") from None
    return out


def scenario_names(include_evaluation_only: bool = False) -> list[str]:
    """Names of the trained scenarios, in the paper's order (what every loop over training
    configs, checkpoints or Table II rows wants); with ``include_evaluation_only`` the
    evaluation-only ones after them (every scenario ``evaluate`` runs)."""
    return [
        name for name, sc in SCENARIOS.items() if include_evaluation_only or not sc.evaluation_only
    ]


def checkpoint_scenarios(name: str) -> tuple[str, ...]:
    """The scenarios whose checkpoints run on scenario ``name``: itself and its
    :attr:`~ScenarioConfig.checkpoints_from` (``(name,)`` for an unknown name)."""
    source = SCENARIOS[name].checkpoints_from if name in SCENARIOS else None
    return (name,) if source is None else (name, source)


def get_scenario(name: str) -> ScenarioConfig:
    """The scenario called ``name``.

    :raises ValueError: for an unknown name (the message lists the valid ones).
    """
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r}; valid scenarios: {', '.join(SCENARIOS)}"
        ) from None
