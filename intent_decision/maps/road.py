"""The road as data: lanes as sampled centre lines, a graph of roads between nodes.

:class:`PolylineLane` and :class:`MapRoad` answer what the planners
(:mod:`intent_decision.planning.route`, :mod:`~intent_decision.planning.shield`,
:mod:`~intent_decision.planning.road_model`) ask highway-env's ``AbstractLane`` and
``RoadNetwork``, with the same names and conventions, so a road loaded from a map
(:func:`intent_decision.maps.load_road`) is a drop-in for the network highway-env builds:

* a lane index is ``(from, to, k)``: the ``k``-th lane of the road from node ``from`` to
  node ``to``; ``graph[from][to]`` lists the road's lanes, ``k`` increasing towards the
  lanes' positive lateral side;
* a lane's local coordinates are ``(s, lat)``: ``s`` [m] along the centre line from its
  start (``0 <= s <= length`` on the lane), ``lat`` [m] along the lane's lateral axis,
  positive on the side of ``(-sin h, cos h)`` for heading ``h`` (highway-env's
  ``direction_lateral``);
* headings [rad] are ``atan2(dy, dx)`` in the road's frame, speeds [m/s].

No simulator and no map library here: numpy only.

**Geometry.** A lane is its centre line sampled at points ``p_i`` with stations ``s_i``
(arc length, or any increasing parametrisation the map gives: highway-env's sine lanes
are parametrised along their base line) and a unit lateral axis ``l_i`` per point (the
left normal of the centre line, or the direction from the right to the left boundary
where the map pairs boundary points with centre points). Between two samples the centre
line is the straight segment, the station and the heading are interpolated linearly and
the lateral axis is the normalised linear blend of the two, so that
``position(s, lat) = p(s) + lat * l(s)`` is continuous and :meth:`local_coordinates` is
its inverse (on a circular arc the lateral lines are exactly radial). Before the start
and beyond the end a lane continues on the arc of its last ``END_SPAN`` m's curvature (a
straight line after a straight end; a circular lane's circle, as highway-env's do) for
``EXTEND`` m at most (then straight on): the few metres beyond its ends the planners look.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

LaneIndex = tuple[str, str, int]

_EPS = 1e-9


def wrap_to_pi(x: float) -> float:
    """``x`` wrapped to ``[-pi, pi)`` (highway-env's ``utils.wrap_to_pi``)."""
    return ((x + np.pi) % (2 * np.pi)) - np.pi


def vertex_headings(xy: np.ndarray) -> np.ndarray:
    """Heading [rad] of a polyline at each of its points ``(n, 2)``, unwrapped: between two
    segments the tangent of the parabola through the three points (the exact tangent on a
    uniformly sampled circular arc), at the two ends the segment's heading extrapolated by
    as much as it turns to the next point (exact on an arc too)."""
    d = np.diff(xy, axis=0)
    phi = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    if phi.size == 1:
        return np.array([phi[0], phi[0]])
    seg = np.hypot(d[:, 0], d[:, 1])
    a, b = seg[:-1], seg[1:]
    inner = (b * phi[:-1] + a * phi[1:]) / (a + b)
    first = 2 * phi[0] - inner[0]
    last = 2 * phi[-1] - inner[-1]
    return np.concatenate([[first], inner, [last]])


class PolylineLane:
    """A lane given by its sampled centre line (see the module docstring).

    :param xy: centre line points ``(n, 2)`` [m], ``n >= 2``, in driving order.
    :param s: station of each point ``(n,)`` [m], strictly increasing (shifted to start at
        0); None: the arc length of the polyline.
    :param lateral: unit lateral axis at each point ``(n, 2)``, pointing to the lane's
        positive lateral side; None: the left normal ``(-sin h, cos h)``.
    :param width: lane width [m], one value or one per point.
    :param priority: right of way (higher goes first), as highway-env's lanes.
    :param speed_limit: [m/s], None: none given.
    :param lanelet_id: the map element the lane comes from, if any.
    """

    MAX_CURVATURE: float = 0.25
    """[1/m] the sharpest bend an end's extension continues."""
    EXTEND: float = 10.0
    """[m] how far an end's extension bends (straight on beyond)."""
    END_SPAN: float = 2.0
    """[m] the stretch at each end whose curvature the extension continues."""
    VEHICLE_LENGTH: float = 5.0
    """[m] as highway-env's ``AbstractLane.VEHICLE_LENGTH`` (:meth:`on_lane`)."""

    def __init__(
        self,
        xy: np.ndarray,
        s: np.ndarray | None = None,
        lateral: np.ndarray | None = None,
        width: float | np.ndarray = 4.0,
        priority: int = 0,
        speed_limit: float | None = None,
        lanelet_id: int | None = None,
        forbidden: bool = False,
    ) -> None:
        xy = np.array(xy, dtype=np.float64).reshape(-1, 2)
        keep = np.ones(len(xy), dtype=bool)  # drop repeated points
        keep[1:] = np.hypot(*np.diff(xy, axis=0).T) > 1e-9
        xy = xy[keep]
        if len(xy) < 2:
            raise ValueError("a lane needs a centre line of at least two distinct points")
        seg = np.hypot(*np.diff(xy, axis=0).T)
        if s is None:
            s = np.concatenate([[0.0], np.cumsum(seg)])
        else:
            s = np.asarray(s, dtype=np.float64).reshape(-1)[keep]
            if s.shape != (len(xy),):
                raise ValueError(f"s must have one value per point, got {s.shape}")
            s = s - s[0]
        if not (np.diff(s) > 0).all():
            raise ValueError("the stations s of a lane's centre line must increase")
        heading = vertex_headings(xy)
        normal = np.stack([-np.sin(heading), np.cos(heading)], axis=-1)
        if lateral is None:
            lat_axis = normal
        else:
            lat_axis = np.asarray(lateral, dtype=np.float64).reshape(-1, 2)[keep]
            lat_axis = lat_axis / np.hypot(*lat_axis.T)[:, None]
            if ((lat_axis * normal).sum(axis=1) < 0.1).any():
                raise ValueError("a lateral axis must point to the lane's left normal side")
        widths = np.broadcast_to(np.asarray(width, dtype=np.float64), (len(keep),))[keep]
        self.xy, self.s, self.heading_samples, self.lateral = xy, s, heading, lat_axis
        self.widths = np.array(widths)
        self.length = float(s[-1])
        self.width = float(self.widths[0])
        self.priority = int(priority)
        self.speed_limit = None if speed_limit is None else float(speed_limit)
        self.lanelet_id = lanelet_id
        self.forbidden = bool(forbidden)
        self.line_types: list[int] = [1, 1]
        # per segment, for local_coordinates
        self._p = xy[:-1]
        self._e = np.diff(xy, axis=0)
        self._l = lat_axis[:-1]
        self._dl = np.diff(lat_axis, axis=0)
        self._ds = np.diff(s)
        self._seg = [
            tuple(float(v) for v in row)
            for row in np.column_stack(
                [
                    self._p,
                    self._e,
                    self._l,
                    self._dl,
                    _cross(self._l, self._e),
                    _cross(self._dl, self._e),
                ]
            )
        ]
        self._ends(heading, lat_axis, seg)
        self._s_list = [float(v) for v in s]
        self._h_list = [float(v) for v in heading]
        self._uniform_width = bool(np.all(self.widths == self.widths[0]))

    def _ends(self, heading: np.ndarray, lat_axis: np.ndarray, seg: np.ndarray) -> None:
        """How the lane goes on beyond its two ends (tangents, stations per metre, and arcs
        of the ends' curvature)."""
        # the two ends: tangent and stations per metre of the end segments
        self._tangent = [
            np.array([math.cos(heading[0]), math.sin(heading[0])]),
            np.array([math.cos(heading[-1]), math.sin(heading[-1])]),
        ]
        self._scale = [float(self._ds[0] / seg[0]), float(self._ds[-1] / seg[-1])]
        # the extensions beyond the two ends: arcs of the ends' curvature, measured over
        # the last END_SPAN m (or half the lane), the lateral axis turning as it does there
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        span = min(self.END_SPAN, arc[-1] / 2)
        first = max(int(np.searchsorted(arc, span)), 1)
        last = min(int(np.searchsorted(arc, arc[-1] - span, side="right")) - 1, len(arc) - 2)
        ends = ((0, first), (last, len(arc) - 1))
        axis_angle = np.unwrap(np.arctan2(lat_axis[:, 1], lat_axis[:, 0]))
        cap = self.MAX_CURVATURE
        self._curvature = [
            float(np.clip((heading[b] - heading[a]) / (arc[b] - arc[a]), -cap, cap))
            for a, b in ends
        ]
        self._spin = [  # [rad/m]
            float(np.clip((axis_angle[b] - axis_angle[a]) / (arc[b] - arc[a]), -cap, cap))
            for a, b in ends
        ]
        self._reach = [  # [m] the arc's length: an angle of 1 rad at most
            min(self.EXTEND, 1.0 / max(abs(c), abs(w), 1e-12)) if c or w else math.inf
            for c, w in zip(self._curvature, self._spin, strict=True)
        ]

    # ------------------------------------------------------------------ queries
    def _segment(self, s: float) -> int:
        i = bisect.bisect_right(self._s_list, s) - 1
        return min(max(i, 0), len(self._s_list) - 2)

    def position(self, longitudinal: float, lateral: float) -> np.ndarray:
        """World position [m] of local coordinates ``(longitudinal, lateral)``."""
        s, lat = float(longitudinal), float(lateral)
        if s < 0.0 or s > self.length:
            end = 0 if s < 0.0 else 1
            k = 0 if end == 0 else -1
            u = (s - self._s_list[k]) / self._scale[end]  # [m] along the extension
            point, _, axis, _ = self._extension(end, u)
            return point + lat * axis
        i = self._segment(s)
        px, py, ex, ey, lx, ly, dlx, dly, _, _ = self._seg[i]
        t = (s - self._s_list[i]) / (self._s_list[i + 1] - self._s_list[i])
        ax, ay = lx + t * dlx, ly + t * dly
        k = lat / math.hypot(ax, ay)
        return np.array([px + t * ex + k * ax, py + t * ey + k * ay])

    def heading_at(self, longitudinal: float) -> float:
        """Heading [rad] of the centre line at ``longitudinal`` (on the extensions beyond
        the ends: turning at the ends' curvature)."""
        s = float(longitudinal)
        if s <= 0.0 or s >= self.length:
            end = 0 if s <= 0.0 else 1
            u = (s - self._s_list[-end]) / self._scale[end]  # [m] along the extension
            u = min(max(u, -self._reach[end]), self._reach[end])  # straight on beyond
            return self._h_list[-end] + self._curvature[end] * u
        i = self._segment(s)
        t = (s - self._s_list[i]) / (self._s_list[i + 1] - self._s_list[i])
        h = self._h_list
        return h[i] + t * (h[i + 1] - h[i])

    def width_at(self, longitudinal: float) -> float:
        """Lane width [m] at ``longitudinal`` (the end widths beyond the ends)."""
        if self._uniform_width:
            return self.width
        return float(np.interp(float(longitudinal), self.s, self.widths))

    def local_coordinates(self, position: np.ndarray) -> tuple[float, float]:
        """``(s, lat)`` [m] of world position ``position``: on the segment whose lateral
        lines enclose it, nearest the centre line where several do (inside a tight bend),
        else on the extension of the start or the end."""
        x, y = float(position[0]), float(position[1])
        n = len(self._seg)
        if n <= self.WINDOW:
            window = range(n)
        else:  # the segments around the nearest sample, all of them if none encloses it
            d2 = (self.xy[:, 0] - x) ** 2 + (self.xy[:, 1] - y) ** 2
            i = int(np.argmin(d2))
            window = range(max(i - 3, 0), min(i + 3, n))
        found = self._enclosing(x, y, window)
        if found is None and n > self.WINDOW:
            found = self._enclosing(x, y, range(n))
        return found if found is not None else self._beyond(x, y)

    WINDOW = 8
    """Lanes of up to this many segments are searched whole."""

    def _enclosing(self, x: float, y: float, window: range) -> tuple[float, float] | None:
        """Local coordinates on the segment of ``window`` whose lateral lines enclose
        ``(x, y)`` nearest the centre line, None where none does."""
        best = None
        for i in window:
            px, py, ex, ey, lx, ly, dlx, dly, cross_le, cross_dle = self._seg[i]
            ax, ay = x - px, y - py
            c = lx * ay - ly * ax  # cross(l, A)
            b = (dlx * ay - dly * ax) - cross_le
            a = -cross_dle
            if b <= 0.0:
                continue
            disc = b * b - 4.0 * a * c
            if disc < 0.0:
                continue
            q = -0.5 * (b + math.sqrt(disc))  # the root nearest -c/b, stably
            t = c / q
            if t < -_EPS or t > 1.0 + _EPS:
                continue
            t = min(max(t, 0.0), 1.0)
            axis_x, axis_y = lx + t * dlx, ly + t * dly
            lat = ((ax - t * ex) * axis_x + (ay - t * ey) * axis_y) / math.hypot(axis_x, axis_y)
            if best is None or abs(lat) < abs(best[1]):
                best = (self._s_list[i] + t * (self._s_list[i + 1] - self._s_list[i]), lat)
        return best

    def _extension(
        self, end: int, u: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Point, tangent (d point / du), lateral axis and d axis / du of the extension of
        end ``end`` ``u`` m beyond it (negative: back from the start): an arc of the end's
        curvature, its lateral axis turning as fast as at the end (with the arc on a
        circular lane, not at all on a sine lane's base-line parametrisation), for
        ``_reach`` m, then straight on."""
        reach = self._reach[end]
        if abs(u) > reach:
            edge = math.copysign(reach, u)
            point, tangent, axis, _ = self._extension(end, edge)
            return point + (u - edge) * tangent, tangent, axis, np.zeros(2)
        k = 0 if end == 0 else -1
        kappa, spin = self._curvature[end], self._spin[end]
        h = self._h_list[k] + kappa * u
        tangent = np.array([math.cos(h), math.sin(h)])
        if abs(kappa) < 1e-9:
            point = self.xy[k] + u * self._tangent[end]
        else:
            h0 = self._h_list[k]
            point = (
                self.xy[k]
                + np.array([math.sin(h) - math.sin(h0), math.cos(h0) - math.cos(h)]) / kappa
            )
        axis = _rotate(self.lateral[k], spin * u)
        return point, tangent, axis, spin * np.array([-axis[1], axis[0]])

    def _beyond(self, x: float, y: float) -> tuple[float, float]:
        """Local coordinates on the extensions of the two ends (the one the position is
        before or beyond; the nearest sample where neither)."""
        best = None
        for end, k in ((0, 0), (1, -1)):
            found = self._on_extension(end, k, x, y)
            if found is None:
                continue
            u, lat = found
            if (end == 0 and u < 0) or (end == 1 and u > 0):
                cand = (abs(lat) + abs(u), self._s_list[k] + u * self._scale[end], lat)
                if best is None or cand[0] < best[0]:
                    best = cand
        if best is not None:
            return float(best[1]), float(best[2])
        d = np.hypot(x - self.xy[:, 0], y - self.xy[:, 1])
        i = int(np.argmin(d))
        lx, ly = self.lateral[i]
        return float(self.s[i]), float((x - self.xy[i, 0]) * lx + (y - self.xy[i, 1]) * ly)

    def _on_extension(self, end: int, k: int, x: float, y: float) -> tuple[float, float] | None:
        """``(u, lat)``: metres ``u`` along the extension of end ``end`` (negative: back
        from the start) and the lateral offset of ``(x, y)``: on its straight part beyond
        the arc, else on the arc (Newton's method from the end's tangent), None where that
        does not converge."""
        reach = self._reach[end]
        target = np.array([x, y])
        direction = -1.0 if end == 0 else 1.0
        if math.isfinite(reach):  # the straight part beyond the arc
            point, tangent, axis, _ = self._extension(end, direction * reach)
            w, lat = _solve(tangent, axis, target - point)
            if w * direction >= 0:
                return direction * reach + w, lat
        u, lat = _solve(self._tangent[end], self.lateral[k], target - self.xy[k])
        if not math.isfinite(reach):
            return u, lat
        u = min(max(u, -reach), reach)
        for _ in range(30):
            point, tangent, axis, daxis = self._extension(end, u)
            residual = point + lat * axis - target
            du, dlat = _solve(tangent + lat * daxis, axis, residual)
            u, lat = min(max(u - du, -reach), reach), lat - dlat
            if du * du + dlat * dlat < 1e-20:
                return u, lat
        return None

    # --------------------------------------------- highway-env's derived queries
    def local_angle(self, heading: float, long_offset: float) -> float:
        return wrap_to_pi(heading - self.heading_at(long_offset))

    def distance(self, position: np.ndarray) -> float:
        """highway-env's L1 distance [m] from a position to the lane."""
        s, r = self.local_coordinates(position)
        return abs(r) + max(s - self.length, 0) + max(0 - s, 0)

    def distance_with_heading(
        self, position: np.ndarray, heading: float | None, heading_weight: float = 1.0
    ) -> float:
        """highway-env's weighted distance in position and heading to the lane."""
        if heading is None:
            return self.distance(position)
        s, r = self.local_coordinates(position)
        angle = abs(self.local_angle(heading, s))
        return abs(r) + max(s - self.length, 0) + max(0 - s, 0) + heading_weight * angle

    def on_lane(
        self,
        position: np.ndarray,
        longitudinal: float | None = None,
        lateral: float | None = None,
        margin: float = 0,
    ) -> bool:
        if longitudinal is None or lateral is None:
            longitudinal, lateral = self.local_coordinates(position)
        return bool(
            abs(lateral) <= self.width_at(longitudinal) / 2 + margin
            and -self.VEHICLE_LENGTH <= longitudinal < self.length + self.VEHICLE_LENGTH
        )

    def after_end(
        self, position: np.ndarray, longitudinal: float | None = None, lateral: float | None = None
    ) -> bool:
        if not longitudinal:
            longitudinal, _ = self.local_coordinates(position)
        return longitudinal > self.length - self.VEHICLE_LENGTH / 2

    def __repr__(self) -> str:
        return (
            f"PolylineLane(lanelet {self.lanelet_id}, {len(self.xy)} points, "
            f"length {self.length:.3f} m)"
        )


def _solve(a: np.ndarray, b: np.ndarray, r: np.ndarray) -> tuple[float, float]:
    """``(p, q)`` with ``p a + q b = r`` (2-vectors; ``a``, ``b`` not parallel)."""
    det = a[0] * b[1] - a[1] * b[0]
    if abs(det) < 1e-12:
        return math.inf, math.inf
    return (r[0] * b[1] - r[1] * b[0]) / det, (a[0] * r[1] - a[1] * r[0]) / det


def _rotate(v: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _cross(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]


class MapRoad:
    """A road network of :class:`PolylineLane`, with highway-env's ``RoadNetwork``
    interface as far as the planners use it (``graph``, :meth:`get_lane`,
    :meth:`get_closest_lane_index`, :meth:`shortest_path`, :meth:`all_side_lanes`, ...).

    :param source: where the road comes from (a map file), for messages.
    """

    def __init__(self, source: str | None = None) -> None:
        self.graph: dict[str, dict[str, list[PolylineLane]]] = {}
        self.source = source

    def add_lane(self, _from: str, _to: str, lane: PolylineLane) -> None:
        """Append ``lane`` to the road ``_from`` -> ``_to`` (as highway-env's ``add_lane``)."""
        self.graph.setdefault(_from, {}).setdefault(_to, []).append(lane)

    def get_lane(self, index: Sequence) -> PolylineLane:
        """The lane of index ``(from, to, k)`` (``k`` None: the road's only lane)."""
        _from, _to, _id = index
        if _id is None and len(self.graph[_from][_to]) == 1:
            _id = 0
        return self.graph[_from][_to][_id]

    def lane_indices(self) -> Iterator[LaneIndex]:
        """Every lane index, in the graph's order."""
        for _from, to in self.graph.items():
            for _to, lanes in to.items():
                for k in range(len(lanes)):
                    yield (_from, _to, k)

    def lanes_list(self) -> list[PolylineLane]:
        return [self.get_lane(i) for i in self.lane_indices()]

    def get_closest_lane_index(
        self, position: np.ndarray, heading: float | None = None
    ) -> LaneIndex:
        """The lane nearest ``position`` by highway-env's heading-weighted distance, the
        first in the graph's order on ties."""
        indexes, distances = [], []
        for index in self.lane_indices():
            distances.append(self.get_lane(index).distance_with_heading(position, heading))
            indexes.append(index)
        return indexes[int(np.argmin(distances))]

    def bfs_paths(self, start: str, goal: str) -> Iterator[list[str]]:
        """highway-env's breadth-first search of the node routes ``start`` -> ``goal``."""
        queue = [(start, [start])]
        while queue:
            node, path = queue.pop(0)
            if node not in self.graph:
                yield []
            for _next in sorted(key for key in self.graph[node] if key not in path):
                if _next == goal:
                    yield [*path, _next]
                elif _next in self.graph:
                    queue.append((_next, [*path, _next]))

    def shortest_path(self, start: str, goal: str) -> list[str]:
        """The nodes of the shortest route ``start`` -> ``goal`` ([] where none)."""
        return next(self.bfs_paths(start, goal), [])

    def all_side_lanes(self, lane_index: Sequence) -> list[LaneIndex]:
        """Every lane of ``lane_index``'s road."""
        _from, _to = lane_index[0], lane_index[1]
        return [(_from, _to, i) for i in range(len(self.graph[_from][_to]))]

    def side_lanes(self, lane_index: Sequence) -> list[LaneIndex]:
        """The lanes next to ``lane_index`` on its road."""
        _from, _to, _id = lane_index
        lanes = []
        if _id > 0:
            lanes.append((_from, _to, _id - 1))
        if _id < len(self.graph[_from][_to]) - 1:
            lanes.append((_from, _to, _id + 1))
        return lanes

    def next_lane(
        self,
        current_index: Sequence,
        route: Any = None,
        position: np.ndarray | None = None,
        np_random: Any = None,
    ) -> LaneIndex:
        """highway-env's ``RoadNetwork.next_lane`` without a route or randomness: the lane
        to follow after ``current_index``, on the road whose lane is closest to the
        ``position`` projected on the current lane (the lane's end without a position)."""
        _from, _to, _id = current_index
        lane = self.get_lane(current_index)
        if position is None:
            projected = lane.position(lane.length, 0.0)
        else:
            projected = lane.position(lane.local_coordinates(position)[0], 0.0)
        if not self.graph.get(_to):
            return (_from, _to, _id)
        best = None
        for next_to, lanes in self.graph[_to].items():
            if len(self.graph[_from][_to]) == len(lanes):
                k = _id
            else:
                k = min(range(len(lanes)), key=lambda i: lanes[i].distance(projected))
            d = lanes[k].distance(projected)
            if best is None or d < best[0]:
                best = (d, (_to, next_to, k))
        return best[1]

    def __repr__(self) -> str:
        n = sum(1 for _ in self.lane_indices())
        return f"MapRoad({self.source or 'built in memory'}: {len(self.graph)} nodes, {n} lanes)"
