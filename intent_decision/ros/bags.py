"""rosbag2 recording and reading with ``rosbags`` (no rosbag2 C++ needed).

Bags are rosbag2 version 9 (mcap storage by default, sqlite3 on request) with explicit
offered QoS profiles per topic, so ``ros2 bag info/play`` on a real install reads them.
Messages are stored as the CDR bytes received from DDS (rclpy ``raw=True`` subscriptions)
and decoded with ``rclpy.serialization`` + :mod:`intent_decision.ros.contracts`. A
damaged mcap file (cut off, no summary) is read as far as it goes with the ``mcap``
library's stream reader.
"""

from __future__ import annotations

import contextlib
import io
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, InvalidMagic, McapError, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk, read_magic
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

    def __init__(self, path: str | Path, storage: str = "mcap", compression: str = "none") -> None:
        """``compression``: ``none`` or ``zstd`` (mcap: zstd-compressed chunks)."""
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        if compression not in ("none", "zstd"):
            raise ValueError(f"compression must be 'none' or 'zstd', got {compression!r}")
        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"bag {self.path} exists already, not overwriting")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        if compression == "zstd":
            from rosbags.rosbag2 import CompressionFormat, CompressionMode

            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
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


# --------------------------------------------------------------------------- tolerant mcap
def _partial_decompress(data: bytes, compression: str) -> bytes:
    """As much of a (possibly cut) compressed chunk body as can be decoded."""
    if compression == "":
        return bytes(data)
    if compression == "lz4":
        from lz4.frame import LZ4FrameDecompressor

        try:
            return LZ4FrameDecompressor().decompress(bytes(data))
        except RuntimeError:
            return b""
    if compression == "zstd":
        import zstandard

        try:
            return zstandard.ZstdDecompressor().decompressobj().decompress(bytes(data))
        except zstandard.ZstdError:
            return b""
    raise UnsupportedCompressionError(compression)


def _whole_records(data: bytes) -> bytes:
    """The longest prefix of ``data`` made of complete mcap records (opcode, length, body)."""
    end = 0
    while end + 9 <= len(data):
        length = int.from_bytes(data[end + 1 : end + 9], "little")
        if end + 9 + length > len(data):
            break
        end += 9 + length
    return data[:end]


def _cut_chunk_records(data: bytes) -> list:
    """The records of the complete part of a Chunk record that the end of ``data`` cuts
    (``[]`` for a cut record of another kind, or one cut before its chunk body)."""
    stream = ReadDataStream(io.BytesIO(data))
    try:
        if stream.read1() != Opcode.CHUNK:
            return []
        stream.read8()
        chunk = Chunk.read(stream)  # its data: what the file still holds of the body
    except (EndOfFile, struct.error):
        return []
    raw = _partial_decompress(chunk.data, chunk.compression)[: chunk.uncompressed_size]
    whole = _whole_records(raw)
    return breakup_chunk(
        Chunk(
            compression="",
            data=whole,
            message_end_time=chunk.message_end_time,
            message_start_time=chunk.message_start_time,
            uncompressed_crc=0,
            uncompressed_size=len(whole),
        )
    )


def read_mcap_tolerant(path: str | Path, out: BagContents | None = None) -> BagContents:
    """Read the messages of an mcap file up to the first damage (e.g. a cut-off file).

    Needs no summary section, footer or metadata.yaml: the data section is read record by
    record with the ``mcap`` library's :class:`~mcap.stream_reader.StreamReader` (Schema,
    Channel, Message, Chunk with ``''``/``lz4``/``zstd`` compression and its CRC checked;
    rosbags writes uncompressed 1 MiB chunks, or zstd with storage compression). A chunk
    cut by the end of the file is decompressed as far as possible and its complete records
    are used. Reports ``"bag truncated after N messages ..."`` in ``problems``.
    """
    out = out if out is not None else BagContents()
    data = Path(path).read_bytes()
    stream = io.BytesIO(data)
    try:
        read_magic(ReadDataStream(stream))
    except (InvalidMagic, EndOfFile, struct.error):
        out.problems.append(f"{Path(path).name}: not an mcap file (bad magic)")
        return out
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}  # id -> (topic, type)
    n_before = len(out.records)
    problem: str | None = None

    def use(record) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            type_name = schemas.get(record.schema_id, "")
            channels[record.id] = (record.topic, type_name)
            out.types.setdefault(record.topic, type_name)
            profiles: list = []
            if "offered_qos_profiles" in record.metadata:
                with contextlib.suppress(Exception):
                    profiles = _parse_qos_yaml(record.metadata["offered_qos_profiles"])
            out.qos.setdefault(record.topic, from_bag_qos(profiles))
            if record.topic not in CONTRACT_TOPICS and record.topic not in out.unknown_topics:
                out.unknown_topics.append(record.topic)
        elif isinstance(record, Message) and record.channel_id in channels:
            topic, type_name = channels[record.channel_id]
            out.records.append(BagRecord(topic, type_name, int(record.log_time), record.data))

    records = StreamReader(stream, skip_magic=True, emit_chunks=True).records
    start = stream.tell()  # where the next record begins
    try:
        while True:
            try:
                record = next(records)
            except (EndOfFile, struct.error):  # the file ends in the record at ``start``
                if start == len(data):
                    problem = "no data end / footer (file cut at a record boundary)"
                else:
                    for inner in _cut_chunk_records(data[start:]):
                        use(inner)
                    problem = "cut inside a record"
                break
            if isinstance(record, (DataEnd, Footer)):
                break
            for inner in (
                breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
            ):
                use(inner)
            start = stream.tell()
    except CRCValidationError:
        problem = "chunk CRC mismatch"
    except (McapError, ValueError, struct.error) as exc:
        problem = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    if problem is not None:
        out.problems.append(
            f"bag truncated after {len(out.records) - n_before} messages "
            f"({Path(path).name}: {problem}); the readable part is used"
        )
    return out


def _parse_qos_yaml(value: str) -> list:
    """rosbags' offered_qos_profiles parser, fed the mcap channel metadata encoding."""
    import io

    from rosbags.rosbag2.storage_mcap import get_qos

    meta = io.BytesIO()
    for s in ("offered_qos_profiles", value):
        b = s.encode()
        meta.write(len(b).to_bytes(4, "little") + b)
    return list(get_qos(meta.getvalue()))


def read_bag(path: str | Path) -> BagContents:
    """Every readable message of a bag, in time order; never raises for a damaged bag.

    A truncated file, a missing/garbled metadata.yaml or unknown topics are listed in
    ``problems`` / ``unknown_topics`` and the readable part is returned. rosbags needs an
    intact mcap (summary + footer); when it cannot open or read one, the bag's ``.mcap``
    is read again with :func:`read_mcap_tolerant`, the ``mcap`` library's stream reader
    (problem ``bag truncated after N messages``).
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"bag not found: {path}")
    out = _read_bag_rosbags(path)
    mcaps = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    mcaps = [m for m in mcaps if m.suffix == ".mcap"]
    if out.problems and mcaps:
        tolerant = BagContents(unknown_topics=[])
        tolerant.problems = [p for p in out.problems if not p.startswith("bag ")]
        for m in mcaps:
            read_mcap_tolerant(m, tolerant)
        tolerant.records.sort(key=lambda r: r.timestamp_ns)
        if not any(p.startswith("bag truncated") for p in tolerant.problems):
            tolerant.problems.append(
                f"all {len(tolerant.records)} messages recovered by scanning the mcap data "
                "section (no truncation found)"
            )
        if len(tolerant.records) >= len(out.records):
            return tolerant
    return out


def _read_bag_rosbags(path: Path) -> BagContents:
    out = BagContents()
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


def recording_qos(topic: str, stream_qos: str = "reliable") -> QoSProfile:
    """The QoS a recorder subscribes to ``topic`` with: the offered reliability and
    durability (a transient-local reader also gets what was sent before it matched), and
    **keep all** history, so a recorder that falls behind queues messages instead of losing
    the oldest (a keep-last reader of depth 10 keeps only the newest 10 of a burst).
    ``stream_qos`` ``sensor_data``: states and intentions best effort, as offered then."""
    offered = CONTRACT_TOPICS[topic][1]
    best_effort = stream_qos == "sensor_data" and topic in (
        contracts.TOPIC_STATES,
        contracts.TOPIC_INTENTIONS,
    )
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL,
        depth=max(int(offered.depth), 1),
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else offered.reliability,
        durability=offered.durability,
    )


class Recorder:
    """Records every contract topic into a :class:`BagWriter`, counting what it missed.

    Subscriptions take raw CDR with :func:`recording_qos` (keep all) in one callback group
    of their own. Every message taken is written at once (under ``lock`` when given);
    holes in the publishers' sequence numbers are counted per topic
    (:class:`~intent_decision.ros.diagnostics.SequenceGaps`: ``missing`` = lost or overwritten
    before being taken + sent before the recorder matched). The counts go to /diagnostics
    (status ``<node>: recorder``, ``recorded/<topic>`` and ``missing/<topic>`` for every
    contract topic from the first report, at 0; level WARN once anything is missing) once a
    second of wall time and at :meth:`close`.
    """

    def __init__(
        self, node, writer: BagWriter, stream_qos: str = "reliable", on_message=None, lock=None
    ) -> None:
        import threading

        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
        from rclpy.clock import Clock, ClockType

        from intent_decision.ros.diagnostics import SequenceGaps

        self.node, self.writer = node, writer
        self.on_message = on_message
        self.lock = lock if lock is not None else threading.Lock()
        self.recorded: dict[str, int] = {t: 0 for t in CONTRACT_TOPICS}
        self.gaps = {t: SequenceGaps() for t in CONTRACT_TOPICS}
        self.expected: dict[str, int] = {}  # topic -> messages known to have been published
        self.last_message = time.monotonic()
        group = MutuallyExclusiveCallbackGroup()
        for topic, (type_name, qos) in CONTRACT_TOPICS.items():
            writer.add_topic(topic, type_name, qos)
            node.create_subscription(
                msg_class(type_name),
                topic,
                lambda raw, info, t=topic: self._on(t, raw, info),
                recording_qos(topic, stream_qos),
                raw=True,
                callback_group=group,
            )
        self._pub = node.create_publisher(
            contracts.DiagnosticArray, contracts.TOPIC_DIAGNOSTICS, contracts.QOS_DIAGNOSTICS
        )
        self._timer = node.create_timer(
            1.0, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    def _on(self, topic: str, raw: bytes, info: dict) -> None:
        with self.lock:
            self.gaps[topic].see(info)
            if self.writer is None:
                return
            self.writer.write(topic, raw)
            self.recorded[topic] += 1
            self.last_message = time.monotonic()
            if self.on_message is not None:
                self.on_message(topic, raw)

    def missing(self) -> dict[str, int]:
        """Per contract topic: messages published that the recorder did not get (the
        sequence holes, or what :attr:`expected` says was published beyond what was
        recorded, whichever is larger: a loss at the very end leaves no hole)."""
        return {
            t: max(g.missing + g.before_first, self.expected.get(t, 0) - self.recorded[t])
            for t, g in self.gaps.items()
        }

    def wait_idle(self, idle_s: float = 0.3, timeout: float = 10.0) -> bool:
        """Wait until no message arrived for ``idle_s`` (the queues are drained)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if time.monotonic() - self.last_message >= idle_s:
                return True
            time.sleep(0.02)
        return False

    def publish(self) -> None:
        with self.lock:
            recorded, missing = dict(self.recorded), self.missing()
        values = {f"recorded/{t}": n for t, n in recorded.items()}
        values.update({f"missing/{t}": n for t, n in missing.items()})
        total = sum(missing.values())
        msg = contracts.diagnostics_msg(
            self.node.get_name(), self.node.get_clock().now().nanoseconds, {}, values
        )
        status = msg.status[0]
        status.name = f"{self.node.get_name()}: recorder"
        status.level = status.OK if total == 0 else status.WARN
        status.message = "ok" if total == 0 else f"{total} messages missing from the bag"
        status.values = [kv for kv in status.values if kv.key != "dropped_total"]
        self._pub.publish(msg)

    def close(self) -> dict:
        """Stop the periodic /diagnostics report, publish the last counts, close the bag;
        returns :meth:`report`."""
        import contextlib

        with contextlib.suppress(Exception):  # the context may be shut down already
            self._timer.cancel()  # no report races the node's destruction after this
            self.publish()
        with self.lock:
            if self.writer is not None:
                self.writer.close()
                self.writer = None
        return self.report()

    def report(self) -> dict:
        """``{"recorded": {topic: n}, "missing": {topic: n}}``."""
        with self.lock:
            return {"recorded": dict(self.recorded), "missing": self.missing()}
