"""One policy interface for the evaluation harness, rendering and the ROS nodes.

A :class:`Policy` maps the current vehicle table (the scenario observation, see
:mod:`intent_decision.features.vehicle_table`) to one of the five maneuvers
(:mod:`intent_decision.maneuvers`). Policies may keep state across steps (e.g. a
trajectory buffer), cleared by :meth:`Policy.reset` at every episode start.

The reference rules live here (``random``, ``idle``, ``gap``); a command-line spec is
turned into any policy (checkpoints, the shield, the lookahead, SB3 baselines) by
:func:`intent_decision.evaluation.policy_specs.load_policy`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from intent_decision.maneuvers import FASTER, IDLE, MANEUVERS, SLOWER


@runtime_checkable
class Policy(Protocol):
    """What the evaluation harness needs from a driving policy."""

    name: str

    def reset(self, seed: int | None = None) -> None:
        """Clear per-episode state; ``seed`` seeds any randomness of the episode."""

    def act(self, table: np.ndarray) -> int:
        """The maneuver (0..4) for the current vehicle table ``(1 + N, 8)``."""


def start_episode(policy: Policy, env: object, seed: int) -> None:
    """Reset ``policy`` for an episode of ``env`` just reset with ``seed``; a privileged
    policy (one with ``attach_env``, e.g. the lookahead) is handed the env as well."""
    policy.reset(int(seed))
    attach = getattr(policy, "attach_env", None)
    if attach is not None:
        attach(env)


class RandomPolicy:
    """Uniformly random maneuvers, reproducible from the episode seed."""

    name = "random"

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, table: np.ndarray) -> int:
        return int(self._rng.integers(len(MANEUVERS)))


class ConstantPolicy:
    """Always the same maneuver (``idle`` by default)."""

    def __init__(self, action: int = IDLE) -> None:
        self.action = int(action)
        self.name = MANEUVERS[self.action].lower()

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, table: np.ndarray) -> int:
        return self.action


class GapAcceptancePolicy:
    """A gap-acceptance rule for the two intersections (a reference, not learned).

    The intersection's centre is the origin of the world frame. While the ego has not
    reached the centre, it compares the time it would need to get there at ``go_speed``
    with each approaching SV's time to the centre at its current speed: if any of the
    two differ by less than ``window``, and the ego is within ``stop_distance`` of the
    centre, it slows down (SLOWER: towards a stop); otherwise, and once inside the
    centre or past it, it goes (FASTER). It ignores lanes, routes and turn signals, so
    it also waits for SVs that would not have crossed its path.

    :param window: time gap accepted between ego and SV arrivals [s].
    :param go_speed: speed the ego would cross at [m/s] (the top target speed).
    :param stop_distance: distance from the centre within which the ego may wait [m].
    :param inside: distance from the centre under which the ego never stops [m].
    """

    name = "gap"

    def __init__(
        self,
        window: float = 1.0,
        go_speed: float = 9.0,
        stop_distance: float = 30.0,
        inside: float = 8.0,
    ) -> None:
        self.window, self.go_speed = float(window), float(go_speed)
        self.stop_distance, self.inside = float(stop_distance), float(inside)

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, table: np.ndarray) -> int:
        table = np.asarray(table, dtype=np.float64)
        pos, vel = table[:, 2:4], table[:, 4:6]  # [m], [m/s]
        dist = np.hypot(pos[:, 0], pos[:, 1])  # to the centre [m]
        radial = (pos * vel).sum(-1)  # < 0: moving towards the centre, > 0: away
        if dist[0] < self.inside or radial[0] > 0 or dist[0] > self.stop_distance:
            return FASTER  # inside, past the centre, or not near it yet
        t_ego = dist[0] / self.go_speed  # [s]
        speed = np.maximum(np.hypot(vel[1:, 0], vel[1:, 1]), 0.1)
        t_sv = dist[1:] / speed  # [s]
        conflict = (table[1:, 0] > 0.5) & (radial[1:] < 0) & (np.abs(t_sv - t_ego) < self.window)
        return SLOWER if conflict.any() else FASTER


def reference_policy(spec: str, scenario: str) -> Policy | None:
    """The reference rule named by ``spec`` for ``scenario``: ``random``, ``idle`` or
    ``gap``; None for any other spec.

    :raises ValueError: ``gap`` outside the intersections.
    """
    if spec == "random":
        return RandomPolicy()
    if spec == "idle":
        return ConstantPolicy(IDLE)
    if spec == "gap":
        if not scenario.startswith("intersection"):
            raise ValueError(f"policy 'gap' is a rule for the intersections, not {scenario}")
        return GapAcceptancePolicy()
    return None
