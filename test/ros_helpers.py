"""Helpers shared by the ROS test modules (imported as ``ros_helpers``: pytest puts this
directory on ``sys.path``)."""

from __future__ import annotations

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
