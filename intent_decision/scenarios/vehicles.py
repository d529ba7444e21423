"""One IDM surrounding-vehicle class per scenario.

highway-env's ``IntersectionEnv._make_vehicles`` writes ``DISTANCE_WANTED`` and
``COMFORT_ACC_*`` onto the ``other_vehicles_type`` *class*, i.e. process-wide. To keep the
scenarios from leaking into each other (and into plain ``IDMVehicle``), every scenario
points ``other_vehicles_type`` at its own subclass below and the intersection parameters
are fixed here as class attributes of the intersection subclasses only.
"""

from __future__ import annotations

from highway_env.vehicle.behavior import IDMVehicle


class StraightRoadIDM(IDMVehicle):
    """IDM + MOBIL surrounding vehicle of ``straight_road`` (highway-env defaults)."""


class IntersectionV0IDM(IDMVehicle):
    """Surrounding vehicle of ``intersection_v0`` (highway-env's intersection parameters)."""

    DISTANCE_WANTED = 7.0  # low jam distance [m]
    COMFORT_ACC_MAX = 6.0  # [m/s2]
    COMFORT_ACC_MIN = -3.0  # [m/s2]


class IntersectionV1IDM(IDMVehicle):
    """Surrounding vehicle of ``intersection_v1`` (same parameters as v0, own class)."""

    DISTANCE_WANTED = 7.0
    COMFORT_ACC_MAX = 6.0
    COMFORT_ACC_MIN = -3.0


class RoundaboutIDM(IDMVehicle):
    """Surrounding vehicle of ``roundabout`` (highway-env defaults)."""


def dotted_path(cls: type) -> str:
    """``module.Class`` path of ``cls``, as highway-env's ``other_vehicles_type`` wants."""
    return f"{cls.__module__}.{cls.__qualname__}"
