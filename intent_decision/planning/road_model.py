"""The road as arrays for the interactive planner's traffic model: every lane of the
scenario's static road network (geometry, width, length, right-of-way ``priority``, speed
limit), where each lane leads (:meth:`RoadModel.branches`: every sequence of lanes
continuing it, straight on or turning, as a :class:`Branch` with its centre line), the
ego's own route, and vectorised lane-local coordinates (highway-env's
``local_coordinates`` for straight, sine and circular lanes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from intent_decision.planning.route import Path, build_path, next_lane_on, road_network

LENGTH, WIDTH = 5.0, 2.0  # [m] highway-env vehicle size
_STRAIGHT, _SINE, _CIRCLE = 0, 1, 2


# --------------------------------------------------------------------------------------
# road
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Branch:
    """A sequence of lanes (ids of :class:`RoadModel`) with its centre line."""

    lanes: tuple[int, ...]
    """Lane ids, each continuing the one before."""
    starts: np.ndarray
    """Arc length along :attr:`path` of each lane's start ``(K,)`` [m]."""
    path: Path
    """The centre line, arc length 0 at the start of the first lane."""


class RoadModel:
    """The scenario's static road as arrays (see the module docstring).

    :param step: spacing of the branch samples [m].
    :param reach: how far a branch reaches beyond the end of its first lane [m].
    """

    MAX_LANES = 8
    """Lanes per branch kept in the padded arrays."""

    def __init__(self, scenario: str, step: float = 1.0, reach: float = 100.0) -> None:
        from highway_env.road.lane import CircularLane, SineLane, StraightLane

        self.scenario = scenario
        self.network = net = road_network(scenario)
        self.step, self.reach = float(step), float(reach)
        self.lanes: list[tuple] = [
            (a, b, k) for a, to in net.graph.items() for b, ls in to.items() for k in range(len(ls))
        ]
        self.index = {lane: i for i, lane in enumerate(self.lanes)}
        n = len(self.lanes)
        self.kind = np.full(n, _STRAIGHT)
        self.origin = np.zeros((n, 2))  # straight/sine: start; circle: centre [m]
        self.direction = np.zeros((n, 2))
        self.lateral = np.zeros((n, 2))
        self.amplitude = np.zeros(n)  # [m]
        self.pulsation = np.zeros(n)  # [rad/m]
        self.phase = np.zeros(n)  # [rad]
        self.radius = np.ones(n)  # [m]
        self.start_phase = np.zeros(n)  # [rad]
        self.turn = np.ones(n)  # +1 clockwise
        self.length = np.zeros(n)  # [m]
        self.width = np.zeros(n)  # [m]
        self.priority = np.zeros(n, dtype=np.int64)  # right of way, higher goes first
        self.speed_limit = np.full(n, np.inf)  # [m/s]
        for k, index in enumerate(self.lanes):
            lane = net.get_lane(index)
            if isinstance(lane, CircularLane):
                self.kind[k] = _CIRCLE
                self.origin[k] = lane.center
                self.radius[k] = lane.radius
                self.start_phase[k] = lane.start_phase
                self.turn[k] = lane.direction
            elif isinstance(lane, StraightLane):
                self.origin[k] = lane.start
                self.direction[k] = lane.direction
                self.lateral[k] = lane.direction_lateral
                if isinstance(lane, SineLane):
                    self.kind[k] = _SINE
                    self.amplitude[k] = lane.amplitude
                    self.pulsation[k] = lane.pulsation
                    self.phase[k] = lane.phase
            else:  # pragma: no cover - no other lane type on our maps
                raise TypeError(f"unsupported lane type {type(lane).__name__}")
            self.length[k] = lane.length
            self.width[k] = lane.width_at(0.0)
            self.priority[k] = int(getattr(lane, "priority", 0))
            if getattr(lane, "speed_limit", None) is not None:
                self.speed_limit[k] = float(lane.speed_limit)
        self._has_sine = bool((self.kind == _SINE).any())
        self._has_circle = bool((self.kind == _CIRCLE).any())
        self.branch_list: list[Branch] = []
        self._branches: dict[int, list[int]] = {}
        self._routes: dict[tuple[int, str | None], int] = {}
        self._joined: tuple | None = None
        for lid in range(n):  # built now, not in the middle of a decision
            self.branches(lid)

    # ------------------------------------------------------------------ geometry
    def local(self, lane: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length along and lateral offset from lanes ``lane`` (ids, any shape) of
        positions ``xy`` ``(..., 2)`` (broadcast), as highway-env's
        ``lane.local_coordinates`` [m]."""
        dx = xy[..., 0] - self.origin[lane, 0]
        dy = xy[..., 1] - self.origin[lane, 1]
        s = dx * self.direction[lane, 0] + dy * self.direction[lane, 1]
        lat = dx * self.lateral[lane, 0] + dy * self.lateral[lane, 1]
        kind = self.kind[lane]
        if self._has_sine:
            wave = self.pulsation[lane] * s + self.phase[lane]
            lat = np.where(kind == _SINE, lat - self.amplitude[lane] * np.sin(wave), lat)
        if self._has_circle:
            start, turn, radius = self.start_phase[lane], self.turn[lane], self.radius[lane]
            phi = start + (np.arctan2(dy, dx) - start + np.pi) % (2 * np.pi) - np.pi
            circle = kind == _CIRCLE
            s = np.where(circle, turn * (phi - start) * radius, s)
            lat = np.where(circle, turn * (radius - np.hypot(dx, dy)), lat)
        return s, lat

    def successors(self, lid: int) -> list[int]:
        """The lanes a vehicle on lane ``lid`` may take next (no turning back)."""
        index = self.lanes[lid]
        last = self.network.get_lane(index)
        out = []
        for b in self.network.graph.get(index[1], {}):
            nxt = next_lane_on(self.network, index, b)
            turn = self.network.get_lane(nxt).heading_at(0.0) - last.heading_at(last.length)
            if math.cos(turn) >= 0.0:
                out.append(self.index[nxt])
        return out

    def branches(self, lid: int) -> list[int]:
        """Ids (into :attr:`branch_list`) of every branch from the start of lane ``lid``
        on through the lanes after it, ``reach`` beyond its end (or to the map's end)."""
        lid = int(lid)
        if lid not in self._branches:
            first = float(self.length[lid])
            sequences, stack = [], [([lid], first)]
            while stack:
                seq, length = stack.pop()
                nexts = self.successors(seq[-1]) if length < first + self.reach else []
                if not nexts or len(seq) >= self.MAX_LANES:
                    sequences.append(seq)
                    continue
                for nxt in nexts:
                    stack.append(([*seq, nxt], length + float(self.length[nxt])))
            self._branches[lid] = [self._add(seq) for seq in sequences]
        return self._branches[lid]

    def route(self, lid: int, destination: str | None) -> int:
        """Id of the branch from lane ``lid`` to ``destination`` (the ego's route: the
        shortest path, lanes by highway-env's ``next_lane`` rule; straight on without a
        destination)."""
        key = (int(lid), destination)
        if key not in self._routes:
            net, index = self.network, self.lanes[int(lid)]
            if destination is not None:
                nodes = net.shortest_path(index[1], destination) or [index[1]]
            else:
                nodes = [index[1]]
                while len(nodes) < 20 and net.graph.get(nodes[-1]):
                    nodes.append(next(iter(net.graph[nodes[-1]])))
            seq, prev = [int(lid)], index
            for b in nodes[1:]:
                prev = next_lane_on(net, prev, b)
                seq.append(self.index[prev])
            self._routes[key] = self._add(seq, length=250.0)
        return self._routes[key]

    def _add(self, seq: list[int], length: float | None = None) -> int:
        lanes = [self.lanes[i] for i in seq]
        reach = float(self.length[seq[0]]) + self.reach if length is None else length
        path = build_path(self.network, lanes, self.step, reach)
        self.branch_list.append(Branch(tuple(seq), self._starts(lanes), path))
        self._joined = None
        return len(self.branch_list) - 1

    def _starts(self, lanes: list[tuple]) -> np.ndarray:
        """Arc length of each lane's start along :func:`build_path`'s centre line."""
        offset, end, out = 0.0, None, []
        for index in lanes:
            lane = self.network.get_lane(index)
            if end is not None:
                start = float(np.clip(lane.local_coordinates(end)[0], 0.0, lane.length))
                offset += float(np.linalg.norm(lane.position(start, 0.0) - end)) - start
            out.append(offset)
            offset += lane.length
            end = lane.position(lane.length, 0.0)
        return np.asarray(out)

    def tables(self) -> tuple[np.ndarray, ...]:
        """The branches as arrays (rebuilt after a new branch): the joined arc-length
        axis, positions and headings of all centre lines laid end to end, each branch's
        offset on it and arc-length range, and its lanes and lane starts padded to
        ``MAX_LANES`` ``(B, K)`` (starts padded with +inf, lanes with the last one)."""
        if self._joined is None:
            paths = [b.path for b in self.branch_list]
            offsets = np.cumsum([0.0] + [p.s[-1] - p.s[0] + 10.0 for p in paths])
            k = self.MAX_LANES
            lanes = np.array(
                [list(b.lanes) + [b.lanes[-1]] * (k - len(b.lanes)) for b in self.branch_list]
            )
            starts = np.full((len(paths), k), np.inf)
            for i, b in enumerate(self.branch_list):
                starts[i, : len(b.lanes)] = b.starts
            self._joined = (
                np.concatenate([p.s - p.s[0] + o for p, o in zip(paths, offsets, strict=False)]),
                np.concatenate([p.xy for p in paths]),
                np.concatenate([p.heading for p in paths]),
                offsets[:-1],
                np.array([p.s[0] for p in paths]),
                np.array([p.s[-1] for p in paths]),
                lanes,
                starts,
            )
        return self._joined

    def positions(self, bid: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(..., 2)`` [m] and headings ``(...)`` [rad] at arc lengths ``s``
        along branches ``bid`` (broadcast; clamped to each branch)."""
        axis, xy, heading, offset, lo, hi = self.tables()[:6]
        q = np.clip(s, lo[bid], hi[bid]) - lo[bid] + offset[bid]
        return (
            np.stack([np.interp(q, axis, xy[:, 0]), np.interp(q, axis, xy[:, 1])], axis=-1),
            np.interp(q, axis, heading),
        )

    def lane_at(self, bid: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The lane id, lane-local arc length [m] and index in its branch of arc length
        ``s`` along branches ``bid`` (broadcast)."""
        lanes, starts = self.tables()[6:]
        s = np.asarray(s, dtype=np.float64)
        bid = np.broadcast_to(bid, np.broadcast_shapes(np.shape(bid), s.shape))
        s = np.broadcast_to(s, bid.shape)
        seg = (s[..., None] >= starts[bid, 1:]).sum(axis=-1)
        return lanes[bid, seg], s - starts[bid, seg], seg
