"""highway-env subclasses for the scenarios, on one observation/reward/outcome layer
(:mod:`intent_decision.scenarios.base`): the straight road and the on-ramp (highway
tasks), the roundabout, and the intersections (:mod:`intent_decision.scenarios.intersection`);
:data:`ENV_CLASSES` maps each scenario to its class.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.envs.highway_env import HighwayEnv
from highway_env.envs.merge_env import MergeGenericEnv
from highway_env.envs.roundabout_env import RoundaboutEnv
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.kinematics import Vehicle

from intent_decision.scenarios.base import (  # noqa: F401  (re-exported)
    ID_ATTR,
    OFFROAD_MARGIN,
    OUTCOMES,
    REWARD_TERMS,
    TERMINAL_OUTCOMES,
    ScenarioMixin,
    VehicleTableObservation,
)
from intent_decision.scenarios.intersection import (  # noqa: F401  (re-exported)
    ScenarioIntersectionEnv,
    multi_lane_intersection,
)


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
