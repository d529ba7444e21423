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
MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x03, 0x04, 0x05, 0x06
_OP_FOOTER, _OP_DATA_END = 0x02, 0x0F


class _TruncatedError(Exception):
    pass


class _Buf:
    """Little-endian cursor over bytes; raises :class:`_TruncatedError` past the end."""

    def __init__(self, data: bytes | memoryview, pos: int = 0) -> None:
        self.data, self.pos = memoryview(data), pos

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > len(self.data):
            raise _TruncatedError
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def u64(self) -> int:
        return int.from_bytes(self.take(8), "little")

    def string(self) -> str:
        return bytes(self.take(self.u32())).decode("utf-8", "replace")

    def left(self) -> int:
        return len(self.data) - self.pos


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
        try:
            from compression import zstd  # Python >= 3.14
        except ImportError:
            from backports import zstd
        try:
            return zstd.ZstdDecompressor().decompress(bytes(data))
        except zstd.ZstdError:
            return b""
    raise ValueError(f"unsupported mcap chunk compression {compression!r}")


def read_mcap_tolerant(path: str | Path, out: BagContents | None = None) -> BagContents:
    """Read the messages of an mcap file up to the first damage (e.g. a cut-off file).

    Needs no summary section, footer or metadata.yaml: the data section is scanned record
    by record (magic, Schema, Channel, Message, Chunk with ``''``/``lz4``/``zstd``
    compression; rosbags writes uncompressed 1 MiB chunks, or zstd with storage
    compression). A cut chunk is decompressed as far as possible and its complete
    records are used. Reports ``"bag truncated after N messages ..."`` in ``problems``.
    """
    import zlib

    out = out if out is not None else BagContents()
    data = Path(path).read_bytes()
    if not data.startswith(MCAP_MAGIC):
        out.problems.append(f"{Path(path).name}: not an mcap file (bad magic)")
        return out
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}  # id -> (topic, type)
    n_before = len(out.records)
    problem: str | None = None

    def records(buf: _Buf, top: bool) -> Iterator[tuple[int, _Buf]]:
        while buf.left():
            op = buf.take(1)[0]
            length = buf.u64()
            if length > buf.left():
                # a cut record: a chunk is still partly usable, anything else is lost
                if top and op == _OP_CHUNK:
                    yield op, _Buf(buf.take(buf.left()))
                raise _TruncatedError
            yield op, _Buf(buf.take(length))

    def handle(op: int, rec: _Buf, top: bool) -> bool:
        """Decode one record; False at the end of the data section."""
        nonlocal problem
        if op == _OP_SCHEMA:
            sid = rec.u16()
            schemas[sid] = rec.string()
        elif op == _OP_CHANNEL:
            cid, sid = rec.u16(), rec.u16()
            topic, _encoding = rec.string(), rec.string()
            meta = _Buf(rec.take(rec.u32()))
            type_name = schemas.get(sid, "")
            channels[cid] = (topic, type_name)
            out.types.setdefault(topic, type_name)
            profiles: list = []
            while meta.left():
                key, value = meta.string(), meta.string()
                if key == "offered_qos_profiles":
                    with contextlib.suppress(Exception):
                        profiles = _parse_qos_yaml(value)
            out.qos.setdefault(topic, from_bag_qos(profiles))
            if topic not in CONTRACT_TOPICS and topic not in out.unknown_topics:
                out.unknown_topics.append(topic)
        elif op == _OP_MESSAGE:
            cid, _seq, log_time, _pub = rec.u16(), rec.u32(), rec.u64(), rec.u64()
            payload = bytes(rec.take(rec.left()))
            if cid in channels:
                topic, type_name = channels[cid]
                out.records.append(BagRecord(topic, type_name, int(log_time), payload))
        elif op == _OP_CHUNK and top:
            rec.u64(), rec.u64()  # message start/end time
            size, crc = rec.u64(), rec.u32()
            compression = rec.string()
            clen = rec.u64()
            body = rec.take(min(clen, rec.left()))
            cut = len(body) < clen
            raw = _partial_decompress(body, compression)
            if not cut and crc and len(raw) == size and zlib.crc32(raw) != crc:
                problem = "chunk CRC mismatch"
                return False
            inner = _Buf(raw[:size])
            try:
                for iop, irec in records(inner, False):
                    handle(iop, irec, False)
            except _TruncatedError:
                if not cut:
                    raise
            if cut:
                raise _TruncatedError
        elif op in (_OP_DATA_END, _OP_FOOTER) and top:
            return False
        return True

    buf = _Buf(data, len(MCAP_MAGIC))
    try:
        for op, rec in records(buf, True):
            if not handle(op, rec, True):
                break
        else:
            problem = "no data end / footer (file cut at a record boundary)"
    except _TruncatedError:
        problem = "cut inside a record"
    except (ValueError, UnicodeDecodeError) as exc:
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
    is read again with :func:`read_mcap_tolerant` (problem ``bag truncated after N
    messages``).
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
    (:class:`~intent_decision.ros.common.SequenceGaps`: ``missing`` = lost or overwritten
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

        from intent_decision.ros.common import SequenceGaps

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
        """Publish the last counts, close the bag; returns :meth:`report`."""
        import contextlib

        with contextlib.suppress(Exception):  # the context may be shut down already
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


def record_contract_topics(node, writer, on_message=None, stream_qos: str = "reliable"):
    """A :class:`Recorder` of every contract topic on ``node`` into ``writer``."""
    return Recorder(node, writer, stream_qos, on_message)
