"""Helpers shared by the ROS test modules (imported as ``ros_helpers``: pytest puts this
directory on ``sys.path``)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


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
