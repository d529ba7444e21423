"""The intersection scenarios (``intersection_v0`` / ``intersection_v1``): highway-env's
4-way intersection with the package's observation, rewards and outcomes
(:class:`~intent_decision.scenarios.base.ScenarioMixin`), 8 SVs topped up during the
episode, and a multi-lane variant of its road (:func:`multi_lane_intersection`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env import utils
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.road.lane import AbstractLane, CircularLane, LineType, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from intent_decision.scenarios.base import ScenarioMixin
from intent_decision.scenarios.roads import fast_road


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
