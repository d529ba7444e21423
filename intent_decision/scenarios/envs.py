"""highway-env subclasses for the scenarios, sharing one observation/reward/outcome layer.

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
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.envs.merge_env import MergeGenericEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import RoadNetwork
from highway_env.vehicle.controller import ControlledVehicle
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


# --------------------------------------------------------------------------------------
# straight road and on-ramp: the highway task
# --------------------------------------------------------------------------------------
class HighwayTask(ScenarioMixin):
    """Drive ``success_distance`` along the road (x) in time, rewarded for keeping right
    (``straight_road``, ``on_ramp``)."""

    def _ego_speed(self) -> float:
        return float(self.vehicle.speed * np.cos(self.vehicle.heading))

    def _right_lane_value(self) -> float:
        """The ego's (target) lane among the lanes beside it it may enter (0: leftmost,
        1: rightmost; a forbidden lane, the on-ramp's acceleration lane, not counted)."""
        ego = self.vehicle
        lane = ego.target_lane_index[2] if isinstance(ego, ControlledVehicle) else ego.lane_index[2]
        network = self.road.network
        sides = network.all_side_lanes(ego.lane_index)
        n_lanes = sum(not network.get_lane(index).forbidden for index in sides)
        return min(lane / max(n_lanes - 1, 1), 1.0)

    def travelled(self) -> float:
        """Distance travelled along the road since the episode start [m]."""
        return float(self.vehicle.position[0] - self._start_position[0])

    def _is_success(self) -> bool:
        return self.travelled() >= float(self.scenario.success_distance or np.inf)


class StraightRoadEnv(HighwayTask, HighwayEnv):
    """``straight_road``: 4-lane highway, 8 SVs around the ego, drive 600 m in 60 s."""

    def _create_vehicles(self) -> None:
        rng = self.np_random
        sv_type = utils.class_from_path(self.config["other_vehicles_type"])
        n = self.scenario.n_svs
        n_behind = int(rng.integers(0, min(4, n) + 1))
        density = self.config["vehicles_density"]

        def add_sv() -> None:
            sv = sv_type.create_random(self.road, spacing=1 / density)
            sv.randomize_behavior()
            self.road.vehicles.append(sv)

        for _ in range(n_behind):
            add_sv()
        ego = Vehicle.create_random(
            self.road,
            speed=25.0,
            lane_id=self.config["initial_lane_id"],
            spacing=self.config["ego_spacing"],
        )
        ego = self.action_type.vehicle_class(self.road, ego.position, ego.heading, ego.speed)
        self.controlled_vehicles = [ego]
        self.road.vehicles.append(ego)
        for _ in range(n - n_behind):
            add_sv()


ON_RAMP_RAMP_SVS = (2, 3)
"""How many of ``on_ramp``'s SVs start on the ramp (drawn per episode)."""
ON_RAMP_GAP = 15.0
"""Least distance between two vehicles placed at an ``on_ramp`` reset [m]."""


class OnRampEnv(HighwayTask, MergeGenericEnv):
    """``on_ramp``: highway-env's merge road with three main lanes (lane 0 leftmost, lane 2
    rightmost) and an on-ramp joining from the right, 8 SVs, drive 600 m in 60 s.

    The ramp (``j -> k``, then the sine ``k -> b``) becomes lane 3 of the merge section
    ``b -> c`` (x = 230..310 m), an acceleration lane that ends at an obstacle
    (highway-env's); it is ``forbidden``, so neither the ego nor the main road's SVs
    change into it, and the ramp's SVs leave it by MOBIL lane changes (or stop at its end).
    The obstacle is a road object, not a vehicle: it is not in the vehicle table.

    Traffic per episode: 2 or 3 SVs on the ramp placed to reach the merge about when the
    ego does, the others on the main lanes behind and ahead of the ego (as on the straight
    road: 0 to 3 behind), spaced as highway-env spaces a three-lane road.
    """

    def _main_lane(self, x: float, lane_id: int) -> tuple[tuple[str, str, int], float]:
        """The main-road lane ``lane_id`` at x [m] and the station of x on it."""
        network = self.road.network
        for _from, _to in (("a", "b"), ("b", "c"), ("c", "d")):
            lane = network.get_lane((_from, _to, lane_id))
            s = float(lane.local_coordinates(np.array([x, 0.0]))[0])
            if s < lane.length or _to == "d":
                return (_from, _to, lane_id), s
        raise AssertionError("unreachable")

    def _clear(self, position: np.ndarray) -> bool:
        return all(np.linalg.norm(v.position - position) >= ON_RAMP_GAP for v in self.road.vehicles)

    def _make_vehicles(self) -> None:
        rng = self.np_random
        road = self.road
        sv_type = utils.class_from_path(self.config["other_vehicles_type"])
        n = self.scenario.n_svs
        n_lanes = int(self.config["lanes_count"])
        n_ramp = int(rng.integers(ON_RAMP_RAMP_SVS[0], ON_RAMP_RAMP_SVS[1] + 1))
        n_main = n - n_ramp
        n_behind = int(rng.integers(0, min(3, n_main) + 1))
        decay = np.exp(-5 / 40 * n_lanes)  # highway-env's create_random spacing
        self.controlled_vehicles = []

        def place_main(x: float, speed: float, ego: bool = False) -> float:
            """A vehicle on a random main lane at x or the first clear place after it;
            returns its x."""
            lane_id = int(rng.integers(n_lanes))
            for _ in range(50):
                index, s = self._main_lane(x, lane_id)
                lane = road.network.get_lane(index)
                position = lane.position(s, 0.0)
                if self._clear(position):
                    break
                x += 5.0
            if ego:
                vehicle = self.action_type.vehicle_class(road, position, lane.heading_at(s), speed)
                self.controlled_vehicles = [vehicle]
            else:
                vehicle = sv_type(road, position, lane.heading_at(s), speed)
                vehicle.randomize_behavior()
            road.vehicles.append(vehicle)
            return x

        x = 0.0
        for _ in range(n_behind):
            speed = float(rng.uniform(21.0, 24.0))
            x = place_main(x + (12 + speed) * decay * rng.uniform(0.9, 1.1), speed)
        x = place_main(x + 1.5 * (12 + 25.0) * decay * rng.uniform(0.9, 1.1), 25.0, ego=True)
        ego_x = x
        for _ in range(n_main - n_behind):
            speed = float(rng.uniform(21.0, 24.0))
            x = place_main(x + (12 + speed) * decay * rng.uniform(0.9, 1.1), speed)
        # the ramp: the first SV level with the ego (+-30 m), the others behind it (ahead
        # of the first where the ramp's start is reached)
        ramp = road.network.get_lane(("j", "k", 0))
        first = float(np.clip(ego_x + rng.uniform(-30.0, 30.0), 10.0, ramp.length - 10.0))
        s, step, placed = first, -1.0, 0
        while placed < n_ramp:
            if s < 5.0:
                s, step = first + float(rng.uniform(20.0, 40.0)), 1.0
            position = ramp.position(s, 0.0)
            if self._clear(position):
                sv = sv_type(road, position, ramp.heading_at(s), float(rng.uniform(18.0, 22.0)))
                sv.target_speed = float(rng.uniform(24.0, 30.0))
                sv.randomize_behavior()
                road.vehicles.append(sv)
                placed += 1
                s += step * float(rng.uniform(20.0, 40.0))
            else:
                s += step * 5.0


# --------------------------------------------------------------------------------------
# intersections
# --------------------------------------------------------------------------------------
class ScenarioIntersectionEnv(ScenarioMixin, IntersectionEnv):
    """``intersection_v0`` / ``intersection_v1``: 4-way intersection, 8 SVs, reach the exit.

    With ``scenario.lanes_per_direction == 2`` every approach, exit and connection is a
    pair of parallel lanes (lane 0 inner/left, lane 1 outer/right), so the ego can change
    lane on the approach, inside the intersection and on the exit.
    """

    def _make_road(self) -> None:
        n_lanes = self.scenario.lanes_per_direction
        if n_lanes == 1:
            super()._make_road()
            return
        self.road = RegulatedRoad(
            network=multi_lane_intersection(n_lanes),
            np_random=self.np_random,
            record_history=self.config["show_trajectories"],
            neighbour_vehicles_connected_lanes=self.config["neighbour_vehicles_connected_lanes"],
        )
        fast_road(self.road)
        self._regulate()

    def _svs(self) -> list[Vehicle]:
        return [v for v in self.road.vehicles if v not in self.controlled_vehicles]

    def _spawn_sv(
        self,
        longitudinal: float,
        position_deviation: float = 1.0,
        speed_deviation: float = 1.0,
        go_straight: bool = False,
        min_gap: float = 15.0,
    ) -> Vehicle | None:
        rng = self.np_random
        route = rng.choice(range(4), size=2, replace=False)
        route[1] = (route[0] + 2) % 4 if go_straight else route[1]
        lane_id = int(rng.integers(self.scenario.lanes_per_direction))
        sv_type = utils.class_from_path(self.config["other_vehicles_type"])
        sv = sv_type.make_on_lane(
            self.road,
            (f"o{route[0]}", f"ir{route[0]}", lane_id),
            longitudinal=longitudinal + 5.0 + rng.normal() * position_deviation,
            speed=8.0 + rng.normal() * speed_deviation,
        )
        for v in self.road.vehicles:
            if np.linalg.norm(v.position - sv.position) < min_gap:
                return None
        sv.plan_route_to(f"o{route[1]}")
        sv.randomize_behavior()
        self.road.vehicles.append(sv)
        return sv

    def _spawn_vehicle(self, *args: Any, spawn_probability: float = 0.6, **kwargs: Any) -> None:
        """Per-step top-up (called by ``IntersectionEnv.step``): keep ``n_svs`` SVs."""
        if len(self._svs()) >= self.scenario.n_svs:
            return
        if self.np_random.uniform() > spawn_probability:
            return
        self._spawn_sv(0.0)

    def _make_vehicles(self, n_vehicles: int = 10) -> None:
        rng = self.np_random
        n = self.scenario.n_svs
        # SVs spread on the approaches, then a short warm-up (as highway-env does)
        for longitudinal in np.linspace(0, 80, n)[:-1]:
            if rng.uniform() < self.config["spawn_probability"]:
                self._spawn_sv(float(longitudinal))
        dt = 1 / self.config["simulation_frequency"]
        for _ in range(3 * self.config["simulation_frequency"]):
            self.road.act()
            self.road.step(dt)
        self._spawn_sv(60.0, position_deviation=0.1, speed_deviation=0.0, go_straight=True)
        # ego
        ego_lane_id = int(rng.integers(self.scenario.lanes_per_direction))
        ego_lane = self.road.network.get_lane(("o0", "ir0", ego_lane_id))
        ego = self.action_type.vehicle_class(
            self.road,
            ego_lane.position(60.0 + 5.0 * rng.normal(1.0), 0.0),
            speed=ego_lane.speed_limit,
            heading=ego_lane.heading_at(60.0),
        )
        ego.plan_route_to(self.config["destination"])
        ego.speed_index = ego.speed_to_index(ego_lane.speed_limit)
        ego.target_speed = ego.index_to_speed(ego.speed_index)
        self.road.vehicles.append(ego)
        self.controlled_vehicles = [ego]
        self.road.vehicles = [
            v
            for v in self.road.vehicles
            if v is ego or np.linalg.norm(v.position - ego.position) >= 20
        ]
        # top up to n SVs
        for _ in range(4 * n):
            if len(self._svs()) >= n:
                break
            self._spawn_sv(float(rng.uniform(0, 50)))

    def _is_success(self) -> bool:
        ego = self.vehicle
        return bool(
            ego.lane_index[1] == self.config["destination"]
            and "il" in ego.lane_index[0]
            and ego.lane.local_coordinates(ego.position)[0] >= self.scenario.exit_distance
        )


def _add_approach_lanes(
    net: RoadNetwork, corner: int, k: int, n_lanes: int, w: float, D: float, access: float
) -> None:
    """Lane ``k`` of approach ``corner`` of :func:`multi_lane_intersection`: incoming, the
    right turn, the left turn, straight on, and the exit to its right."""
    n, c, s = LineType.NONE, LineType.CONTINUOUS, LineType.STRIPED
    angle = np.radians(90 * corner)
    priority = 3 if corner % 2 else 1
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    off = w / 2 + k * w
    inner, outer = k == 0, k == n_lanes - 1

    def straight(_from: str, _to: str, start: tuple, end: tuple, line_types: list) -> None:
        """A straight lane from ``start`` to ``end`` (in the corner's unrotated frame)."""
        net.add_lane(
            _from,
            _to,
            StraightLane(
                rot @ np.array(start),
                rot @ np.array(end),
                line_types=line_types,
                priority=priority,
                speed_limit=10.0,
            ),
        )

    straight(  # incoming
        f"o{corner}",
        f"ir{corner}",
        (off, access + D),
        (off, D),
        [s if inner else n, c if outer else s],
    )
    net.add_lane(  # right turn
        f"ir{corner}",
        f"il{(corner - 1) % 4}",
        CircularLane(
            rot @ np.array([D, D]),
            D - off,
            angle + np.radians(180),
            angle + np.radians(270),
            line_types=[n, c if outer else n],
            priority=priority,
            speed_limit=10.0,
        ),
    )
    net.add_lane(  # left turn
        f"ir{corner}",
        f"il{(corner + 1) % 4}",
        CircularLane(
            rot @ np.array([-D, D]),
            D + off,
            angle,
            angle + np.radians(-90),
            clockwise=False,
            line_types=[n, n],
            priority=priority - 1,
            speed_limit=10.0,
        ),
    )
    straight(  # straight on
        f"ir{corner}", f"il{(corner + 2) % 4}", (off, D), (off, -D), [s if inner else n, n]
    )
    straight(  # exit
        f"il{(corner - 1) % 4}",
        f"o{(corner - 1) % 4}",
        (D, off),
        (access + D, off),
        [n, c if outer else s],
    )


def multi_lane_intersection(n_lanes: int = 2, access_length: float = 100.0) -> RoadNetwork:
    """A 4-way intersection with ``n_lanes`` parallel lanes per approach, connection and exit.

    Same node names and priorities as highway-env's intersection
    (``o``/``ir``/``il`` + 0 south, 1 west, 2 north, 3 east); lane 0 is the inner (left)
    lane, lane ``n_lanes - 1`` the outer (right) one. Lanes ``k`` of a connection are
    concentric arcs (turns) or parallel segments (straight) ``lane_width`` apart, so lane
    changes are geometrically valid everywhere.
    """
    w = AbstractLane.DEFAULT_WIDTH
    D = n_lanes * w + 5.0  # half size of the intersection box [m]
    net = RoadNetwork()
    for corner in range(4):
        for k in range(n_lanes):
            _add_approach_lanes(net, corner, k, n_lanes, w, D, access_length)
    return net


# --------------------------------------------------------------------------------------
# roundabout
# --------------------------------------------------------------------------------------
_ROUNDABOUT_SV_LANES: tuple[tuple[str, str, int], ...] = (
    ("se", "ex", 0),
    ("se", "ex", 1),
    ("ex", "ee", 0),
    ("ex", "ee", 1),
    ("ee", "nx", 0),
    ("ee", "nx", 1),
    ("nx", "ne", 0),
    ("nx", "ne", 1),
    ("ne", "wx", 0),
    ("ne", "wx", 1),
    ("wx", "we", 0),
    ("wx", "we", 1),
    ("we", "sx", 0),
    ("we", "sx", 1),
    ("eer", "ees", 0),
    ("ner", "nes", 0),
    ("wer", "wes", 0),
)
_ROUNDABOUT_EXITS: tuple[str, ...] = ("exr", "sxr", "nxr", "wxr")


class ScenarioRoundaboutEnv(ScenarioMixin, RoundaboutEnv):
    """``roundabout``: 2-lane roundabout, 8 SVs, leave by the north exit in time.

    highway-env's roundabout has no arrival check: success here is being
    ``exit_distance`` along the road into ``destination`` (``nxr``).
    """

    def _make_vehicles(self) -> None:
        rng = self.np_random
        ego_lane = self.road.network.get_lane(("ser", "ses", 0))
        ego = self.action_type.vehicle_class(
            self.road,
            ego_lane.position(float(rng.uniform(110.0, 125.0)), 0.0),
            speed=float(rng.uniform(6.0, 10.0)),
            heading=ego_lane.heading_at(120.0),
        )
        ego.plan_route_to(self.config["destination"])
        self.road.vehicles.append(ego)
        self.controlled_vehicles = [ego]
        sv_type = utils.class_from_path(self.config["other_vehicles_type"])
        placed = 0
        for _ in range(20 * self.scenario.n_svs):
            if placed >= self.scenario.n_svs:
                break
            lane_index = _ROUNDABOUT_SV_LANES[int(rng.integers(len(_ROUNDABOUT_SV_LANES)))]
            lane = self.road.network.get_lane(lane_index)
            entering = lane_index[0].endswith("r")
            long_max = 80.0 if entering else lane.length
            sv = sv_type.make_on_lane(
                self.road,
                lane_index,
                longitudinal=float(rng.uniform(0.0, long_max)),
                speed=float(np.clip(12.0 + 2.0 * rng.normal(), 6.0, 16.0)),
            )
            gaps = [np.linalg.norm(v.position - sv.position) for v in self.road.vehicles]
            if min(gaps) < 12.0 or np.linalg.norm(ego.position - sv.position) < 25.0:
                continue
            sv.plan_route_to(_ROUNDABOUT_EXITS[int(rng.integers(len(_ROUNDABOUT_EXITS)))])
            sv.randomize_behavior()
            self.road.vehicles.append(sv)
            placed += 1

    def _is_success(self) -> bool:
        ego = self.vehicle
        return bool(
            ego.lane_index[1] == self.config["destination"]
            and ego.lane.local_coordinates(ego.position)[0] >= self.scenario.exit_distance
        )


ENV_CLASSES: dict[str, type] = {
    "straight_road": StraightRoadEnv,
    "intersection_v0": ScenarioIntersectionEnv,
    "intersection_v1": ScenarioIntersectionEnv,
    "roundabout": ScenarioRoundaboutEnv,
    "on_ramp": OnRampEnv,
}
