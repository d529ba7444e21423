"""The stack's supervisor (:class:`Supervisor`): the lifecycle client of every node, the
listener of the episode events, and the count of what the bag's recorder wrote.
"""

from __future__ import annotations

import threading
import time

from intent_decision.ros import contracts
from intent_decision.ros.stack_config import NODES


class Supervisor:
    """Lifecycle client + event listener in its own node; the bag's recorder in another."""

    def __init__(self, node, recorder=None, nodes: tuple[str, ...] = NODES) -> None:
        from lifecycle_msgs.srv import ChangeState
        from std_msgs.msg import String

        self.node = node
        self.results: list[dict] = []
        self.run_complete = threading.Event()
        self.recorder = recorder
        self._recorded: dict[str, set[int]] = {
            t: set()
            for t in (contracts.TOPIC_STATES, contracts.TOPIC_INTENTIONS, contracts.TOPIC_MANEUVER)
        }
        self._clients = {n: node.create_client(ChangeState, f"/{n}/change_state") for n in nodes}
        node.create_subscription(
            String, contracts.TOPIC_EPISODE_EVENTS, self._on_event, contracts.QOS_EVENTS
        )
        if recorder is not None:
            recorder.on_message = self._record

    def _record(self, topic: str, raw: bytes) -> None:
        """Called by the recorder (under its lock) for every message it wrote."""
        if topic in self._recorded:
            stamp = _cdr_header_stamp_ns(raw)
            if stamp is not None:
                self._recorded[topic].add(stamp)

    def unanswered(self) -> int:
        """Recorded states still lacking their recorded intentions or maneuver."""
        if self.recorder is None:
            return 0
        with self.recorder.lock:
            states = self._recorded[contracts.TOPIC_STATES]
            return len(states - self._recorded[contracts.TOPIC_INTENTIONS]) + len(
                states - self._recorded[contracts.TOPIC_MANEUVER]
            )

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until the recorder's queues are drained and every recorded state has its
        intentions and maneuver in the bag.

        The planner also answers each episode's terminal state (the bridge ignores it), and
        those last answers are still in flight when ``run_complete`` arrives; shutting the
        nodes down before they are recorded would cut them from the bag.
        """
        if self.recorder is None:
            return True
        end = time.monotonic() + timeout
        self.recorder.wait_idle(0.3, timeout)
        while self.unanswered() and time.monotonic() < end:
            time.sleep(0.02)
        self.recorder.wait_idle(0.3, max(0.0, end - time.monotonic()))
        return self.unanswered() == 0

    def expected_counts(self) -> dict[str, int]:
        """What the bridge published and the answers it asked for, from the end events:
        per episode ``steps + 1`` states (the terminal one included), one ``/clock`` per
        state + the one before the first, ``steps + 2`` events + ``run_complete``; one
        intentions and one maneuver message per state."""
        states = sum(int(r["steps"]) + 1 for r in self.results)
        return {
            contracts.TOPIC_STATES: states,
            contracts.TOPIC_CLOCK: states + 1,
            contracts.TOPIC_EPISODE_EVENTS: sum(int(r["steps"]) + 2 for r in self.results) + 1,
            contracts.TOPIC_INTENTIONS: states,
            contracts.TOPIC_MANEUVER: states,
        }

    def _on_event(self, msg) -> None:
        try:
            ev = contracts.msg_to_event(msg)
        except contracts.ContractError:
            return
        if ev["event"] != "end":
            return
        if ev.get("outcome") == "run_complete":
            self.run_complete.set()
            return
        if any(r["episode"] == ev["episode"] for r in self.results):
            return
        self.results.append(ev)
        print(
            f"episode {ev['episode']:3d}  seed {ev['seed']:6d}  {ev['outcome']:9s}  "
            f"t={ev['time']:6.1f} s  steps={ev['steps']:4d}  return={ev['return']:8.3f}",
            flush=True,
        )

    def transition(self, node: str, label: str, timeout: float = 60.0) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        ids = {
            "configure": Transition.TRANSITION_CONFIGURE,
            "activate": Transition.TRANSITION_ACTIVATE,
            "deactivate": Transition.TRANSITION_DEACTIVATE,
            "cleanup": Transition.TRANSITION_CLEANUP,
        }
        client = self._clients[node]
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f"{node}: lifecycle service not available after {timeout} s")
        req = ChangeState.Request()
        req.transition.id = ids[label]
        future = client.call_async(req)
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            time.sleep(0.01)
        return bool(future.done() and future.result().success)


def _cdr_header_stamp_ns(raw: bytes) -> int | None:
    """``header.stamp`` [ns] of a CDR message whose first field is a std_msgs/Header."""
    import struct

    if len(raw) < 12 or raw[1] not in (0, 1):
        return None
    sec, nsec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
    return sec * 1_000_000_000 + nsec
