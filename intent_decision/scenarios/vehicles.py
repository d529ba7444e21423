"""One IDM surrounding-vehicle class per scenario.

highway-env's ``IntersectionEnv._make_vehicles`` writes ``DISTANCE_WANTED`` and
``COMFORT_ACC_*`` onto the ``other_vehicles_type`` *class*, i.e. process-wide. To keep the
scenarios from leaking into each other (and into plain ``IDMVehicle``), every scenario
points ``other_vehicles_type`` at its own subclass below and the intersection parameters
are fixed here as class attributes of the intersection subclasses only.
"""

from __future__ import annotations

from highway_env.vehicle.behavior import IDMVehicle

#: The IDM parameters :func:`scaled` multiplies.
IDM_PARAMETERS: tuple[str, ...] = (
    "ACC_MAX",  # [m/s2]
    "COMFORT_ACC_MAX",  # [m/s2]
    "COMFORT_ACC_MIN",  # [m/s2]
    "DISTANCE_WANTED",  # [m]
    "TIME_WANTED",  # [s]
)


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


class OnRampIDM(IDMVehicle):
    """Surrounding vehicle of ``on_ramp`` (highway-env defaults; MOBIL merges the ramp's
    vehicles from the acceleration lane)."""


def dotted_path(cls: type) -> str:
    """``module.Class`` path of ``cls``, as highway-env's ``other_vehicles_type`` wants."""
    return f"{cls.__module__}.{cls.__qualname__}"


def scaled(cls: type, scale: float) -> type:
    """``cls`` itself for ``scale`` 1, else a subclass of it whose IDM parameters
    (:data:`IDM_PARAMETERS`) are ``scale`` times ``cls``'s (made once per scale and kept
    in this module, so highway-env finds it by its dotted path; ``cls`` is untouched).

    :raises ValueError: a scale that is not positive.
    """
    scale = float(scale)
    if not scale > 0:
        raise ValueError(f"idm_scale must be > 0, got {scale}")
    if scale == 1.0:
        return cls
    name = f"{cls.__name__}_x{round(scale * 1000)}"
    made = globals().get(name)
    if made is None:
        params = {p: getattr(cls, p) * scale for p in IDM_PARAMETERS}
        made = type(name, (cls,), {**params, "__module__": __name__, "__qualname__": name})
        globals()[name] = made
    return made
