"""Helpers shared by the ROS test modules (imported as ``ros_helpers``: pytest puts this
directory on ``sys.path``)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


def three_car_table(step: int):
    """A vehicle table of 8 rows with three cars abreast at 25 m/s (ids 0..2), 5 m further
    on per ``step``: the states the bag and fault tests publish."""
    import numpy as np

    from intent_decision.features.vehicle_table import empty_table

    t = empty_table(8)
    t[:3, 0] = 1.0
    t[:3, 1] = np.arange(3)
    t[:3, 2] = 20.0 * np.arange(3) + 5.0 * step
    t[:3, 4] = 25.0
    t[:3, 7] = 1.0
    return t


def wait_for(pred: Callable[[], object], timeout: float = 10.0, poll: float = 0.01) -> bool:
    """Poll ``pred`` until it is truthy (True) or ``timeout`` seconds pass (False); the
    nodes spin in their own threads meanwhile."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll)
    return False


def spin_in_background(node) -> Callable[[float], None]:
    """Spin ``node`` (a plain rclpy node of the test) in a single-threaded executor in a
    daemon thread; returns ``stop(join_timeout_s)``, which ends the spinning and joins
    the thread (for at most ``join_timeout_s`` [s])."""
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor()
    ex.add_node(node)
    stopped = threading.Event()

    def spin() -> None:
        while not stopped.is_set():
            ex.spin_once(timeout_sec=0.02)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()

    def stop(join_timeout_s: float) -> None:
        stopped.set()
        thread.join(timeout=join_timeout_s)

    return stop


def published_counts(results: list[dict]) -> dict[str, int]:
    """What a lockstep run publishes per topic, from its end events (the contracts)."""
    from intent_decision.ros import contracts

    states = sum(r["steps"] + 1 for r in results)  # + one terminal state per episode
    return {
        contracts.TOPIC_STATES: states,
        contracts.TOPIC_CLOCK: states + 1,  # + sim time one period before the first state
        contracts.TOPIC_EPISODE_EVENTS: sum(r["steps"] + 2 for r in results) + 1,
        contracts.TOPIC_INTENTIONS: states,
        contracts.TOPIC_MANEUVER: states,
    }


def assert_bag_complete(out: dict) -> None:
    """The bag of a :func:`~intent_decision.ros.stack.run_stack` result holds every message
    the run published on the contract topics (and the recorder's report says so)."""
    from intent_decision.ros import bags, contracts

    report = out["bag_report"]
    assert report["missing"] == {t: 0 for t in bags.CONTRACT_TOPICS}, report
    counts: dict[str, int] = {}
    for rec in bags.read_bag(out["bag"]).records:
        counts[rec.topic] = counts.get(rec.topic, 0) + 1
    assert counts == report["recorded"]
    for topic, n in published_counts(out["results"]).items():
        assert counts[topic] == n, (topic, counts[topic], n)
    assert counts[contracts.TOPIC_DIAGNOSTICS] > 0
