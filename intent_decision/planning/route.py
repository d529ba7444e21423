"""The ego's reference paths on a scenario's road: lane centre lines along its route.

This is the map a real planner has: static geometry, built once per scenario from the
scenario's road network (no vehicle, no simulator state). :class:`EgoRoute` answers, for
the ego's position and heading, the centre line it will follow when keeping its lane or
changing to a neighbouring one: the current lane from the ego's position to its end, then
the route's next lanes to the scenario's destination (the geometric continuation of each
lane; straight on where the scenario has no destination), sampled every ``step`` metres.
"""

from __future__ import annotations

import itertools
import math
import sys
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from intent_decision.scenarios import get_scenario


@dataclass(frozen=True)
class Path:
    """A centre line sampled along its arc length, starting at the start of a lane."""

    s: np.ndarray
    """Arc length of each sample ``(M,)`` [m]."""
    xy: np.ndarray
    """World-frame position of each sample ``(M, 2)`` [m]."""
    heading: np.ndarray
    """Heading of each sample ``(M,)``, unwrapped (continuous) [rad]."""

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(..., 2)`` and headings ``(...)`` at arc lengths ``s`` (clamped to
        the path)."""
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        return np.stack([x, y], axis=-1), np.interp(s, self.s, self.heading)


_MAPS: dict[str, str] = {}  # scenario -> the Lanelet2 map planned on instead of its road


def use_map(scenario: str, path: str | None) -> None:
    """Plan on the Lanelet2 map at ``path`` (``.osm``, :mod:`intent_decision.maps`)
    wherever this process plans for ``scenario`` (the plan check, the shield, the ego's
    and the SVs' lanes); None: the scenario's own road, the one ``evaluate`` builds. The
    ROS nodes call it at configure with their ``map`` parameter (one scenario per node).
    The map is loaded (and checked) now.

    :raises ValueError: a map that does not load (one line).
    """
    if path:
        from intent_decision.maps.lanelet_map import load_road

        load_road(path)  # fail now, with the map's own error
        _MAPS[scenario] = str(path)
    else:
        _MAPS.pop(scenario, None)


def road_network(scenario: str) -> Any:
    """The road the planners plan on for ``scenario``: the map :func:`use_map` set, else
    the scenario's highway-env road network (static: each built once per process)."""
    return _road(scenario, _MAPS.get(scenario))


@lru_cache(maxsize=8)
def _road(scenario: str, map_path: str | None) -> Any:
    if map_path is not None:
        from intent_decision.maps.lanelet_map import load_road

        return load_road(map_path)
    from intent_decision.scenarios import make_env

    env = make_env(scenario)
    try:
        env.reset(seed=0)
        return env.unwrapped.road.network
    finally:
        env.close()


def _highway_lanes() -> tuple[type, type, type] | None:
    """highway-env's (StraightLane, SineLane, CircularLane) where highway-env is imported,
    else None: then no lane is one of theirs (a map road's lanes), and highway-env is not
    imported for the question."""
    module = sys.modules.get("highway_env.road.lane")
    return None if module is None else (module.StraightLane, module.SineLane, module.CircularLane)


class EgoRoute:
    """Reference paths of the ego on ``scenario``'s road (see the module docstring).

    :param step: spacing of the path samples [m].
    :param length: how far ahead a path reaches at most [m].
    """

    BACK = 20.0
    """How far a path reaches back before the start of its first lane [m]."""

    def __init__(self, scenario: str, step: float = 1.0, length: float = 250.0) -> None:
        self.scenario = get_scenario(scenario)
        self.network = road_network(scenario)
        self.destination = self.scenario.destination
        self.step, self.length = float(step), float(length)
        self._lane_index: tuple | None = None
        self._paths: dict[tuple, Path] = {}

    def reset(self) -> None:
        """Forget the lane found last (call at every episode start): the next
        :meth:`lane_of` scans the network, so an episode never starts on the lane the last
        one ended on."""
        self._lane_index = None

    def lane_of(self, position: np.ndarray, heading: float) -> tuple:
        """The lane index ``(from, to, id)`` the ego is on: the last one while the ego is
        on it, else the route's next one once the ego is past its end, else (first call,
        or off every expected lane) the network's closest lane, a scan of every lane."""
        # the ego follows its route: a lane once found is kept while the ego is roughly
        # on it (lanes of the roundabout's ring and its exits overlap at the junctions)
        index, slack = self._lane_index, 3.0
        for _ in range(4):
            if index is None:
                break
            lane = self.network.get_lane(index)
            s, lat = lane.local_coordinates(position)
            if s > lane.length:
                following = self._next_lanes(index)
                index = following[0] if following else None
                continue
            if s >= -10.0 and abs(lat) <= lane.width_at(s) / 2 + slack:
                self._lane_index = index
                return index
            break
        self._lane_index = tuple(self.network.get_closest_lane_index(position, heading))
        return self._lane_index

    def neighbour(self, lane_index: tuple, offset: int) -> tuple | None:
        """The lane ``offset`` lanes to the right (+) or left (-) of ``lane_index`` on the
        same road, or None where there is none."""
        _from, _to, _id = lane_index
        k = int(_id) + int(offset)
        if 0 <= k < len(self.network.graph[_from][_to]):
            return (_from, _to, k)
        return None

    def local(self, lane_index: tuple, position: np.ndarray) -> tuple[float, float]:
        """Arc length along and lateral offset from ``lane_index``'s centre [m]."""
        s, lat = self.network.get_lane(lane_index).local_coordinates(position)
        return float(s), float(lat)

    def path(self, lane_index: tuple) -> Path:
        """The centre line from the start of ``lane_index`` along the route (cached)."""
        key = tuple(lane_index)
        if key not in self._paths:
            self._paths[key] = self._build(key)
        return self._paths[key]

    def _next_lanes(self, lane_index: tuple) -> list[tuple]:
        """The lanes after ``lane_index`` to the destination, each the geometric
        continuation of the previous one."""
        net = self.network
        _from, _to, _ = lane_index
        if self.destination is not None:
            nodes = net.shortest_path(_to, self.destination) or [_to]
        else:
            nodes = [_to]
            while len(nodes) < 20 and net.graph.get(nodes[-1]):
                nodes.append(next(iter(net.graph[nodes[-1]])))
        lanes, prev_index = [], tuple(lane_index)
        for _a, b in itertools.pairwise(nodes):
            prev_index = next_lane_on(net, prev_index, b)
            lanes.append(prev_index)
        return lanes

    def _build(self, lane_index: tuple) -> Path:
        return build_path(
            self.network, [lane_index, *self._next_lanes(lane_index)], self.step, self.length
        )


def next_lane_on(network: Any, lane_index: tuple, to: str) -> tuple:
    """The lane of the road ``lane_index[1]`` -> ``to`` a vehicle takes after
    ``lane_index``, by highway-env's rule (``RoadNetwork.next_lane``): the same lane id
    where the next road has as many lanes, else its lane closest to this one's end."""
    _f, _t, _id = lane_index
    nxt = network.graph[_t][to]
    if len(network.graph[_f][_t]) == len(nxt):
        return (_t, to, int(_id))
    prev = network.get_lane(lane_index)
    end = prev.position(prev.length, 0.0)
    k = min(range(len(nxt)), key=lambda i: network.get_lane((_t, to, i)).distance(end))
    return (_t, to, k)


class LaneMap:
    """The lanes the surrounding vehicles (SVs) may be on, and where each lane leads.

    The static map, as :class:`EgoRoute` is the ego's: for an SV's position and heading,
    the lanes it may be on (several where lanes overlap, as at the start of a junction's
    turns, until they part), tracked by the SV's id from one decision to the next; for a
    lane, every centre line that continues it through the following roads
    (:meth:`branches`: straight on, turning, leaving a roundabout), as far as ``reach``
    beyond its end.

    :param step: spacing of the path samples [m].
    :param reach: how far a branch reaches beyond the end of its first lane [m].
    """

    SLACK = 1.0
    """[m] beyond a lane's half width a vehicle still counts as on it."""
    HEADING = float(np.radians(45.0))
    """[rad] the most a vehicle's heading may differ from its lane's."""
    AMBIGUITY = 1.0
    """[m] lanes whose centre is within this of the nearest one's are kept as well."""

    def __init__(self, scenario: str, step: float = 1.0, reach: float = 100.0) -> None:
        self.network = road_network(scenario)
        self.step, self.reach = float(step), float(reach)
        self._lanes: dict[int, list[tuple]] = {}
        self._branches: dict[tuple, list[int]] = {}  # lane -> ids of its branches
        self._paths: list[Path] = []
        self._joined: tuple | None = None
        self._all = [
            (a, b, k)
            for a, to in self.network.graph.items()
            for b, lanes in to.items()
            for k in range(len(lanes))
        ]
        self._frames = {i: lane_frame(self.network.get_lane(i)) for i in self._all}
        self._length = {i: float(self.network.get_lane(i).length) for i in self._all}
        for index in self._all:  # built now, not in the middle of a decision
            self.branch_ids(index)
        # each lane's bounding box with the tolerances around it, for the full scan
        boxes = []
        for index in self._all:
            lane = self.network.get_lane(index)
            ss = np.linspace(-LANE_BEFORE, lane.length + LANE_BEFORE, 64)
            xy = np.array([lane.position(float(v), 0.0) for v in ss])
            pad = max(lane.width_at(0.0), lane.width_at(lane.length)) / 2 + self.SLACK + 1.0
            boxes.append((*(xy.min(axis=0) - pad), *(xy.max(axis=0) + pad)))
        self._boxes = np.array(boxes)  # (L, 4): x0, y0, x1, y1 [m]

    def reset(self) -> None:
        """Forget the tracked SVs (call at every episode start)."""
        self._lanes = {}

    def lanes_of(self, vid: int, position: np.ndarray, heading: float) -> list[tuple]:
        """``[(lane_index, s, lat), ...]``: the lanes SV ``vid`` may be on, with its arc
        length along and lateral offset from each [m]; empty off the map. Lanes found at
        the last call are followed onto the roads after them; a full scan where none
        fits. A vehicle within a lane is not also counted on the lanes it has left or not
        reached yet (overlapping ends)."""
        x, y = float(position[0]), float(position[1])
        checks: dict[tuple, tuple | None] = {}
        for index in self._lanes.get(int(vid), []):
            local = self._frames[index](x, y)
            if local[0] > self._length[index]:
                for b in self.network.graph.get(index[1], {}):
                    checks.setdefault(next_lane_on(self.network, index, b), None)
            else:
                checks[index] = local
        found = self._fit(checks, x, y, heading) if checks else []
        if not found:  # a full scan of the lanes whose box holds the vehicle
            b = self._boxes
            near = np.flatnonzero((b[:, 0] <= x) & (x <= b[:, 2]) & (b[:, 1] <= y) & (y <= b[:, 3]))
            found = self._fit(dict.fromkeys(self._all[i] for i in near), x, y, heading)
        self._lanes[int(vid)] = [f[0] for f in found]
        return found

    def _fit(self, checks: dict, x: float, y: float, heading: float) -> list[tuple]:
        """The lanes of ``checks`` (lane -> its :func:`lane_frame` numbers, None: not
        computed yet) that the vehicle at ``(x, y)`` is on, by position and heading; see
        :meth:`lanes_of`."""
        fits, within = [], []
        for index, known in checks.items():
            s, lat, lane_heading, width = known if known is not None else self._frames[index](x, y)
            length = self._length[index]
            if not -LANE_BEFORE <= s <= length + LANE_BEFORE or abs(lat) > width / 2 + self.SLACK:
                continue
            if abs((heading - lane_heading + math.pi) % (2 * math.pi) - math.pi) <= self.HEADING:
                fits.append((index, float(s), float(lat)))
                within.append(0.0 <= s <= length)
        if any(within):
            fits = [f for f, w in zip(fits, within, strict=True) if w]
        if not fits:
            return []
        best = min(abs(f[2]) for f in fits)
        return [f for f in fits if abs(f[2]) <= best + self.AMBIGUITY]

    def branches(self, lane_index: tuple) -> list[Path]:
        """Every centre line from the start of ``lane_index`` on through the roads that
        follow it, each reaching ``reach`` beyond the lane's end (or to the map's end)."""
        return [self._paths[i] for i in self.branch_ids(lane_index)]

    def branch_ids(self, lane_index: tuple) -> list[int]:
        """The ids of :meth:`branches` (built once per lane), for :meth:`positions`."""
        key = tuple(lane_index)
        if key not in self._branches:
            first = self.network.get_lane(key).length
            sequences, stack = [], [([key], first)]
            while stack:
                lanes, length = stack.pop()
                nexts = list(self.network.graph.get(lanes[-1][1], {}))
                if length >= first + self.reach or not nexts:
                    sequences.append(lanes)
                    continue
                last = self.network.get_lane(lanes[-1])
                onward = 0
                for b in nexts:
                    nxt = next_lane_on(self.network, lanes[-1], b)
                    turn = self.network.get_lane(nxt).heading_at(0.0) - last.heading_at(last.length)
                    if math.cos(turn) < 0.0:  # no branch turns back where it came from
                        continue
                    stack.append(([*lanes, nxt], length + self.network.get_lane(nxt).length))
                    onward += 1
                if not onward:
                    sequences.append(lanes)
            ids = []
            for seq in sequences:
                ids.append(len(self._paths))
                self._paths.append(build_path(self.network, seq, self.step, first + self.reach))
            self._branches[key] = ids
            self._joined = None
        return self._branches[key]

    def positions(self, ids: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(P, T, 2)`` and headings ``(P, T)`` at arc lengths ``s`` ``(P, T)``
        along branches ``ids`` ``(P,)`` (clamped to each), all in one interpolation: the
        branches are laid end to end on one arc-length axis."""
        if self._joined is None:
            offsets = np.cumsum([0.0] + [p.s[-1] - p.s[0] + 10.0 for p in self._paths])
            self._joined = (
                np.concatenate(
                    [p.s - p.s[0] + o for p, o in zip(self._paths, offsets, strict=False)]
                ),
                np.concatenate([p.xy for p in self._paths]),
                np.concatenate([p.heading for p in self._paths]),
                offsets[:-1],
                np.array([p.s[0] for p in self._paths]),
                np.array([p.s[-1] for p in self._paths]),
            )
        axis, xy, heading, offset, lo, hi = self._joined
        ids = np.asarray(ids, dtype=np.int64)
        q = np.clip(s, lo[ids, None], hi[ids, None]) - lo[ids, None] + offset[ids, None]
        x, y = np.interp(q, axis, xy[:, 0]), np.interp(q, axis, xy[:, 1])
        return np.stack([x, y], axis=-1), np.interp(q, axis, heading)


def lane_frame(lane: Any) -> Any:
    """``f(x, y) -> (s, lat, heading, width)`` for ``lane`` in plain float arithmetic: the
    same numbers as the lane's ``local_coordinates``, ``heading_at`` and ``width_at`` for
    highway-env's straight, sine and circular lanes, at a fraction of their cost (others:
    those methods)."""
    kinds = _highway_lanes()
    StraightLane, SineLane, CircularLane = kinds or (type(None),) * 3
    if isinstance(lane, StraightLane):
        sx, sy = (float(v) for v in lane.start)
        dx, dy = (float(v) for v in lane.direction)
        lx, ly = (float(v) for v in lane.direction_lateral)
        h0, width = float(lane.heading), float(lane.width)
        if isinstance(lane, SineLane):
            amp, pul, pha = float(lane.amplitude), float(lane.pulsation), float(lane.phase)

            def sine(x: float, y: float) -> tuple[float, float, float, float]:
                s = (x - sx) * dx + (y - sy) * dy
                lat = (x - sx) * lx + (y - sy) * ly - amp * math.sin(pul * s + pha)
                return s, lat, h0 + math.atan(amp * pul * math.cos(pul * s + pha)), width

            return sine

        def straight(x: float, y: float) -> tuple[float, float, float, float]:
            return (x - sx) * dx + (y - sy) * dy, (x - sx) * lx + (y - sy) * ly, h0, width

        return straight
    if isinstance(lane, CircularLane):
        cx, cy = (float(v) for v in lane.center)
        radius, phase0 = float(lane.radius), float(lane.start_phase)
        direction, width = float(lane.direction), float(lane.width)

        def circular(x: float, y: float) -> tuple[float, float, float, float]:
            phi = math.atan2(y - cy, x - cx)
            phi = phase0 + ((phi - phase0 + math.pi) % (2 * math.pi) - math.pi)
            s = direction * (phi - phase0) * radius
            lat = direction * (radius - math.hypot(x - cx, y - cy))
            return s, lat, direction * s / radius + phase0 + math.pi / 2 * direction, width

        return circular

    def generic(x: float, y: float) -> tuple[float, float, float, float]:
        s, lat = lane.local_coordinates(np.array([x, y]))
        return float(s), float(lat), float(lane.heading_at(s)), float(lane.width_at(s))

    return generic


LANE_BEFORE = 5.0
"""[m] how far before a lane's start or beyond its end a vehicle still counts as on it."""


def build_path(network: Any, lanes: list[tuple], step: float, length: float) -> Path:
    """The centre line from the start of ``lanes[0]`` through the following ``lanes`` (each
    starting where the one before ends), sampled every ``step`` metres, at most
    ``length`` m, reaching ``EgoRoute.BACK`` m straight back before the start."""
    StraightLane = (_highway_lanes() or (type(None),))[0]
    net = network
    s_all, xy_all, h_all = [], [], []
    offset, start, end = 0.0, 0.0, None
    for index in lanes:
        lane = net.get_lane(index)
        if end is not None:
            # joins are not always continuous (the roundabout's entries end metres
            # from the ring): join where the next lane is nearest, straight across
            start = float(np.clip(lane.local_coordinates(end)[0], 0.0, lane.length))
            offset += float(np.linalg.norm(lane.position(start, 0.0) - end)) - start
        # a straight lane is exact with its two ends (np.interp is linear)
        span = lane.length - start
        n = 2 if isinstance(lane, StraightLane) else int(np.ceil(span / step)) + 1
        s = np.linspace(start, lane.length, max(n, 2))
        if s_all and offset + s[0] <= s_all[-1][-1] + 1e-6:
            s = s[1:]  # the join is the previous lane's last sample
        s_all.append(offset + s)
        xy_all.append(np.array([lane.position(float(v), 0.0) for v in s]))
        h_all.append(np.array([lane.heading_at(float(v)) for v in s]))
        offset += lane.length
        end = lane.position(lane.length, 0.0)
        if offset >= length:
            break
    # straight back from the start, for an ego not quite on its lane yet
    h0 = h_all[0][0]
    back = xy_all[0][0] - EgoRoute.BACK * np.array([np.cos(h0), np.sin(h0)])
    s_all.insert(0, np.array([-EgoRoute.BACK]))
    xy_all.insert(0, back[None])
    h_all.insert(0, np.array([h0]))
    heading = np.unwrap(np.concatenate(h_all))
    return Path(np.concatenate(s_all), np.concatenate(xy_all), heading)
