"""Write a scenario's highway-env road as a Lanelet2 map (the shipped maps' source).

    python -m intent_decision.maps.export --scenario roundabout --out roundabout.osm
    python -m intent_decision.maps.export --all --out-dir intent_decision/maps/data

Each highway-env lane becomes a lanelet (subtype ``road``) tagged with its lane index
(``from_node``, ``to_node``, ``lane_index``), ``priority``, ``speed_limit`` [km/h] and
``width`` [m]; its centre line is written as the lanelet's custom centre line, sampled at
highway-env's own stations (an ``s`` tag per point: a sine lane's stations run along its
base line, not its arc): a straight lane by its two ends, an arc or a sine every
``spacing`` m at most and finer where the chords would leave the curve (or its bounds)
by more than ``sagitta``. The bounds are the lane's lateral offsets ``+-width/2`` at the
same stations (left: the positive lateral side), shared between neighbouring lanes and
with the lanes that follow where they coincide, so Lanelet2 sees the neighbours and the
continuous successions; their line types are highway-env's (none: ``virtual``, striped:
``line_thin dashed``, continuous: ``line_thin solid``). The priorities also become
``right_of_way`` regulatory elements, one per pair of consecutive priority levels (the
lanelets of the higher level have the right of way over those of the lower). Points are
projected with :func:`~intent_decision.maps.lanelet_map.projector` around ``origin``: the
map's local x / y are highway-env's x / y.
"""

from __future__ import annotations

import argparse
import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

from intent_decision.maps.lanelet_map import (
    DATA,
    FROM,
    INDEX,
    ORIGIN,
    PRIORITY,
    SCENARIOS,
    SPEED,
    STATION,
    TO,
    WIDTH,
    projector,
)

SPACING = 0.5
"""[m] the longest chord of a curved centre line or bound."""
SAGITTA = 1e-3
"""[m] the most a chord may leave the curve it samples."""
SAME_POINT = 1e-6
"""[m] bound points this close are one point of the map."""

LANELET_IDS, REGULATORY_IDS, PRIMITIVE_IDS = 1001, 9001, 100001
"""First id of the lanelets (graph order), the regulatory elements, the points and line
strings."""

_LINE = {0: ("virtual", None), 1: ("line_thin", "dashed"), 2: ("line_thin", "solid"),
         3: ("line_thin", "solid")}  # fmt: skip
"""highway-env's LineType -> Lanelet2 line string type, subtype."""


def _fmt(value: float) -> str:
    return repr(float(value))


def samples(lane: Any, spacing: float = SPACING, sagitta: float = SAGITTA) -> int:
    """How many centre-line samples ``lane`` (a highway-env lane) needs."""
    from highway_env.road.lane import CircularLane, SineLane, StraightLane

    if type(lane) is StraightLane:
        return 2
    half = float(lane.width_at(0.0)) / 2
    if isinstance(lane, CircularLane):
        radius = float(lane.radius) - half  # the inner bound bends the most
    elif isinstance(lane, SineLane):  # bounds: the same sine, shifted along its base
        curvature = abs(float(lane.amplitude)) * float(lane.pulsation) ** 2
        radius = 1.0 / curvature if curvature > 0 else math.inf
    else:
        radius = 0.0
    chord = min(spacing, math.sqrt(8 * radius * sagitta)) if radius > 0 else spacing / 2
    return max(2, math.ceil(float(lane.length) / chord) + 1)


class _Builder:
    """Points and line strings with shared ones reused, ids counted from ``first``."""

    def __init__(self, first: int) -> None:
        self.next_id = first
        self.grid: dict[tuple[int, int], list] = {}
        self.lines: dict[tuple[int, ...], Any] = {}

    def id(self) -> int:
        self.next_id += 1
        return self.next_id - 1

    def point(self, xy: np.ndarray, shared: bool = True, **tags: str) -> Any:
        from lanelet2.core import AttributeMap, Point3d

        x, y = float(xy[0]), float(xy[1])
        if shared:
            gx, gy = round(x / (10 * SAME_POINT)), round(y / (10 * SAME_POINT))
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for p in self.grid.get((gx + dx, gy + dy), []):
                        if math.hypot(p.x - x, p.y - y) <= SAME_POINT:
                            return p
        p = Point3d(self.id(), x, y, 0.0, AttributeMap(tags))
        if shared:
            self.grid.setdefault((gx, gy), []).append(p)
        return p

    def bound(self, points: list, line_type: int) -> Any:
        """The line string through ``points`` (an existing one, inverted where it runs the
        other way), typed by the stronger of its lanes' line types."""
        from lanelet2.core import AttributeMap, LineString3d

        key = tuple(p.id for p in points)
        if key in self.lines:
            line = self.lines[key]
        elif key[::-1] in self.lines:
            line = self.lines[key[::-1]].invert()
        else:
            line = LineString3d(self.id(), points, AttributeMap({}))
            self.lines[key] = line
            line.attributes["strength"] = "-1"
        if int(line.attributes["strength"]) < _strength(line_type):
            kind, subtype = _LINE.get(int(line_type), _LINE[1])
            line.attributes["strength"] = str(_strength(line_type))
            line.attributes["type"] = kind
            if subtype is not None:
                line.attributes["subtype"] = subtype
        return line


def _strength(line_type: int) -> int:
    return min(int(line_type), 2)


def lanelet_map(network: Any, spacing: float = SPACING, sagitta: float = SAGITTA) -> Any:
    """The ``lanelet2.core.LaneletMap`` of highway-env road network ``network`` (see the
    module docstring)."""
    from lanelet2.core import AttributeMap, Lanelet, LaneletMap, LineString3d, RightOfWay

    build = _Builder(PRIMITIVE_IDS)
    lmap = LaneletMap()
    by_priority: dict[int, list] = {}
    lanelet_id = LANELET_IDS
    for _from, to in network.graph.items():
        for _to, lanes in to.items():
            n = max(samples(lane, spacing, sagitta) for lane in lanes)
            for k, lane in enumerate(lanes):
                s = np.linspace(0.0, float(lane.length), n)
                w = float(lane.width_at(0.0))
                types = list(getattr(lane, "line_types", None) or [1, 1])
                left = [build.point(lane.position(v, w / 2)) for v in s]
                right = [build.point(lane.position(v, -w / 2)) for v in s]
                centre = [
                    build.point(lane.position(v, 0.0), shared=False, **{STATION: _fmt(v)})
                    for v in s
                ]
                tags = {
                    "subtype": "road",
                    "location": "urban",
                    "one_way": "yes",
                    FROM: str(_from),
                    TO: str(_to),
                    INDEX: str(k),
                    PRIORITY: str(int(getattr(lane, "priority", 0))),
                    WIDTH: _fmt(w),
                }
                if getattr(lane, "speed_limit", None) is not None:
                    tags[SPEED] = f"{float(lane.speed_limit) * 3.6:.10g}"
                ll = Lanelet(
                    lanelet_id,
                    build.bound(left, types[1]),
                    build.bound(right, types[0]),
                    AttributeMap(tags),
                )
                ll.centerline = LineString3d(build.id(), centre, AttributeMap({}))
                lanelet_id += 1
                by_priority.setdefault(int(getattr(lane, "priority", 0)), []).append(ll)
    for line in build.lines.values():
        del line.attributes["strength"]
    levels = sorted(by_priority)
    for r, (low, high) in enumerate(itertools.pairwise(levels)):
        element = RightOfWay(
            REGULATORY_IDS + r,
            AttributeMap({"subtype": "right_of_way"}),
            by_priority[high],
            by_priority[low],
        )
        for ll in by_priority[high] + by_priority[low]:
            ll.addRegulatoryElement(element)
    for level in levels:
        for ll in by_priority[level]:
            lmap.add(ll)
    return lmap


def export_map(
    out: str | Path,
    scenario: str | None = None,
    network: Any = None,
    origin: tuple[float, ...] = ORIGIN,
    spacing: float = SPACING,
    sagitta: float = SAGITTA,
) -> Path:
    """Write the road of ``scenario`` (highway-env's, as the planners build it:
    :func:`intent_decision.planning.route.road_network`) or ``network`` to the Lanelet2
    map ``out``; returns its path.

    :raises ValueError: for neither or both of ``scenario`` and ``network``, or where
        Lanelet2 reports write errors."""
    import lanelet2

    if (scenario is None) == (network is None):
        raise ValueError("give a scenario or a network")
    if network is None:
        from intent_decision.planning.route import road_network

        network = road_network(scenario)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    errors = lanelet2.io.writeRobust(
        str(out), lanelet_map(network, spacing, sagitta), projector(origin)
    )
    if errors:
        raise ValueError(f"{out}: Lanelet2 could not write the map: {'; '.join(errors[:5])}")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m intent_decision.maps.export",
        description="Write a scenario's highway-env road as a Lanelet2 .osm map (docs/maps.md).",
    )
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--scenario", choices=SCENARIOS, help="the scenario whose road to write")
    which.add_argument("--all", action="store_true", help="every scenario, to --out-dir")
    parser.add_argument("--out", type=Path, help="the .osm file to write (with --scenario)")
    parser.add_argument(
        "--out-dir", type=Path, default=DATA,
        help=f"folder of <scenario>.osm (with --all; default {DATA})",
    )  # fmt: skip
    parser.add_argument(
        "--origin", type=float, nargs=2, default=ORIGIN, metavar=("LAT", "LON"),
        help=f"origin of the local frame [deg] (default {ORIGIN[0]} {ORIGIN[1]})",
    )  # fmt: skip
    parser.add_argument(
        "--spacing", type=float, default=SPACING,
        help=f"longest chord of a curved lane [m] (default {SPACING})",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.scenario is not None and args.out is None:
        parser.error("--scenario needs --out")
    jobs = (
        [(args.scenario, args.out)]
        if args.scenario is not None
        else [(s, args.out_dir / f"{s}.osm") for s in SCENARIOS]
    )
    for scenario, out in jobs:
        path = export_map(out, scenario=scenario, origin=tuple(args.origin), spacing=args.spacing)
        print(f"{scenario}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
