"""highway-env's road, the same answers faster: the closest lane and the right of way.

**The closest lane.** highway-env's ``RoadNetwork.get_closest_lane_index`` computes the
heading-weighted distance to every lane of the network one lane at a time, for every
vehicle at every simulation frame: with the 40 lanes of intersection_v1 that is over half
the cost of a step. :class:`IndexedRoadNetwork` computes the same distances for all
straight, sine and circular lanes in a few array operations, then recomputes the few
lanes within ``TIE_MARGIN`` of the smallest one with highway-env's own code and takes the
first minimum in the graph's order, as highway-env does. The vectorised distances differ from
highway-env's by rounding only (~1e-12 m), far less than the margin, so the answer is
highway-env's exactly and every simulated trajectory is unchanged
(``test/test_scenarios.py`` checks them bit for bit against highway-env's own code).

**The right of way.** highway-env's ``RegulatedRoad`` (the intersections) checks every
pair of vehicles for a possible conflict twice a second, predicting both vehicles'
constant-speed paths along their routes for each pair: 2 * 36 path predictions for 9
vehicles where 9 would do. :class:`CachedRegulatedRoad` predicts each vehicle's path once
per pass (the prediction reads the vehicle's position, speed, lane and route, which the
pass does not change) and runs highway-env's own check on them, so who yields is
highway-env's decision exactly.

:func:`fast_road` turns a road built by highway-env into these (the classes of the
instances change; the graph, lanes and vehicles stay the same objects), :func:`plain_road`
turns it back (for comparisons).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex, Road, RoadNetwork

TIE_MARGIN = 1e-6
"""Lanes whose vectorised distance is within this of the smallest are recomputed exactly
[m + rad]."""
MIN_LANES = 8
"""Networks with fewer lanes keep highway-env's scan (as fast there)."""

_STRAIGHT, _SINE, _CIRCLE = 0, 1, 2


class _LaneTable:
    """Every lane of a network as arrays, in the graph's iteration order."""

    def __init__(self, network: RoadNetwork) -> None:
        self.indexes: list[LaneIndex] = []
        self.lanes: list[AbstractLane] = []
        for _from, to_dict in network.graph.items():
            for _to, lanes in to_dict.items():
                for _id, lane in enumerate(lanes):
                    self.indexes.append((_from, _to, _id))
                    self.lanes.append(lane)
        n = len(self.lanes)
        self.n_lanes = n
        self.kind = np.full(n, -1)
        self.origin = np.zeros((n, 2))  # straight/sine: start; circle: centre [m]
        self.direction = np.zeros((n, 2))  # straight/sine: unit direction
        self.lateral = np.zeros((n, 2))  # straight/sine: unit lateral direction
        self.heading = np.zeros(n)  # straight/sine: heading [rad]
        self.length = np.zeros(n)  # [m]
        self.amplitude = np.zeros(n)  # sine [m]
        self.pulsation = np.zeros(n)  # sine [rad/m]
        self.phase = np.zeros(n)  # sine [rad]
        self.radius = np.ones(n)  # circle [m]
        self.start_phase = np.zeros(n)  # circle [rad]
        self.turn = np.ones(n)  # circle: +1 clockwise, -1 counter-clockwise
        for k, lane in enumerate(self.lanes):
            # exact types: a subclass may redefine the geometry, so it stays scalar
            if type(lane) in (StraightLane, SineLane):
                self.kind[k] = _SINE if type(lane) is SineLane else _STRAIGHT
                self.origin[k] = lane.start
                self.direction[k] = lane.direction
                self.lateral[k] = lane.direction_lateral
                self.heading[k] = lane.heading
                if type(lane) is SineLane:
                    self.amplitude[k] = lane.amplitude
                    self.pulsation[k] = lane.pulsation
                    self.phase[k] = lane.phase
            elif type(lane) is CircularLane:
                self.kind[k] = _CIRCLE
                self.origin[k] = lane.center
                self.radius[k] = lane.radius
                self.start_phase[k] = lane.start_phase
                self.turn[k] = lane.direction
            self.length[k] = lane.length
        self.circles = np.flatnonzero(self.kind == _CIRCLE)
        self.sines = np.flatnonzero(self.kind == _SINE)
        self.scalar = np.flatnonzero(self.kind < 0)

    def distances(self, position: np.ndarray, heading: float | None) -> np.ndarray:
        """highway-env's ``distance_with_heading`` (``distance`` for no heading) to every
        lane, up to rounding [m + rad]."""
        delta = np.asarray(position, dtype=float) - self.origin
        dx, dy = delta[:, 0], delta[:, 1]
        s = dx * self.direction[:, 0] + dy * self.direction[:, 1]
        r = dx * self.lateral[:, 0] + dy * self.lateral[:, 1]
        lane_heading = self.heading.copy()
        if len(self.sines):
            k = self.sines
            wave = self.pulsation[k] * s[k] + self.phase[k]
            r[k] -= self.amplitude[k] * np.sin(wave)
            lane_heading[k] += np.arctan(self.amplitude[k] * self.pulsation[k] * np.cos(wave))
        if len(self.circles):
            k = self.circles
            start, turn, radius = self.start_phase[k], self.turn[k], self.radius[k]
            phi = start + _wrap_to_pi(np.arctan2(dy[k], dx[k]) - start)
            s[k] = turn * (phi - start) * radius
            r[k] = turn * (radius - np.sqrt(dx[k] ** 2 + dy[k] ** 2))
            lane_heading[k] = turn * s[k] / radius + start + np.pi / 2 * turn
        d = np.abs(r) + np.maximum(s - self.length, 0.0) + np.maximum(-s, 0.0)
        if heading is not None:
            d += np.abs(_wrap_to_pi(heading - lane_heading))
        for k in self.scalar:
            d[k] = _exact(self.lanes[k], position, heading)
        return d


def _wrap_to_pi(x: np.ndarray) -> np.ndarray:
    return ((x + np.pi) % (2 * np.pi)) - np.pi


def _exact(lane: AbstractLane, position: np.ndarray, heading: float | None) -> float:
    return float(lane.distance_with_heading(position, heading))


class IndexedRoadNetwork(RoadNetwork):
    """A :class:`RoadNetwork` whose :meth:`get_closest_lane_index` is vectorised (same
    answers; see the module). The lane table is built on first use and again after
    :meth:`add_lane`."""

    def add_lane(self, _from: str, _to: str, lane: AbstractLane) -> None:
        super().add_lane(_from, _to, lane)
        self._lane_table = None

    def get_closest_lane_index(
        self, position: np.ndarray, heading: float | None = None
    ) -> LaneIndex:
        table = getattr(self, "_lane_table", None)
        if table is None:
            table = self._lane_table = _LaneTable(self)
        if table.n_lanes < MIN_LANES:
            return super().get_closest_lane_index(position, heading)
        d = table.distances(position, heading)
        near = np.flatnonzero(d <= d.min() + TIE_MARGIN)
        if len(near) == 1:
            return table.indexes[int(near[0])]
        exact = [_exact(table.lanes[k], position, heading) for k in near]
        return table.indexes[int(near[int(np.argmin(exact))])]


class CachedRegulatedRoad(RegulatedRoad):
    """A :class:`RegulatedRoad` predicting each vehicle's path once per rule pass (same
    decisions; see the module)."""

    _paths: dict[int, tuple] | None = None

    def enforce_road_rules(self) -> None:
        self._paths = {}
        try:
            super().enforce_road_rules()
        finally:
            self._paths = None

    def _path(self, vehicle: Any) -> tuple:
        """``(positions, headings, positions as an array)`` of ``vehicle``'s
        constant-speed path at the check times, once per pass."""
        key = id(vehicle)
        paths = self._paths if self._paths is not None else {}
        if key not in paths:
            positions, headings = vehicle.predict_trajectory_constant_speed(_CONFLICT_TIMES)
            paths[key] = (positions, headings, np.array(positions, dtype=float))
        return paths[key]

    def is_conflict_possible(  # type: ignore[override]
        self, v1: Any, v2: Any, horizon: int = 3, step: float = 0.25
    ) -> bool:
        """highway-env's ``RegulatedRoad.is_conflict_possible`` on the cached paths (the
        default horizon and step only: the ones its rule pass uses). Its spherical
        pre-check is computed for all times at once; a distance within ``TIE_MARGIN`` of
        the threshold is recomputed by highway-env's own expression."""
        if (horizon, step) != (3, 0.25):
            return RegulatedRoad.is_conflict_possible(v1, v2, horizon, step)
        positions_1, headings_1, xy_1 = self._path(v1)
        positions_2, headings_2, xy_2 = self._path(v2)
        n = min(len(xy_1), len(xy_2))
        delta = xy_2[:n] - xy_1[:n]
        distance = np.sqrt(delta[:, 0] ** 2 + delta[:, 1] ** 2)
        length = v1.LENGTH
        for k in np.flatnonzero(distance <= length + TIE_MARGIN):
            position_1, position_2 = positions_1[k], positions_2[k]
            if np.linalg.norm(position_2 - position_1) > length:  # highway-env's pre-check
                continue
            if utils.rotated_rectangles_intersect(
                (position_1, 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, headings_1[k]),
                (position_2, 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, headings_2[k]),
            ):
                return True
        return False


_CONFLICT_TIMES = np.arange(0.25, 3, 0.25)  # [s] highway-env's conflict check times


def fast_road(road: Road) -> Road:
    """Give ``road`` (in place) the indexed network and, for a :class:`RegulatedRoad`,
    the cached right-of-way pass; returns it."""
    index_lanes(road.network)
    if type(road) is RegulatedRoad:
        road.__class__ = CachedRegulatedRoad
    return road


def plain_road(road: Road) -> Road:
    """Undo :func:`fast_road`: highway-env's own code again."""
    plain_lanes(road.network)
    if type(road) is CachedRegulatedRoad:
        road.__class__ = RegulatedRoad
    return road


def index_lanes(network: RoadNetwork) -> RoadNetwork:
    """Make ``network`` an :class:`IndexedRoadNetwork` in place (and return it)."""
    if not isinstance(network, IndexedRoadNetwork):
        network.__class__ = IndexedRoadNetwork
        network._lane_table = None
    return network


def plain_lanes(network: Any) -> RoadNetwork:
    """Undo :func:`index_lanes`: highway-env's own scan again (for comparisons)."""
    if isinstance(network, IndexedRoadNetwork):
        network.__class__ = RoadNetwork
        network.__dict__.pop("_lane_table", None)
    return network
