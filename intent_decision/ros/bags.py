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
import struct
import time
from pathlib import Path

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Writer

from intent_decision.ros import contracts

#: Contract topics -> (ROS type name, QoS the bridge/nodes offer in lockstep).
from intent_decision.ros.bag_reading import (  # noqa: F401  (re-exported: the bag API)
    _TYPESTORE,
    CONTRACT_TOPICS,
    STORAGES,
    BagContents,
    BagRecord,
    deserialize,
    from_bag_qos,
    msg_class,
    read_bag,
    read_mcap_tolerant,
    recorder_reports,
    to_bag_qos,
)

#: Default of :class:`BagWriter`'s ``flush_s``: at most this much recording is lost when
#: the recorder process dies without closing its bag (SIGKILL, a crash, power kept).
FLUSH_S = 1.0


class BagWriter:
    """Writes CDR messages to a new rosbag2 directory; topics are added on first use.

    Crash safety: every ``flush_s`` seconds (checked at each :meth:`write`, and by the
    :class:`Recorder` once a second) what was written goes to the file: mcap closes its
    pending chunk (chunk + message indexes written, Python's buffer handed to the OS),
    sqlite3 commits. A recorder killed with SIGKILL leaves a file holding everything up to
    its last flush, without the mcap summary, footer and ``metadata.yaml`` that only
    :meth:`close` writes; :func:`read_bag` reads it (problem ``bag truncated after N
    messages``) and :func:`recover_bag` rewrites it as a complete bag. ``flush_s`` ``0``
    flushes after every message (one mcap chunk each), ``None`` only at :meth:`close`
    (one chunk per MiB, the file unreadable until then). Handing data to the OS survives
    the process, not a power cut (no fsync).
    """

    def __init__(
        self,
        path: str | Path,
        storage: str = "mcap",
        compression: str = "none",
        flush_s: float | None = FLUSH_S,
    ) -> None:
        """``compression``: ``none`` or ``zstd`` (mcap: zstd-compressed chunks)."""
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        if compression not in ("none", "zstd"):
            raise ValueError(f"compression must be 'none' or 'zstd', got {compression!r}")
        if flush_s is not None and not flush_s >= 0.0:
            raise ValueError(f"flush_s must be >= 0 or None, got {flush_s!r}")
        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"bag {self.path} exists already, not overwriting")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.storage = storage
        self.flush_s = flush_s
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        if compression == "zstd":
            from rosbags.rosbag2 import CompressionFormat, CompressionMode

            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self._conns: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.flushes = 0  # flushes so far
        self.flushed = 0  # messages in the file as of the last flush
        self._last_flush = time.monotonic()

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
        self.flush_if_due()

    def flush_if_due(self) -> bool:
        """:meth:`flush` when ``flush_s`` has passed since the last one; whether it did."""
        if self.flush_s is None or time.monotonic() - self._last_flush < self.flush_s:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Put everything written so far into the file, readable after a crash (mcap: the
        pending chunk closed and written with its message indexes; sqlite3: committed)."""
        storage = None if self._writer is None else self._writer.storage
        if storage is None:
            return
        self._last_flush = time.monotonic()
        if hasattr(storage, "close_chunk"):  # rosbags' McapWriter
            if storage.chunk.msgs:  # messages pending (else schemas/channels wait for them)
                storage.close_chunk()
            storage.bio.flush()
        elif hasattr(storage, "conn"):  # rosbags' Sqlite3Writer
            storage.conn.commit()
        self.flushes += 1
        self.flushed = sum(self.counts.values())

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def recover_bag(src: str | Path, out: str | Path, storage: str | None = None) -> BagContents:
    """Rewrite the readable part of bag ``src`` (a recorder killed before closing it, a
    cut file) as a complete new bag ``out`` (summary, footer, ``metadata.yaml``: rosbags'
    reader and ``ros2 bag`` open it); ``storage``: that of ``src`` by default. Returns
    what was read from ``src`` (its ``problems`` say what was lost).

    :raises FileNotFoundError: no bag at ``src``.
    :raises ValueError: ``out`` exists, or nothing is readable in ``src``.
    """
    contents = read_bag(src)
    if not contents.records:
        why = "; ".join(contents.problems) or "no messages"
        raise ValueError(f"nothing readable in {src}: {why}")
    if storage is None:
        src_path = Path(src)
        files = list(src_path.iterdir()) if src_path.is_dir() else [src_path]
        storage = "sqlite3" if any(f.suffix == ".db3" for f in files) else "mcap"
    writer = BagWriter(out, storage, flush_s=None)
    try:
        for topic, type_name in contents.types.items():
            try:
                writer.add_topic(topic, type_name, contents.qos.get(topic, contracts.QOS_RELIABLE))
            except Exception as exc:  # a type rosbags' Jazzy type store does not know
                contents.problems.append(f"{topic} ({type_name}) not rewritten: {exc}")
        for rec in contents.records:
            if rec.topic in writer.counts:
                writer.write(rec.topic, rec.raw, rec.timestamp_ns)
    finally:
        writer.close()
    return contents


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


#: A state that an episode event names (``step``, ``end``: by its stamp) counts as missing
#: once the event is this old [s] and the state was not recorded (it may still be queued).
EVENT_GRACE_S = 1.0
#: Recorded states no event named (yet) that a :class:`Recorder` remembers, newest kept.
_UNNAMED_STATES = 4096


class Recorder:
    """Records every contract topic into a :class:`BagWriter`, counting what it missed.

    Subscriptions take raw CDR with :func:`recording_qos` (keep all) in one callback group
    of their own. Every message taken is written at once (under ``lock`` when given).
    ``missing`` per topic is the largest of: the holes in the publishers' sequence numbers
    (:class:`~intent_decision.ros.diagnostics.SequenceGaps`: lost or overwritten before
    being taken, and sent before the recorder matched), what :attr:`expected` (set by the
    stack at its end) says was published beyond what was recorded, and for
    ``vehicle_states`` the states that the recorded episode events name by stamp (each
    ``step`` event its state's, each ``end`` event the terminal state's) but that never
    came, counted once the event is :data:`EVENT_GRACE_S` old (all at :meth:`close`).
    The last also counts states lost before the publisher the recorder hears numbered
    them (a relay, a lossy link upstream).

    The counts go to /diagnostics (status ``<node>: recorder``, ``recorded/<topic>`` and
    ``missing/<topic>`` for every contract topic from the first report, at 0; level WARN
    once anything is missing) once a second of wall time and at :meth:`close`. Each report
    is also written into the bag itself (and not recorded again when it comes back over
    DDS), followed by a :meth:`BagWriter.flush`, so a bag whose recorder was killed ends
    with what its recorder had recorded and missed as of its last flush
    (:attr:`BagContents.recorder`).
    """

    def __init__(
        self, node, writer: BagWriter, stream_qos: str = "reliable", on_message=None, lock=None
    ) -> None:
        import threading
        from collections import deque

        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
        from rclpy.clock import Clock, ClockType

        from intent_decision.ros.diagnostics import SequenceGaps

        self.node, self.writer = node, writer
        self.on_message = on_message
        self.lock = lock if lock is not None else threading.Lock()
        self.recorded: dict[str, int] = {t: 0 for t in CONTRACT_TOPICS}
        self.gaps = {t: SequenceGaps() for t in CONTRACT_TOPICS}
        self.expected: dict[str, int] = {}  # topic -> messages known to have been published
        self.states_never_recorded = 0  # named by an event, not come within the grace
        self._named: dict[int, float] = {}  # state stamp -> when an event named it
        self._unnamed: dict[int, None] = {}  # recorded state stamps no event named yet
        self.last_message = time.monotonic()
        self._own: deque[bytes] = deque(maxlen=32)  # own reports, written already
        self._closing = False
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
            if topic == contracts.TOPIC_DIAGNOSTICS and raw in self._own:
                self._own.remove(raw)  # a report of this recorder: in the bag already
                return
            self.gaps[topic].see(info)
            if self.writer is None:
                return
            self.writer.write(topic, raw)
            self.recorded[topic] += 1
            self.last_message = time.monotonic()
            if topic == contracts.TOPIC_STATES:
                self._see_state(raw)
            elif topic == contracts.TOPIC_EPISODE_EVENTS:
                self._see_event(raw)
            if self.on_message is not None:
                self.on_message(topic, raw)

    def _see_state(self, raw: bytes) -> None:
        """A recorded state: no longer awaited if an event named it, else remembered."""
        if len(raw) < 12 or raw[1] not in (0, 1):  # not CDR (little / big endian)
            return
        sec, nsec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
        stamp = sec * 1_000_000_000 + nsec  # header.stamp, the first field
        if self._named.pop(stamp, None) is None:
            self._unnamed[stamp] = None
            if len(self._unnamed) > _UNNAMED_STATES:
                del self._unnamed[next(iter(self._unnamed))]

    def _see_event(self, raw: bytes) -> None:
        """A recorded ``step`` / ``end`` event names the state of its ``stamp_ns``."""
        import json

        from rclpy.serialization import deserialize_message
        from std_msgs.msg import String

        try:
            ev = json.loads(deserialize_message(raw, String).data)
            if ev.get("event") not in ("step", "end") or int(ev.get("episode", -1)) < 0:
                return
            stamp = int(ev["stamp_ns"])
        except (ValueError, TypeError, KeyError, AttributeError):
            return  # not an event of the contract naming a state
        if stamp in self._unnamed:
            del self._unnamed[stamp]  # recorded already
        else:
            self._named.setdefault(stamp, time.monotonic())

    def missing(self) -> dict[str, int]:
        """Per contract topic: messages published that the recorder did not get (the
        sequence holes, what :attr:`expected` says was published beyond what was
        recorded, or the states named by events that never came, whichever is largest:
        a loss at the very end leaves no hole, nor does one before a relay)."""
        due = time.monotonic() - EVENT_GRACE_S
        while self._named:
            stamp, when = next(iter(self._named.items()))
            if when > due and not self._closing:
                break
            del self._named[stamp]
            self.states_never_recorded += 1
        out = {
            t: max(g.missing + g.before_first, self.expected.get(t, 0) - self.recorded[t])
            for t, g in self.gaps.items()
        }
        states = contracts.TOPIC_STATES
        out[states] = max(out[states], self.states_never_recorded)
        return out

    def wait_idle(self, idle_s: float = 0.3, timeout: float = 10.0) -> bool:
        """Wait until no message arrived for ``idle_s`` (the queues are drained)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if time.monotonic() - self.last_message >= idle_s:
                return True
            time.sleep(0.02)
        return False

    def _report_msg(self):
        """The ``<node>: recorder`` status of the counts now (under ``lock``)."""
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
        return msg

    def _write_report(self) -> bytes:
        """The report, serialized, written into the bag (then flushed) while it is open."""
        from rclpy.serialization import serialize_message

        with self.lock:
            raw = serialize_message(self._report_msg())
            if self.writer is not None:
                self.writer.write(contracts.TOPIC_DIAGNOSTICS, raw)
                self.recorded[contracts.TOPIC_DIAGNOSTICS] += 1
                if self.writer.flush_s is not None and self.writer.flush_s <= 1.0:
                    self.writer.flush()  # the bag's readable part ends with this report
                else:
                    self.writer.flush_if_due()
                self._own.append(raw)
                if self.on_message is not None:
                    self.on_message(contracts.TOPIC_DIAGNOSTICS, raw)
        return raw

    def publish(self) -> None:
        """The report: into the bag (then flushed), then on /diagnostics."""
        self._pub.publish(self._write_report())

    def close(self) -> dict:
        """Stop the periodic report, write and publish the last counts (every recorded
        end event counted), close the bag; returns :meth:`report`."""

        with self.lock:
            self._closing = True
        with contextlib.suppress(Exception):  # the context may be shut down already
            self._timer.cancel()  # no report races the node's destruction after this
        raw = self._write_report()
        with contextlib.suppress(Exception):
            self._pub.publish(raw)
        with self.lock:
            if self.writer is not None:
                self.writer.close()
                self.writer = None
        return self.report()

    def report(self) -> dict:
        """``{"recorded": {topic: n}, "missing": {topic: n}}``."""
        with self.lock:
            return {"recorded": dict(self.recorded), "missing": self.missing()}


def main(argv: list[str] | None = None) -> int:
    """``python -m intent_decision.ros.bags recover BAG OUT [--storage mcap|sqlite3]``:
    :func:`recover_bag`, printing what was read and lost; status 2 (one line on stderr)
    for a missing bag, an existing ``OUT`` or nothing readable."""
    import argparse
    import sys

    parser = argparse.ArgumentParser(prog="python -m intent_decision.ros.bags")
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser(
        "recover",
        help="rewrite a bag its recorder never closed (killed, cut) as a complete bag",
    )
    rec.add_argument("bag", help="the damaged bag (directory, .mcap or .db3)")
    rec.add_argument("out", help="the new bag directory to create")
    rec.add_argument("--storage", choices=sorted(STORAGES), default=None)
    args = parser.parse_args(argv)
    try:
        contents = recover_bag(args.bag, args.out, args.storage)
    except (FileNotFoundError, ValueError) as exc:
        print(f"error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    for p in contents.problems:
        print(f"problem: {p}")
    print(f"wrote {args.out}: {len(contents.records)} messages")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
