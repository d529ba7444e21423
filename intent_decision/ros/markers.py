"""RViz displays of the contracts: the simulator's frame as an image and the
``visualization_msgs`` markers of the vehicles, their decoded futures and the chosen
maneuver (``msg_docs/predicted_trajectories.md``, ``msg_docs/maneuver_marker.md``)."""

from __future__ import annotations

import numpy as np
from std_msgs.msg import Header

from intent_decision.features.vehicle_table import COS, ID, PRESENCE, SIN, X, Y
from intent_decision.maneuvers import MANEUVERS
from intent_decision.ros.contracts import FRAME_ID, ContractError, ns_to_stamp


def frame_to_image(frame: np.ndarray, stamp_ns: int):
    """An RGB frame ``(H, W, 3)`` uint8 as ``sensor_msgs/Image`` (``rgb8``)."""
    from sensor_msgs.msg import Image

    frame = np.ascontiguousarray(frame, dtype=np.uint8)
    msg = Image()
    msg.header = Header(stamp=ns_to_stamp(stamp_ns), frame_id="camera")
    msg.height, msg.width = int(frame.shape[0]), int(frame.shape[1])
    msg.encoding = "rgb8"
    msg.is_bigendian = 0
    msg.step = msg.width * 3
    msg.data = frame.tobytes()
    return msg


#: Size [m] of a vehicle's CUBE marker: length along its heading, width, height.
VEHICLE_MARKER_SIZE: tuple[float, float, float] = (5.0, 2.0, 1.5)
#: Colours (r, g, b, a) of the vehicle cubes: ego, SVs.
EGO_COLOR: tuple[float, float, float, float] = (0.1, 0.8, 0.2, 0.9)
SV_COLOR: tuple[float, float, float, float] = (0.3, 0.5, 1.0, 0.8)
#: Height [m] above the ground of the maneuver text, and the text's height.
MANEUVER_TEXT_Z, MANEUVER_TEXT_SIZE = 4.0, 2.5


def _marker(ns: str, mid: int, kind: int, stamp_ns: int, rgba, frame_id: str):
    from visualization_msgs.msg import Marker

    m = Marker()
    m.header = Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)
    m.ns, m.id, m.type, m.action = ns, int(mid), kind, Marker.ADD
    m.pose.orientation.w = 1.0
    m.color.r, m.color.g, m.color.b, m.color.a = (float(v) for v in rgba)
    return m


def vehicle_markers(table: np.ndarray, stamp_ns: int, frame_id: str = FRAME_ID) -> list:
    """One CUBE marker per present vehicle of a table ``(K, 8)`` in frame ``frame_id`` (ego
    first, padding rows skipped): ``ns`` "vehicles", ``id`` the vehicle id, centred on its
    x, y, turned by its heading ``atan2(sin ψ, cos ψ)`` about z, :data:`VEHICLE_MARKER_SIZE`,
    ego in :data:`EGO_COLOR`, SVs in :data:`SV_COLOR`."""
    from visualization_msgs.msg import Marker

    table = np.asarray(table, dtype=np.float64)
    half = 0.5 * np.arctan2(table[:, SIN], table[:, COS])
    length, width, height = VEHICLE_MARKER_SIZE
    out = []
    for row, (vehicle, h) in enumerate(zip(table, half, strict=True)):
        if vehicle[PRESENCE] <= 0.5:
            continue
        rgba = EGO_COLOR if row == 0 else SV_COLOR
        m = _marker("vehicles", vehicle[ID], Marker.CUBE, stamp_ns, rgba, frame_id)
        m.pose.position.x, m.pose.position.y = float(vehicle[X]), float(vehicle[Y])
        m.pose.position.z = 0.5 * height
        m.pose.orientation.z, m.pose.orientation.w = float(np.sin(h)), float(np.cos(h))
        m.scale.x, m.scale.y, m.scale.z = length, width, height
        out.append(m)
    return out


def trajectories_to_markers(
    ids: np.ndarray,
    trajectories: np.ndarray,
    stamp_ns: int,
    vehicles: np.ndarray | None = None,
    frame_id: str = FRAME_ID,
):
    """Decoded futures ``(K, H, 2)`` x, y [m] in frame ``frame_id`` (the states') as one
    LINE_STRIP marker per vehicle, after a DELETEALL, and with ``vehicles`` (the state's
    table) a CUBE per vehicle (:func:`vehicle_markers`)."""
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker, MarkerArray

    arr = MarkerArray()
    clear = Marker(action=Marker.DELETEALL)
    clear.header = Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)
    arr.markers.append(clear)
    for vid, traj in zip(np.asarray(ids).reshape(-1), trajectories, strict=False):
        m = _marker("predicted", vid, Marker.LINE_STRIP, stamp_ns, (1.0, 0.5, 0.0, 0.9), frame_id)
        m.scale.x = 0.3
        m.points = [Point(x=float(p[0]), y=float(p[1]), z=0.0) for p in traj]
        arr.markers.append(m)
    if vehicles is not None:
        arr.markers.extend(vehicle_markers(vehicles, stamp_ns, frame_id))
    return arr


def maneuver_marker(action: int, table: np.ndarray, stamp_ns: int, frame_id: str = FRAME_ID):
    """The maneuver answering a state as a ``visualization_msgs/Marker`` in frame
    ``frame_id``: TEXT_VIEW_FACING,
    ``ns`` "maneuver", ``id`` 0, ``text`` its name (:data:`MANEUVERS`), placed
    :data:`MANEUVER_TEXT_Z` m above the ego (row 0 of the state's ``table``)."""
    from visualization_msgs.msg import Marker

    action = int(action)
    if not 0 <= action < len(MANEUVERS):
        raise ContractError("bad_maneuver", f"maneuver {action} not in 0..{len(MANEUVERS) - 1}")
    ego = np.asarray(table)[0]
    white = (1.0, 1.0, 1.0, 1.0)
    m = _marker("maneuver", 0, Marker.TEXT_VIEW_FACING, stamp_ns, white, frame_id)
    m.pose.position.x, m.pose.position.y = float(ego[X]), float(ego[Y])
    m.pose.position.z = MANEUVER_TEXT_Z
    m.scale.z = MANEUVER_TEXT_SIZE
    m.text = MANEUVERS[action]
    return m
