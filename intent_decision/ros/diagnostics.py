"""Diagnostics shared by the nodes: drops counted per reason and published on
/diagnostics (:class:`DropCounter`), messages a subscription never got, from the
publishers' sequence numbers (:class:`SequenceGaps`), and a wall-clock log throttle
(:class:`Throttle`)."""

from __future__ import annotations

import time
from collections import Counter

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from intent_decision.ros import contracts


class DropCounter:
    """Counts dropped messages per reason, logs them throttled, publishes /diagnostics.

    Every reason of :data:`contracts.DROP_REASONS` and every key of ``extra`` (the node's
    own counters) is in the first report already, at 0.
    """

    def __init__(
        self,
        node: Node,
        period_s: float = 1.0,
        extra: dict[str, object] | None = None,
        counts: Counter[str] | None = None,
    ) -> None:
        self.node = node
        self.counts: Counter[str] = Counter({reason: 0 for reason in contracts.DROP_REASONS})
        self.counts.update(counts or {})  # those of an earlier configure of the node
        self.extra: dict[str, object] = dict(extra or {})
        self._pub = node.create_publisher(
            contracts.DiagnosticArray, contracts.TOPIC_DIAGNOSTICS, contracts.QOS_DIAGNOSTICS
        )
        self._last_log: dict[str, float] = {}
        self._dirty = True
        self._timer = node.create_timer(
            period_s, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    def drop(self, reason: str, message: str) -> None:
        self.counts[reason] += 1
        self._dirty = True
        now = time.monotonic()
        if now - self._last_log.get(reason, -1e9) >= 2.0:
            self._last_log[reason] = now
            self.node.get_logger().warning(
                f"dropped message ({reason}, {self.counts[reason]} so far): {message}"
            )
        self.publish()

    @classmethod
    def reopen(cls, node: Node, old: DropCounter | None, **extra) -> DropCounter:
        """A counter for a node's (re)configure: ``old``'s counts and extra values kept
        (updated with ``extra``), so /diagnostics counts over the node's whole life."""
        if old is None:
            return cls(node, extra=extra)
        old.close()
        return cls(node, extra={**old.extra, **extra}, counts=old.counts)

    def close(self) -> None:
        """Destroy the publisher and the timer (the counts stay readable)."""
        if self._pub is None:
            return
        self.node.destroy_timer(self._timer)
        self.node.destroy_publisher(self._pub)
        self._pub = self._timer = None

    def publish(self) -> None:
        if self._pub is None:  # closed: the node was cleaned up or shut down
            return
        if self._pub.get_subscription_count() == 0:
            # nobody would get it; publishing before a subscriber (a recorder) is matched
            # would only show as a hole in this publisher's sequence numbers there
            return
        stamp = self.node.get_clock().now().nanoseconds
        self._pub.publish(
            contracts.diagnostics_msg(self.node.get_name(), stamp, dict(self.counts), self.extra)
        )
        self._dirty = False


class SequenceGaps:
    """Messages a subscription never got, from the publishers' sequence numbers.

    DDS numbers the samples of each publisher 1, 2, 3, ... (rclpy's ``MessageInfo``
    ``publication_sequence_number``). A hole between two numbers taken from one
    subscription is a message that was lost or overwritten in a queue before it was
    taken. Several publishers on a topic are followed as separate runs of numbers (a
    restarted publisher starts a new run at 1). ``missing`` counts the holes;
    ``before_first`` counts what a publisher had sent before this subscription first
    heard of it (a run first seen at number n > 1).
    """

    MAX_RUNS = 64

    def __init__(self) -> None:
        self.runs: list[int] = []
        self.missing = 0
        self.before_first = 0

    def see(self, info) -> int:
        """Account for one taken message (its ``MessageInfo`` dict or the number itself);
        returns how many messages were missing right before it."""
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else info
        if seq is None or seq <= 0 or seq >= 2**63:  # the RMW does not number samples
            return 0
        runs = self.runs
        for i, last in enumerate(runs):
            if last == seq - 1:
                runs[i] = seq
                return 0
        older = [i for i, last in enumerate(runs) if last < seq - 1]
        if seq > 1 and older:
            i = max(older, key=runs.__getitem__)
            gap = seq - 1 - runs[i]
            runs[i] = seq
            self.missing += gap
            return gap
        if len(runs) >= self.MAX_RUNS:
            runs.remove(min(runs))
        runs.append(seq)
        self.before_first += seq - 1
        return 0


class Throttle:
    """True at most once per ``period_s`` (wall clock)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._last = -1e18

    def __call__(self) -> bool:
        now = time.monotonic()
        if now - self._last >= self.period_s:
            self._last = now
            return True
        return False
