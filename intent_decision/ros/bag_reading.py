"""Reading rosbag2 bags with ``rosbags`` and the ``mcap`` library: whole bags, bags cut
short or never closed (a recorder killed: read as far as they go with the ``mcap`` stream
reader, sqlite3 bags without ``metadata.yaml``), the recorder's own reports inside them,
and the QoS and type helpers the writer shares (:mod:`intent_decision.ros.bags` writes and
records, and re-exports these names).
"""

from __future__ import annotations

import contextlib
import io
import struct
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
from rosbags.rosbag2 import Reader, StoragePlugin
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
    #: the last report of the bag's recorder (:func:`recorder_reports`), ``{}`` if none
    recorder: dict = field(default_factory=dict)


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
    intact mcap (summary + footer) and a ``metadata.yaml``; when it cannot open or read
    the bag, its ``.mcap`` files are read again with :func:`read_mcap_tolerant`, the
    ``mcap`` library's stream reader (problem ``bag truncated after N messages``), and
    its ``.db3`` files with rosbags' sqlite3 storage reader alone (what was committed).
    The last report of the recorder that wrote the bag (its ``<node>: recorder`` status
    on /diagnostics, which :class:`Recorder` writes into the bag at every flush and at
    close) is kept in :attr:`BagContents.recorder`; what it counted missing, and for a
    bag its recorder never closed how much it had recorded by then, are added to
    ``problems``.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"bag not found: {path}")
    out = _read_bag_rosbags(path)
    files = sorted(path.iterdir()) if path.is_dir() else [path]
    mcaps = [m for m in files if m.suffix == ".mcap"]
    db3s = [m for m in files if m.suffix == ".db3"]
    if out.problems and (mcaps or db3s):
        tolerant = BagContents(unknown_topics=[])
        tolerant.problems = [p for p in out.problems if not p.startswith("bag ")]
        for m in mcaps:
            read_mcap_tolerant(m, tolerant)
        for d in db3s:
            _read_db3(d, tolerant)
        tolerant.records.sort(key=lambda r: r.timestamp_ns)
        if not any(p.startswith("bag truncated") for p in tolerant.problems):
            what = "mcap data section" if mcaps else "sqlite3 database"
            tolerant.problems.append(
                f"all {len(tolerant.records)} messages recovered by scanning the {what} "
                "(no truncation found)"
            )
        if len(tolerant.records) >= len(out.records):
            out = tolerant
    unclosed = any(p.startswith("bag truncated") for p in out.problems) or (
        path.is_dir() and not (path / "metadata.yaml").exists()
    )
    _add_recorder_report(out, unclosed)
    return out


def _read_db3(path: Path, out: BagContents) -> None:
    """The committed messages of a rosbag2 sqlite3 file, without its ``metadata.yaml``."""
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    reader = Sqlite3Reader(path)
    try:
        reader.open()
        for conn in reader.connections:
            out.types.setdefault(conn.topic, conn.msgtype)
            out.qos.setdefault(conn.topic, from_bag_qos(list(conn.ext.offered_qos_profiles)))
            if conn.topic not in CONTRACT_TOPICS and conn.topic not in out.unknown_topics:
                out.unknown_topics.append(conn.topic)
        for conn, t, raw in reader.messages(reader.connections):
            out.records.append(BagRecord(conn.topic, conn.msgtype, int(t), bytes(raw)))
    except Exception as exc:
        out.problems.append(
            f"bag truncated after {len(out.records)} messages ({path.name}: "
            f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        )
    finally:
        with contextlib.suppress(Exception):
            reader.close()


def recorder_reports(contents: BagContents) -> list[dict]:
    """The ``<node>: recorder`` statuses on /diagnostics in a bag, in time order: each
    ``{"name", "timestamp_ns", "recorded": {topic: n}, "missing": {topic: n}}``."""
    reports = []
    for rec in contents.records:
        if rec.topic != contracts.TOPIC_DIAGNOSTICS or b": recorder" not in rec.raw:
            continue
        try:
            msg = deserialize(rec)
        except Exception:
            continue
        for status in msg.status:
            if not status.name.endswith(": recorder"):
                continue
            counts: dict[str, dict[str, int]] = {"recorded": {}, "missing": {}}
            for kv in status.values:
                kind, _, topic = kv.key.partition("/")
                if kind in counts and topic:
                    with contextlib.suppress(ValueError):
                        counts[kind]["/" + topic.lstrip("/")] = int(kv.value)
            name = status.name.removesuffix(": recorder")
            reports.append({"name": name, "timestamp_ns": rec.timestamp_ns, **counts})
    return reports


def _add_recorder_report(out: BagContents, unclosed: bool) -> None:
    """:attr:`BagContents.recorder` and its ``problems`` lines (see :func:`read_bag`)."""
    reports = recorder_reports(out)
    if not reports:
        return
    last = out.recorder = reports[-1]
    missing = {t: n for t, n in last["missing"].items() if n}
    if missing:
        out.problems.append(
            f"recorder {last['name']} counted {sum(missing.values())} messages missing from "
            "the bag: " + ", ".join(f"{t}={n}" for t, n in missing.items())
        )
    if unclosed:
        after = sum(r.timestamp_ns > last["timestamp_ns"] for r in out.records)
        out.problems.append(
            f"the bag was not closed (its recorder stopped or was killed): its last report "
            f"in the bag, {sum(last['recorded'].values())} messages recorded by then, is "
            f"followed by {after} more; what it took after its last flush is lost"
        )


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
