"""The paper's five maneuvers: the action space every policy, planner and message shares.

The bottom of the package: it imports nothing of it, so every layer may import it.
"""

from __future__ import annotations

#: The five maneuvers, in highway-env DiscreteMetaAction order (the action indices).
MANEUVERS: tuple[str, ...] = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER = range(len(MANEUVERS))
