"""rosbag2 recording and reading with ``rosbags`` (no rosbag2 C++ needed).

Bags are rosbag2 version 9 (mcap storage by default, sqlite3 on request) with explicit
offered QoS profiles per topic, so ``ros2 bag info/play`` on a real install reads them.
Messages are stored as the CDR bytes received from DDS (rclpy ``raw=True`` subscriptions)
and decoded with ``rclpy.serialization`` + :mod:`intent_decision.ros.contracts`.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from intent_decision.ros import contracts

#: Contract topics -> (ROS type name, QoS the bridge/nodes offer in lockstep).
CONTRACT_TOPICS: dict[str, tuple[str, QoSProfile]] = {
    contracts.TOPIC_STATES: ("sensor_msgs/msg/PointCloud2", contracts.QOS_RELIABLE),
    contracts.TOPIC_INTENTIONS: ("sensor_msgs/msg/PointCloud2", contracts.QOS_RELIABLE),
    contracts.TOPIC_MANEUVER: ("sensor_msgs/msg/Joy", contracts.QOS_COMMAND),
    contracts.TOPIC_EPISODE_EVENTS: ("std_msgs/msg/String", contracts.QOS_EVENTS),
    contracts.TOPIC_CLOCK: ("rosgraph_msgs/msg/Clock", contracts.QOS_CLOCK),
    contracts.TOPIC_DIAGNOSTICS: ("diagnostic_msgs/msg/DiagnosticArray", contracts.QOS_DIAGNOSTICS),
}

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}

_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def msg_class(type_name: str):
    """The rclpy message class of ``pkg/msg/Name``."""
    import importlib

    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def to_bag_qos(profile: QoSProfile) -> Qos:
    """rclpy QoS -> rosbags Qos (what metadata.yaml v9 lists as offered_qos_profiles)."""
    hist = {
        HistoryPolicy.KEEP_LAST: QosHistory.KEEP_LAST,
        HistoryPolicy.KEEP_ALL: QosHistory.KEEP_ALL,
    }.get(profile.history, QosHistory.SYSTEM_DEFAULT)
    rel = {
        ReliabilityPolicy.RELIABLE: QosReliability.RELIABLE,
        ReliabilityPolicy.BEST_EFFORT: QosReliability.BEST_EFFORT,
    }.get(profile.reliability, QosReliability.SYSTEM_DEFAULT)
    dur = {
        DurabilityPolicy.VOLATILE: QosDurability.VOLATILE,
        DurabilityPolicy.TRANSIENT_LOCAL: QosDurability.TRANSIENT_LOCAL,
    }.get(profile.durability, QosDurability.SYSTEM_DEFAULT)
    inf = QosTime(sec=0, nsec=0)
    return Qos(
        history=hist,
        depth=int(profile.depth),
        reliability=rel,
        durability=dur,
        deadline=inf,
        lifespan=inf,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=inf,
        avoid_ros_namespace_conventions=False,
    )


def from_bag_qos(profiles: list) -> QoSProfile:
    """The first offered profile of a bag connection as rclpy QoS (reliable by default)."""
    if not profiles:
        return contracts.QOS_RELIABLE
    p = profiles[0]
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(1, int(getattr(p, "depth", 10) or 10)),
        reliability=ReliabilityPolicy.BEST_EFFORT
        if getattr(p, "reliability", None) == QosReliability.BEST_EFFORT
        else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL
        if getattr(p, "durability", None) == QosDurability.TRANSIENT_LOCAL
        else DurabilityPolicy.VOLATILE,
    )


class BagWriter:
    """Writes CDR messages to a new rosbag2 directory; topics are added on first use."""

    def __init__(self, path: str | Path, storage: str = "mcap") -> None:
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"bag {self.path} exists already, not overwriting")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._conns: dict[str, object] = {}
        self.counts: dict[str, int] = {}

    def add_topic(self, topic: str, type_name: str, qos: QoSProfile) -> None:
        if topic not in self._conns:
            self._conns[topic] = self._writer.add_connection(
                topic, type_name, typestore=_TYPESTORE, offered_qos_profiles=[to_bag_qos(qos)]
            )
            self.counts[topic] = 0

    def write(self, topic: str, raw: bytes, timestamp_ns: int | None = None) -> None:
        if topic not in self._conns:
            type_name, qos = CONTRACT_TOPICS[topic]
            self.add_topic(topic, type_name, qos)
        t = time.time_ns() if timestamp_ns is None else int(timestamp_ns)
        self._writer.write(self._conns[topic], t, bytes(raw))
        self.counts[topic] += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


@dataclass
class BagRecord:
    topic: str
    type_name: str
    timestamp_ns: int
    raw: bytes


@dataclass
class BagContents:
    """What could be read from a bag, with the problems met on the way."""

    records: list[BagRecord] = field(default_factory=list)
    qos: dict[str, QoSProfile] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    unknown_topics: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def read_bag(path: str | Path) -> BagContents:
    """Every readable message of a bag, in time order; never raises for a damaged bag.

    A truncated file, a missing/garbled metadata.yaml or unknown topics are listed in
    ``problems`` / ``unknown_topics`` and the readable part is returned.
    """
    out = BagContents()
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"bag not found: {path}")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:
        out.problems.append(f"cannot open bag: {type(exc).__name__}: {str(exc).splitlines()[0]}")
        return out
    expected = 0
    try:
        expected = sum(c.msgcount for c in reader.connections)
        for conn in reader.connections:
            out.types[conn.topic] = conn.msgtype
            out.qos[conn.topic] = from_bag_qos(list(conn.ext.offered_qos_profiles))
            if conn.topic not in CONTRACT_TOPICS and conn.topic not in out.unknown_topics:
                out.unknown_topics.append(conn.topic)
        it: Iterator = reader.messages()
        while True:
            try:
                conn, t, raw = next(it)
            except StopIteration:
                break
            except Exception as exc:
                out.problems.append(
                    f"bag truncated or damaged after {len(out.records)} messages: "
                    f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                )
                break
            out.records.append(BagRecord(conn.topic, conn.msgtype, int(t), bytes(raw)))
    finally:
        with contextlib.suppress(Exception):
            reader.close()
    if expected and len(out.records) < expected and not out.problems:
        out.problems.append(f"bag lists {expected} messages but only {len(out.records)} read")
    out.records.sort(key=lambda r: r.timestamp_ns)
    return out


def deserialize(record: BagRecord):
    """The rclpy message of a bag record."""
    from rclpy.serialization import deserialize_message

    return deserialize_message(record.raw, msg_class(record.type_name))
