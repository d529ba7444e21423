"""Lanelet2 maps in and out: :func:`load_road` turns a Lanelet2 ``.osm`` map into a
:class:`~intent_decision.maps.road.MapRoad` (docs/maps.md: the format and the frame).

**Projection.** A map's nodes are WGS84 latitude / longitude; they are projected with
Lanelet2's ``LocalCartesianProjector`` around a fixed origin (:data:`ORIGIN` unless one is
given): x [m] east, y [m] north of the origin, on the plane tangent to the ellipsoid
there (no scale distortion, unlike UTM's 0.9996 and grid convergence). The road's frame
is that plane, unchanged (``mirror=True``: y negated, see :func:`load_road`), and it is
the frame of the vehicle states the planners get: the shipped maps
(:func:`shipped_map`) hold the scenarios' highway-env coordinates as they are.

**What a lanelet gives a lane** (keys of :data:`KEYS`):

* the centre line: the lanelet's custom ``centerline`` where the map has one (where
  every point of it has an ``s`` tag, those are the stations: the shipped maps keep
  highway-env's own parametrisation; else the arc length); else the midpoints of the two
  bounds sampled at the same fractions of their lengths (:func:`_centre_from_bounds`;
  Lanelet2's own computed centre line zigzags between the bounds' points);
* the lateral axis: from the right to the left bound's point of each such pair (with a
  custom centre line: where both bounds have as many points, each pair around its
  centre point), else the centre line's normal;
* the width: the ``width`` tag [m], else the distance between the paired bound points,
  else the distance from each centre point to the two bounds;
* the speed limit: the ``speed_limit`` tag (Lanelet2's unit: km/h, or with a unit:
  ``km/h``, ``mph``, ``m/s``), None without one;
* the right of way: the ``priority`` tag (an integer, higher goes first), else from the
  map's ``right_of_way`` regulatory elements: 0 for a lanelet no other yields to, else one
  more than the highest priority among the lanelets yielding to it;
* the lane index ``(from, to, k)``: the ``from_node``, ``to_node`` and ``lane_index`` tags
  where every road lanelet has them, else made up (:func:`_made_up_ids`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from intent_decision.maps.road import MapRoad, PolylineLane

ORIGIN: tuple[float, float] = (49.0, 8.4)
"""Latitude, longitude [deg] of the local frame's origin for the shipped maps (Lanelet2's
examples' origin; any fixed point would do: the frame is the plane tangent there)."""

FROM, TO, INDEX = "from_node", "to_node", "lane_index"
PRIORITY, WIDTH, SPEED, STATION = "priority", "width", "speed_limit", "s"
KEYS = (FROM, TO, INDEX, PRIORITY, WIDTH, SPEED, STATION)
"""The tags the loader reads (``s`` on centre-line points, the others on lanelets)."""

ROAD_SUBTYPES = ("road", "highway")
"""Lanelet subtypes that are lanes for vehicles."""

JOIN = 1e-3
"""[m] bound ends this close count as shared when their points differ (successors)."""

SCENARIOS = ("straight_road", "intersection_v0", "intersection_v1", "roundabout", "on_ramp")
"""The scenarios with a shipped map: every registered one (``test/test_maps.py`` checks)."""
DATA = Path(__file__).resolve().parent / "data"


def shipped_map(scenario: str) -> Path:
    """The shipped Lanelet2 map of ``scenario``'s road (``intent_decision/maps/data``).

    :raises ValueError: for a scenario without one."""
    if scenario not in SCENARIOS:
        raise ValueError(f"no shipped map for {scenario!r}; scenarios: {', '.join(SCENARIOS)}")
    return DATA / f"{scenario}.osm"


@lru_cache(maxsize=8)
def shipped_road(scenario: str) -> MapRoad:
    """:func:`load_road` of :func:`shipped_map` (static: loaded once per process)."""
    return load_road(shipped_map(scenario))


def projector(origin: tuple[float, ...] = ORIGIN) -> Any:
    """Lanelet2's local Cartesian projector around ``origin`` (lat, lon[, alt])."""
    from lanelet2.io import Origin
    from lanelet2.projection import LocalCartesianProjector

    return LocalCartesianProjector(Origin(*(float(v) for v in origin)))


def read_lanelet_map(path: str | Path, origin: tuple[float, ...] = ORIGIN) -> Any:
    """The ``lanelet2.core.LaneletMap`` of the ``.osm`` file ``path``.

    :raises FileNotFoundError: for a missing file. :raises ValueError: where Lanelet2
        reports parse errors."""
    import lanelet2

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"map not found: {path}")
    lmap, errors = lanelet2.io.loadRobust(str(path), projector(origin))
    if errors:
        shown = "; ".join(errors[:5]) + (f"; ... ({len(errors)} in all)" if len(errors) > 5 else "")
        raise ValueError(f"{path}: Lanelet2 could not read the map: {shown}")
    return lmap


def load_road(
    path: str | Path, origin: tuple[float, ...] = ORIGIN, mirror: bool = False
) -> MapRoad:
    """The road of the Lanelet2 map ``path`` (see the module docstring), a drop-in for
    highway-env's ``RoadNetwork`` in the planners.

    :param origin: latitude, longitude[, altitude] of the local frame's origin.
    :param mirror: negate y (a right-handed map of right-hand traffic into highway-env's
        convention, whose y axis points down on screen: the lanes' positive lateral side,
        the side their index grows towards, is then the driver's right; the vehicle
        states must be mirrored alike).
    :raises ValueError: for a map without road lanelets or with inconsistent tags.
    """
    return road_from_lanelets(read_lanelet_map(path, origin), source=str(path), mirror=mirror)


def road_from_lanelets(lmap: Any, source: str | None = None, mirror: bool = False) -> MapRoad:
    """:func:`load_road` of a ``lanelet2.core.LaneletMap`` already read."""
    lanelets = sorted(
        (ll for ll in lmap.laneletLayer if _tag(ll, "subtype", "road") in ROAD_SUBTYPES),
        key=lambda ll: ll.id,
    )
    if not lanelets:
        raise ValueError(f"{source or 'map'}: no lanelets of subtype {' or '.join(ROAD_SUBTYPES)}")
    sign = -1.0 if mirror else 1.0
    priorities = _priorities(lmap, lanelets)
    lanes = {ll.id: _lane(ll, priorities[ll.id], sign) for ll in lanelets}
    tagged = [all(k in ll.attributes for k in (FROM, TO, INDEX)) for ll in lanelets]
    if all(tagged):
        ids = {
            ll.id: (ll.attributes[FROM], ll.attributes[TO], int(ll.attributes[INDEX]))
            for ll in lanelets
        }
    elif any(tagged):
        missing = [ll.id for ll, t in zip(lanelets, tagged, strict=True) if not t][:5]
        raise ValueError(
            f"{source or 'map'}: some road lanelets have {FROM}/{TO}/{INDEX} and some "
            f"(e.g. {missing}) do not: tag all of them or none"
        )
    else:
        ids = _made_up_ids(lanelets, lanes)
    road = MapRoad(source)
    roads: dict[tuple[str, str], dict[int, PolylineLane]] = {}
    for ll in lanelets:  # graph order: the lanelets' ids
        _from, _to, k = ids[ll.id]
        road_lanes = roads.setdefault((_from, _to), {})
        if k in road_lanes:
            raise ValueError(
                f"{source or 'map'}: lanelets {road_lanes[k].lanelet_id} and {ll.id} are "
                f"both lane {k} of {_from} -> {_to}"
            )
        road_lanes[k] = lanes[ll.id]
    for (_from, _to), road_lanes in roads.items():
        if sorted(road_lanes) != list(range(len(road_lanes))):
            raise ValueError(
                f"{source or 'map'}: the lanes of {_from} -> {_to} are numbered "
                f"{sorted(road_lanes)}, not 0..{len(road_lanes) - 1}"
            )
        for k in range(len(road_lanes)):
            road.add_lane(_from, _to, road_lanes[k])
    return road


# ------------------------------------------------------------------------------ lanes
def _tag(primitive: Any, key: str, default: str | None = None) -> str | None:
    attributes = primitive.attributes  # a Lanelet2 AttributeMap: no .get
    return attributes[key] if key in attributes else default  # noqa: SIM401


def _xy(linestring: Iterable, sign: float) -> np.ndarray:
    return np.array([(p.x, sign * p.y) for p in linestring], dtype=np.float64).reshape(-1, 2)


def _lane(ll: Any, priority: int, sign: float) -> PolylineLane:
    """The :class:`PolylineLane` of lanelet ``ll`` (y times ``sign``)."""
    left, right = _xy(ll.leftBound, sign), _xy(ll.rightBound, sign)
    s = lateral = widths = None
    if ll.centerline.id != 0:  # a custom centre line (Lanelet2 computes one with id 0)
        points = list(ll.centerline)
        xy = _xy(points, sign)
        if points and all(STATION in p.attributes for p in points):
            s = np.array([float(p.attributes[STATION]) for p in points])
        if len(left) == len(right) == len(xy):  # paired bound points around it?
            across = left - right
            span = np.hypot(across[:, 0], across[:, 1])
            middle = (left + right) / 2
            if (span > 0).all() and (np.hypot(*(middle - xy).T) <= 1e-3 + 0.01 * span).all():
                lateral, widths = across, span
        if widths is None:
            widths = _distance_to(xy, left) + _distance_to(xy, right)
    else:
        xy, lateral, widths = _centre_from_bounds(left, right)
    if lateral is not None:
        lateral = lateral * sign  # mirrored: the left bound lies on the negative side
    if WIDTH in ll.attributes:
        widths = float(ll.attributes[WIDTH])
    try:
        speed = _speed(ll.attributes[SPEED]) if SPEED in ll.attributes else None
        return PolylineLane(
            xy,
            s=s,
            lateral=lateral,
            width=widths,
            priority=priority,
            speed_limit=speed,
            lanelet_id=int(ll.id),
        )
    except ValueError as exc:
        raise ValueError(f"lanelet {ll.id}: {exc}") from None


SPACING = 0.5
"""[m] the longest step of a centre line made from the bounds."""


def _centre_from_bounds(
    left: np.ndarray, right: np.ndarray, spacing: float = SPACING
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre line, lateral axis and width of a lanelet without a custom centre line:
    both bounds sampled at the same fractions of their lengths (every bound point, and
    at most ``spacing`` m apart), each pair of samples a cross-section: its midpoint on
    the centre line, its direction the lateral axis, its length the width."""

    def fractions(line: np.ndarray) -> tuple[np.ndarray, float]:
        seg = np.hypot(*np.diff(line, axis=0).T)
        total = float(seg.sum())
        return np.concatenate([[0.0], np.cumsum(seg)]) / max(total, 1e-12), total

    f_left, len_left = fractions(left)
    f_right, len_right = fractions(right)
    n = max(2, math.ceil(max(len_left, len_right) / spacing) + 1)
    candidates = np.unique(np.concatenate([f_left, f_right, np.linspace(0, 1, n)]))
    close = 1e-3 / max(len_left, len_right, 1e-3)  # samples under 1 mm apart: one
    kept = [0.0]
    for value in candidates[1:-1]:
        if value - kept[-1] >= close and 1.0 - value >= close:
            kept.append(float(value))
    f = np.array([*kept, 1.0])

    def at(line: np.ndarray, fl: np.ndarray) -> np.ndarray:
        return np.stack([np.interp(f, fl, line[:, 0]), np.interp(f, fl, line[:, 1])], axis=1)

    a, b = at(left, f_left), at(right, f_right)
    across = a - b
    return (a + b) / 2, across, np.hypot(across[:, 0], across[:, 1])


def _distance_to(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance [m] of each of ``points`` ``(n, 2)`` to ``polyline`` ``(m, 2)``."""
    if len(polyline) == 1:
        return np.hypot(*(points - polyline[0]).T)
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    t = ((points[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12)
    foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return np.hypot(*(points[:, None] - foot).transpose(2, 0, 1)).min(axis=1)


_UNITS = {"": 1 / 3.6, "km/h": 1 / 3.6, "kmh": 1 / 3.6, "kph": 1 / 3.6, "mph": 0.44704,
          "m/s": 1.0, "mps": 1.0}  # fmt: skip


def _speed(value: str) -> float:
    """A Lanelet2 speed [m/s] from ``"50"`` (km/h), ``"50 km/h"``, ``"30 mph"``, ``"10 m/s"``."""
    match = re.fullmatch(r"\s*([0-9.eE+-]+)\s*([a-zA-Z/]*)\s*", str(value))
    if match is None or match.group(2).lower() not in _UNITS:
        raise ValueError(f"speed_limit {value!r}: a number [km/h], or with km/h, mph or m/s")
    number, unit = float(match.group(1)), match.group(2).lower()
    return number * 1000.0 / 3600.0 if _UNITS[unit] == 1 / 3.6 else number * _UNITS[unit]


def _priorities(lmap: Any, lanelets: list) -> dict[int, int]:
    """Each road lanelet's right of way: its ``priority`` tag, else from the right_of_way
    regulatory elements (see the module docstring)."""
    yielders: dict[int, set[int]] = {}
    for element in lmap.regulatoryElementLayer:
        if _tag(element, "subtype") != "right_of_way":
            continue
        lower = {int(ll.id) for ll in element.yieldLanelets()}
        for ll in element.rightOfWayLanelets():
            yielders.setdefault(int(ll.id), set()).update(lower)
    tags = {ll.id: int(ll.attributes[PRIORITY]) for ll in lanelets if PRIORITY in ll.attributes}
    derived: dict[int, int] = {}

    def rank(lid: int, seen: tuple[int, ...] = ()) -> int:
        if lid in tags:
            return tags[lid]
        if lid in seen:
            raise ValueError(f"right_of_way elements contradict each other around lanelet {lid}")
        if lid not in derived:
            below = yielders.get(lid, set())
            derived[lid] = max((1 + rank(y, (*seen, lid)) for y in below), default=0)
        return derived[lid]

    return {ll.id: rank(int(ll.id)) for ll in lanelets}


# ----------------------------------------------------------------- made-up lane ids
def _made_up_ids(lanelets: list, lanes: dict[int, PolylineLane]) -> dict:
    """Lane indices for a map without ``from_node``/``to_node``/``lane_index``: lanelets
    sharing a bound in the same direction are lanes of one road; a lanelet whose two
    bounds start where another's end (the same points, or within :data:`JOIN`) follows
    it, so its road starts at the node the other's ends at; nodes are ``n0``, ``n1``, ...
    in the order of the lanelet ids; the lanes between two nodes are numbered by their
    lateral offset, towards the lanes' positive lateral side."""
    ids = [int(ll.id) for ll in lanelets]
    by_id = {int(ll.id): ll for ll in lanelets}
    parent: dict[Any, Any] = {i: i for i in ids}  # union-find: lanelets into roads
    lefts = {tuple(p.id for p in ll.leftBound): int(ll.id) for ll in lanelets}
    for ll in lanelets:
        other = lefts.get(tuple(p.id for p in ll.rightBound))
        if other is not None and other != ll.id:
            parent[_find(other, parent)] = _find(int(ll.id), parent)
    road_of = {i: _find(i, parent) for i in ids}
    # nodes: each road's start and end, merged where a lanelet follows another
    node: dict[Any, Any] = {}
    for r in set(road_of.values()):
        node[("start", r)] = ("start", r)
        node[("end", r)] = ("end", r)
    cell = 10 * JOIN
    starts: dict[tuple[int, int], list[int]] = {}  # grid cell of a bound's start -> lanelets
    for ll in lanelets:
        p = ll.leftBound[0]
        starts.setdefault((round(p.x / cell), round(p.y / cell)), []).append(int(ll.id))
    for a in lanelets:
        a_left, a_right = a.leftBound[-1], a.rightBound[-1]
        gx, gy = round(a_left.x / cell), round(a_left.y / cell)
        near = {
            b for dx in (-1, 0, 1) for dy in (-1, 0, 1) for b in starts.get((gx + dx, gy + dy), [])
        }
        for b_id in sorted(near - {int(a.id)}):
            b = by_id[b_id]
            if _same(a_left, b.leftBound[0]) and _same(a_right, b.rightBound[0]):
                x = _find(("end", road_of[int(a.id)]), node)
                node[x] = _find(("start", road_of[b_id]), node)
    names: dict[Any, str] = {}
    for i in ids:  # ids ascending: the roads in the order of their first lanelet
        for key in (("start", road_of[i]), ("end", road_of[i])):
            names.setdefault(_find(key, node), f"n{len(names)}")
    between: dict[tuple[str, str], list[int]] = {}
    for i in ids:
        r = road_of[i]
        key = (names[_find(("start", r), node)], names[_find(("end", r), node)])
        between.setdefault(key, []).append(i)
    out = {}
    for (_from, _to), members in between.items():
        reference = lanes[members[0]]
        offsets = {
            i: reference.local_coordinates(lanes[i].position(lanes[i].length / 2, 0.0))[1]
            for i in members
        }
        for k, i in enumerate(sorted(members, key=lambda i: (offsets[i], i))):
            out[i] = (_from, _to, k)
    return out


def _find(i: Any, table: dict) -> Any:
    while table[i] != i:
        table[i] = table[table[i]]
        i = table[i]
    return i


def _same(p: Any, q: Any) -> bool:
    """The same point, or two within :data:`JOIN`."""
    return p.id == q.id or math.hypot(p.x - q.x, p.y - q.y) <= JOIN
