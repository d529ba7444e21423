"""A lossy, slow link as a real rclpy node: :class:`LossyRelay` takes ``vehicle_states``
messages (serialized) from one topic and republishes them on another, dropping some and
delaying others by a fixed pattern over the arrival order, and logs what it did to each.

Used by ``test_ros_faults.py``: the bridge's states are remapped to a raw topic
(``--ros-args -r``), the relay feeds the contract topic the predictor, planner and
recorder listen on.
"""

from __future__ import annotations

import heapq
import threading
import time
from dataclasses import dataclass, field

#: Per arrival index ``n``, by ``n % 10``: what the link does (20 % dropped, 10 % delayed
#: a little, 10 % delayed past the next states).
PATTERN = {1: "drop", 6: "drop", 3: "short", 8: "long"}


def _cloud():
    from sensor_msgs.msg import PointCloud2

    return PointCloud2


@dataclass
class RelayLog:
    """What the relay did, by state stamp [ns]; times are ``time.monotonic()``."""

    received: dict[int, float] = field(default_factory=dict)  # stamp -> arrival
    dropped: list[int] = field(default_factory=list)
    delayed: dict[int, float] = field(default_factory=dict)  # stamp -> delay [s]
    published: dict[int, float] = field(default_factory=dict)  # stamp -> when republished
    stale: list[int] = field(default_factory=list)  # republished after a newer stamp


class LossyRelay:
    """Relays ``source`` -> ``target`` (``sensor_msgs/PointCloud2``, serialized, QoS
    ``qos`` on both sides) on ``node``: arrival ``n`` is dropped, delayed by ``short_s``
    or ``long_s``, or forwarded at once, as :data:`PATTERN` says for ``n % 10``. Delayed
    messages are republished by a thread of the relay when due. With ``connect`` false
    it subscribes to ``source`` only at :meth:`connect` (a bridge waiting for its
    subscribers starts then)."""

    def __init__(
        self,
        node,
        source: str,
        target: str,
        qos,
        short_s: float = 0.05,
        long_s: float = 0.45,
        pattern: dict[int, str] | None = None,
        connect: bool = True,
    ) -> None:
        self.node, self.short_s, self.long_s = node, short_s, long_s
        self.pattern = dict(PATTERN if pattern is None else pattern)
        self.log = RelayLog()
        self._n = 0
        self._newest = -1
        self._lock = threading.Lock()
        self._due: list[tuple[float, int, bytes]] = []
        self._wake = threading.Condition(self._lock)
        self._stopped = False
        self.source, self.qos, self.sub = source, qos, None
        self.pub = node.create_publisher(_cloud(), target, qos)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        if connect:
            self.connect()

    def connect(self) -> None:
        """Subscribe to the source topic (once)."""
        if self.sub is None:
            self.sub = self.node.create_subscription(
                _cloud(), self.source, self._on, self.qos, raw=True
            )

    @staticmethod
    def stamp_of(raw: bytes) -> int:
        from rclpy.serialization import deserialize_message

        stamp = deserialize_message(raw, _cloud()).header.stamp
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)

    def _on(self, raw: bytes) -> None:
        now = time.monotonic()
        stamp = self.stamp_of(raw)
        with self._lock:
            what = self.pattern.get(self._n % 10, "forward")
            self._n += 1
            self.log.received[stamp] = now
            if what == "drop":
                self.log.dropped.append(stamp)
            elif what in ("short", "long"):
                delay = self.short_s if what == "short" else self.long_s
                self.log.delayed[stamp] = delay
                heapq.heappush(self._due, (now + delay, stamp, raw))
                self._wake.notify()
            else:
                self._publish(stamp, raw)

    def _publish(self, stamp: int, raw: bytes) -> None:
        """Republish (under the lock), noting a stamp older than one sent already."""
        if stamp < self._newest:
            self.log.stale.append(stamp)
        self._newest = max(self._newest, stamp)
        self.log.published[stamp] = time.monotonic()
        self.pub.publish(raw)

    def _run(self) -> None:
        with self._lock:
            while not self._stopped:
                if not self._due:
                    self._wake.wait(0.1)
                    continue
                due, stamp, raw = self._due[0]
                left = due - time.monotonic()
                if left > 0:
                    self._wake.wait(left)
                    continue
                heapq.heappop(self._due)
                self._publish(stamp, raw)

    def stop(self) -> None:
        with self._lock:
            self._stopped = True
            self._wake.notify()
        self._thread.join(2.0)
