"""The layer every scenario environment shares: the vehicle-table observation, stable
vehicle ids, the paper's reward terms and the episode outcomes (:class:`ScenarioMixin`).

:class:`ScenarioMixin` replaces the observation by the vehicle table (ego row 0 with id 0,
then the ``n_svs`` nearest SVs by distance, padding from
:func:`~intent_decision.features.vehicle_table.empty_table`), gives every vehicle a stable
id for the episode (attribute ``intent_id`` on the highway-env vehicle, counter from 1,
reset per episode), computes the paper's reward terms from the :class:`ScenarioConfig`
weights and the episode outcome (``success``/``collision``/``offroad`` terminate,
``timeout`` truncates), and puts every road it builds on
:func:`~intent_decision.scenarios.roads.fast_road` (highway-env's answers, faster).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from highway_env import utils
from highway_env.envs.common.observation import ObservationType
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.kinematics import Vehicle

from intent_decision.features.vehicle_table import COS, ID, PRESENCE, SIN, VX, VY, X, Y
from intent_decision.features.vehicle_table import empty_table as _empty_table
from intent_decision.scenarios.config import ScenarioConfig
from intent_decision.scenarios.roads import fast_road

OUTCOMES: tuple[str, ...] = ("success", "collision", "offroad", "timeout")
"""Possible values of ``info["outcome"]`` (besides ``None`` while running)."""
TERMINAL_OUTCOMES = frozenset({"success", "collision", "offroad"})
REWARD_TERMS: tuple[str, ...] = ("r_rel", "r_right", "r_col", "r_lc", "r_speed", "r_ofr", "r_to")
OFFROAD_MARGIN = 1.0
"""Lateral tolerance beyond the lane edge before the ego counts as off road [m]."""
ID_ATTR = "intent_id"
"""Attribute set on each highway-env vehicle object holding its stable id."""


class VehicleTableObservation(ObservationType):
    """highway-env observation type producing the ``(1 + n_svs, 8)`` vehicle table."""

    def __init__(self, env: ScenarioMixin, **kwargs: Any) -> None:
        super().__init__(env)
        self.n_svs = env.scenario.n_svs
        self.max_distance = env.scenario.perception_distance

    def space(self) -> spaces.Space:
        return spaces.Box(-np.inf, np.inf, shape=(1 + self.n_svs, 8), dtype=np.float32)

    def observe(self) -> np.ndarray:
        env: ScenarioMixin = self.env  # type: ignore[assignment]
        table = _empty_table(self.n_svs)
        ego = env.vehicle
        if ego is None or env.road is None:
            table[0, PRESENCE] = 1.0
            return table
        env.assign_ids()
        _fill_row(table[0], ego)
        others = [v for v in env.road.vehicles if v is not ego]
        if others:
            positions = np.array([v.position for v in others])
            dist = np.linalg.norm(positions - ego.position, axis=1)
            order = np.argsort(dist, kind="stable")
            row = 1
            for k in order:
                if row > self.n_svs or dist[k] > self.max_distance:
                    break
                _fill_row(table[row], others[k])
                row += 1
        return table


def _fill_row(row: np.ndarray, vehicle: Vehicle) -> None:
    heading = float(vehicle.heading)
    speed = float(vehicle.speed)
    row[PRESENCE] = 1.0
    row[ID] = float(getattr(vehicle, ID_ATTR))
    row[X], row[Y] = float(vehicle.position[0]), float(vehicle.position[1])
    row[VX], row[VY] = speed * np.cos(heading), speed * np.sin(heading)
    row[SIN], row[COS] = np.sin(heading), np.cos(heading)


class ScenarioMixin:
    """Observation, ids, reward terms and outcome shared by the scenario environments.

    Must come first in the bases, before the highway-env environment class.
    """

    scenario: ScenarioConfig

    def __init__(self, scenario: ScenarioConfig, render_mode: str | None = None) -> None:
        self.scenario = scenario
        self._next_id = 1
        self._outcome: str | None = None
        self._terms: dict[str, float] = dict.fromkeys(REWARD_TERMS, 0.0)
        super().__init__(config=scenario.env_config(), render_mode=render_mode)  # type: ignore[call-arg]

    # --- spaces -------------------------------------------------------------------------
    def define_spaces(self) -> None:
        super().define_spaces()  # type: ignore[misc]
        self.observation_type = VehicleTableObservation(self)
        self.observation_space = self.observation_type.space()

    # --- road -----------------------------------------------------------------------------
    def _make_road(self) -> None:
        super()._make_road()  # type: ignore[misc]
        fast_road(self.road)
        self._regulate()

    def _regulate(self) -> None:
        """The right-of-way rule's period times ``regulation_period_scale`` (on this road
        only: an instance attribute over ``RegulatedRoad.REGULATION_FREQUENCY``)."""
        scale = float(self.scenario.regulation_period_scale)
        if not scale > 0:
            raise ValueError(f"regulation_period_scale must be > 0, got {scale}")
        if scale != 1.0 and isinstance(self.road, RegulatedRoad):
            self.road.REGULATION_FREQUENCY = RegulatedRoad.REGULATION_FREQUENCY / scale

    def _create_road(self) -> None:
        super()._create_road()  # type: ignore[misc]
        fast_road(self.road)

    # --- ids ------------------------------------------------------------------------------
    def assign_ids(self) -> None:
        """Give every vehicle on the road without one a fresh id (ego: 0)."""
        ego = self.vehicle
        if ego is not None and getattr(ego, ID_ATTR, None) is None:
            setattr(ego, ID_ATTR, 0)
        for v in self.road.vehicles:
            if getattr(v, ID_ATTR, None) is None:
                setattr(v, ID_ATTR, self._next_id)
                self._next_id += 1

    def ego_on_road(self) -> bool:
        """Whether the ego is on its (closest) lane, with ``OFFROAD_MARGIN`` of tolerance.

        highway-env's ``Vehicle.on_road`` has no margin and flickers to False at lane
        junctions of the roundabout (sine entry -> circle); the margin absorbs that.
        """
        ego = self.vehicle
        return bool(ego.on_road or ego.lane.on_lane(ego.position, margin=OFFROAD_MARGIN))

    # --- episode time ------------------------------------------------------------------
    @property
    def episode_time(self) -> float:
        """Seconds since the episode start (exact: counted in simulation frames)."""
        return round(self.steps / self.config["simulation_frequency"], 6)

    # --- reset / outcome / reward ----------------------------------------------------------
    def _reset(self) -> None:
        self._next_id = 1
        self._outcome = None
        self._terms = dict.fromkeys(REWARD_TERMS, 0.0)
        super()._reset()  # type: ignore[misc]
        self._start_position = np.array(self.vehicle.position, dtype=float)
        self.assign_ids()

    def _is_success(self) -> bool:
        raise NotImplementedError

    def _update_outcome(self) -> str | None:
        ego = self.vehicle
        if ego.crashed:
            outcome = "collision"
        elif not self.ego_on_road():
            outcome = "offroad"
        elif self._is_success():
            outcome = "success"
        elif self.episode_time >= self.scenario.duration - 1e-9:
            outcome = "timeout"
        else:
            outcome = None
        self._outcome = outcome
        return outcome

    def _ego_speed(self) -> float:
        return float(self.vehicle.speed)

    def _right_lane_value(self) -> float:
        return 0.0

    def _reward(self, action: int) -> float:
        sc = self.scenario
        outcome = self._update_outcome()
        ego = self.vehicle
        v = self._ego_speed()
        v_top = max(max(sc.target_speeds), 1e-6)
        scaled = float(np.clip(utils.lmap(v, list(sc.reward_speed_range), [0, 1]), 0.0, 1.0))
        terms = {
            "r_rel": sc.w_rel * float(outcome == "success"),
            "r_right": sc.w_right * self._right_lane_value(),
            "r_col": sc.w_col * float(ego.crashed) * (1.0 + sc.col_speed_gain * abs(v) / v_top),
            "r_lc": sc.w_lc * float(int(action) in (0, 2)),
            "r_speed": sc.w_speed * scaled + sc.w_overspeed * float(v > sc.speed_limit),
            "r_ofr": sc.w_offroad * float(not self.ego_on_road()),
            "r_to": sc.w_timeout * float(outcome == "timeout"),
        }
        self._terms = {k: float(x) for k, x in terms.items()}
        return float(sum(self._terms.values()))

    def _rewards(self, action: int) -> dict[str, float]:
        return dict(self._terms)

    def _is_terminated(self) -> bool:
        return self._outcome in TERMINAL_OUTCOMES

    def _is_truncated(self) -> bool:
        return self._outcome == "timeout"

    def _info(self, obs: np.ndarray, action: int | None = None) -> dict:
        ego = self.vehicle
        return {
            "outcome": self._outcome,
            "time": self.episode_time,
            "reward_terms": dict(self._terms),
            "crashed": bool(ego.crashed),
            "on_road": self.ego_on_road(),
            "speed": float(ego.speed),
            "action": action,
            "lane_index": tuple(ego.lane_index),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, _info = super().reset(seed=seed, options=options)  # type: ignore[misc]
        self._terms = dict.fromkeys(REWARD_TERMS, 0.0)
        self._outcome = None
        return obs, self._info(obs, None)
