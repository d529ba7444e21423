"""The road as data: Lanelet2 maps for the planners (docs/maps.md).

* :mod:`~intent_decision.maps.road`: :class:`PolylineLane` and :class:`MapRoad`, lanes as
  sampled centre lines with highway-env's lane and road-network interface (numpy only);
* :mod:`~intent_decision.maps.lanelet_map`: :func:`load_road` (a Lanelet2 ``.osm`` map ->
  :class:`MapRoad`), :func:`shipped_map` / :func:`shipped_road` (the scenarios' roads);
* :mod:`~intent_decision.maps.export`: :func:`export_map` (a scenario's highway-env road ->
  a Lanelet2 map; ``python -m intent_decision.maps.export --help``).
"""

from intent_decision.maps.lanelet_map import (
    ORIGIN,
    SCENARIOS,
    load_road,
    road_from_lanelets,
    shipped_map,
    shipped_road,
)
from intent_decision.maps.road import MapRoad, PolylineLane

__all__ = [
    "ORIGIN",
    "SCENARIOS",
    "MapRoad",
    "PolylineLane",
    "load_road",
    "road_from_lanelets",
    "shipped_map",
    "shipped_road",
]
