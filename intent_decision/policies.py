"""One policy interface for the evaluation harness, rendering and the ROS nodes.

A :class:`Policy` maps the current vehicle table (the scenario observation, see
:mod:`intent_decision.features.vehicle_table`) to one of the five maneuvers. Policies
may keep state across steps (e.g. a trajectory buffer), cleared by :meth:`Policy.reset`
at every episode start.

:func:`load_policy` turns a command-line spec into a policy:

* ``random``: uniform over the 5 maneuvers (seeded per episode);
* ``idle``: always maneuver 1 (keep lane and speed);
* ``gap``: :class:`GapAcceptancePolicy`, a rule for the intersections;
* ``lookahead`` / ``lookahead_cv`` (``lookahead:horizon=10,svs=cv,candidates=FASTER+IDLE``):
  :class:`~intent_decision.planning.lookahead.LookaheadPolicy`, the privileged ceiling
  that plans on copies of the simulator (evaluation and rendering only);
* ``shield:CKPT[,horizon_s=2.0,margin=0.5,predictions=cv]``: the checkpoint's policy with
  the prediction-based safety check (:class:`~intent_decision.planning.shield.PredictionShield`
  as the safety layer of :class:`~intent_decision.planning.pipeline.IntentAgentPolicy`, row
  ``ours_shield``);
* a path ending in ``.pt``: a checkpoint of our method (or its ablation);
* a path ending in ``.zip``: a Stable-Baselines3 baseline (DQN, A2C, PPO).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

#: The paper's five maneuvers, in highway-env DiscreteMetaAction order.
MANEUVERS: tuple[str, ...] = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
IDLE, FASTER, SLOWER = 1, 3, 4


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
    if spec == "gap":
        if not scenario.startswith("intersection"):
            raise PolicySpecError(f"policy 'gap' is a rule for the intersections, not {scenario}")
        return GapAcceptancePolicy()
    if spec.split(":", 1)[0] in ("lookahead", "lookahead_cv"):
        from intent_decision.planning.lookahead import LookaheadConfig, LookaheadPolicy

        try:
            return LookaheadPolicy(scenario, LookaheadConfig.from_spec(spec))
        except ValueError as exc:
            raise PolicySpecError(str(exc)) from None
    if spec.startswith("shield:"):
        from intent_decision.planning.pipeline import IntentAgentPolicy
        from intent_decision.planning.shield import parse_shield_spec

        try:
            ckpt, config = parse_shield_spec(spec)
        except ValueError as exc:
            raise PolicySpecError(str(exc)) from None
        if not Path(ckpt).is_file():
            raise PolicySpecError(f"policy file not found: {ckpt}")
        try:
            return IntentAgentPolicy.from_checkpoint(ckpt, scenario, backend, shield=config)
        except ValueError as exc:
            raise PolicySpecError(str(exc)) from None
    path = Path(spec)
    if path.suffix in (".pt", ".zip") and not path.is_file():
        raise PolicySpecError(f"policy file not found: {spec}")
    if path.suffix == ".pt":
        from intent_decision.planning.pipeline import IntentAgentPolicy

        return IntentAgentPolicy.from_checkpoint(path, scenario, backend)
    if path.suffix == ".zip":
        from intent_decision.learning.baselines import SB3Policy

        return SB3Policy.from_checkpoint(path, scenario)
    raise PolicySpecError(
        f"unknown policy {spec!r}: use 'random', 'idle', 'gap', 'lookahead[_cv]', "
        "a .pt checkpoint or an SB3 .zip"
    )
