"""One policy interface for the evaluation harness, rendering and the ROS nodes.

A :class:`Policy` maps the current vehicle table (the scenario observation, see
:mod:`intent_decision.features.vehicle_table`) to one of the five maneuvers. Policies
may keep state across steps (e.g. a trajectory buffer), cleared by :meth:`Policy.reset`
at every episode start.

:func:`load_policy` turns a command-line spec into a policy:

* ``random``: uniform over the 5 maneuvers (seeded per episode);
* ``idle``: always maneuver 1 (keep lane and speed);
* a path ending in ``.pt``: a checkpoint of our method (or its ablation);
* a path ending in ``.zip``: a Stable-Baselines3 baseline (DQN, A2C, PPO).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

#: The paper's five maneuvers, in highway-env DiscreteMetaAction order.
MANEUVERS: tuple[str, ...] = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
IDLE = 1


@runtime_checkable
class Policy(Protocol):
    """What the evaluation harness needs from a driving policy."""

    name: str

    def reset(self, seed: int | None = None) -> None:
        """Clear per-episode state; ``seed`` seeds any randomness of the episode."""

    def act(self, table: np.ndarray) -> int:
        """The maneuver (0..4) for the current vehicle table ``(1 + N, 8)``."""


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


class PolicySpecError(ValueError):
    """A policy spec that names nothing loadable."""


def load_policy(spec: str, scenario: str, backend: str | None = None) -> Policy:
    """Build the policy named by ``spec`` for ``scenario``.

    ``backend`` picks the inference backend of a ``.pt`` checkpoint (``numpy`` or
    ``torch``; default: the checkpoint's, ``numpy`` unless it names one); other policies
    ignore it.

    :raises PolicySpecError: for an unknown spec or a missing file.
    :raises intent_decision.models.checkpoint.CheckpointMismatchError: for a checkpoint of
        another scenario or shape.
    """
    if spec == "random":
        return RandomPolicy()
    if spec == "idle":
        return ConstantPolicy(IDLE)
    path = Path(spec)
    if path.suffix in (".pt", ".zip") and not path.is_file():
        raise PolicySpecError(f"policy file not found: {spec}")
    if path.suffix == ".pt":
        from intent_decision.models.agent import IntentAgentPolicy

        return IntentAgentPolicy.from_checkpoint(path, scenario, backend)
    if path.suffix == ".zip":
        from intent_decision.learning.baselines import SB3Policy

        return SB3Policy.from_checkpoint(path, scenario)
    raise PolicySpecError(
        f"unknown policy {spec!r}: use 'random', 'idle', a .pt checkpoint or an SB3 .zip"
    )
