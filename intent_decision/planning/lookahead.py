"""The lookahead reference policy: the ceiling every learned planner is read against.

**Privileged**: it reads the simulator, never the ROS topics. At each decision it
deep-copies the scenario environment once per candidate maneuver, steps the copy with that
maneuver held for ``horizon`` decisions, and takes the candidate whose copy ends best:

1. no collision and no off-road (a failure later is better than a failure sooner);
2. then a success (a sooner success is better);
3. then the larger return over the horizon;
4. ties go to the earlier candidate in ``candidates`` (FASTER first by default).

``svs`` chooses what the copies know of the surrounding vehicles' (SVs') futures:

* ``true`` (perfect foresight): the copies run the SVs' own IDM/MOBIL models with the
  simulator's random state, so they see exactly what the SVs will do;
* ``cv`` (constant velocity): every SV in a copy keeps its speed and heading, and no new
  SV spawns, i.e. the SVs' futures are replaced by the simplest prediction; only the ego's
  own motion model and the road are privileged;
* ``route`` (a diagnostic): every SV in a copy follows its true route (the lanes it will
  take) at its current speed, reacting to nothing (no IDM, no right-of-way rule), and no
  new SV spawns: perfect knowledge of where each SV goes, none of how it reacts, which
  separates the two from ``true``.

Cost: ``len(candidates) * horizon`` simulated decisions per decision (30-50 here), on one
core 0.36 / 0.34 s a decision on intersection_v1 / the roundabout on the scenarios' road
(:mod:`~intent_decision.scenarios.roads`), 0.81 / 0.59 s with highway-env's own road code
(``python bench/bench_lookahead.py --scenario S``: 20 decisions of validation episode
900001; results/bench/lookahead.txt), where a learned policy takes about a millisecond.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np

from intent_decision.maneuvers import FASTER, IDLE, MANEUVERS, SLOWER

SV_MODELS: tuple[str, ...] = ("true", "cv", "route")
"""What the copies know of the SVs: their true models, constant velocity, or their true
routes at constant speed."""


def default_candidates(scenario: str) -> tuple[int, ...]:
    """FASTER, IDLE, SLOWER on the one-lane intersection; all five maneuvers elsewhere."""
    if scenario == "intersection_v0":
        return (FASTER, IDLE, SLOWER)
    return (FASTER, IDLE, SLOWER, 0, 2)


@dataclass(frozen=True)
class LookaheadConfig:
    """Parameters of :class:`LookaheadPolicy` (spec ``lookahead:key=value,...``)."""

    horizon: int = 10
    """Decisions each candidate is held for in its copy (10 = 2 s at 5 Hz)."""
    candidates: tuple[int, ...] | None = None
    """Maneuvers tried, in tie-break order (None: :func:`default_candidates`)."""
    svs: str = "true"
    """``true`` (perfect foresight), ``cv`` (SVs at constant velocity) or ``route`` (SVs
    on their true routes at constant speed); see the module."""

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"lookahead horizon must be >= 1 decision, got {self.horizon}")
        if self.svs not in SV_MODELS:
            raise ValueError(
                f"lookahead svs must be one of {', '.join(SV_MODELS)}, got {self.svs!r}"
            )
        if self.candidates is not None and (
            not self.candidates or any(not 0 <= a < len(MANEUVERS) for a in self.candidates)
        ):
            raise ValueError(f"lookahead candidates must be maneuvers 0..4, got {self.candidates}")

    @classmethod
    def from_spec(cls, spec: str) -> LookaheadConfig:
        """Parse ``lookahead``, ``lookahead_cv`` or ``lookahead:horizon=10,svs=cv,
        candidates=FASTER+IDLE+SLOWER``.

        :raises ValueError: for an unknown key or a bad value (one readable line).
        """
        name, _, args = spec.partition(":")
        if name not in ("lookahead", "lookahead_cv"):
            raise ValueError(f"not a lookahead spec: {spec!r} (lookahead[_cv][:key=value,...])")
        kwargs: dict[str, Any] = {"svs": "cv"} if name == "lookahead_cv" else {}
        for item in filter(None, args.split(",")):
            key, sep, value = item.partition("=")
            if not sep:
                raise ValueError(f"lookahead option {item!r} is not key=value")
            if key == "horizon":
                try:
                    kwargs["horizon"] = int(value)
                except ValueError:
                    raise ValueError(
                        f"lookahead horizon must be an integer, got {value!r}"
                    ) from None
            elif key == "svs":
                kwargs["svs"] = value
            elif key == "candidates":
                names = [n.strip().upper() for n in value.split("+")]
                unknown = [n for n in names if n not in MANEUVERS]
                if unknown:
                    raise ValueError(
                        f"unknown lookahead candidate(s) {unknown}; valid: {', '.join(MANEUVERS)}"
                    )
                kwargs["candidates"] = tuple(MANEUVERS.index(n) for n in names)
            else:
                raise ValueError(
                    f"unknown lookahead option {key!r} (valid: horizon, svs, candidates)"
                )
        return cls(**kwargs)


def _freeze_svs(env: Any) -> None:
    """Make every SV of ``env`` (a copy) drive on at constant velocity, spawn none."""
    ego = env.vehicle
    for v in env.road.vehicles:
        if v is ego:
            continue
        v.action = {"steering": 0.0, "acceleration": 0.0}
        v.act = _no_action  # instance attribute: the copy's SV no longer decides
    if hasattr(env, "_spawn_vehicle"):
        env._spawn_vehicle = _no_action


def _route_svs(env: Any) -> None:
    """Make every SV of ``env`` (a copy) follow its route at its current speed, reacting to
    nothing (no IDM, no right-of-way rule), spawn none."""
    from highway_env.vehicle.controller import ControlledVehicle

    ego = env.vehicle
    for v in env.road.vehicles:
        if v is ego or not isinstance(v, ControlledVehicle):
            continue
        v.target_speed = float(v.speed)  # [m/s]
        v.act = _follow_route(v, ControlledVehicle)
    if hasattr(env.road, "enforce_road_rules"):
        env.road.enforce_road_rules = _no_action
    if hasattr(env, "_spawn_vehicle"):
        env._spawn_vehicle = _no_action


def _follow_route(vehicle: Any, controlled: type) -> Any:
    def act(action: Any = None) -> None:
        controlled.act(vehicle)  # lane following towards the route, speed held

    return act


def _no_action(*args: Any, **kwargs: Any) -> None:
    return None


class LookaheadPolicy:
    """Simulator-copy lookahead (see the module docstring); needs :meth:`attach_env`.

    The evaluation harness calls ``attach_env(env)`` after every reset (any policy with
    that method gets it); :meth:`act` then ignores the table and plans on the env.
    """

    privileged = True

    def __init__(self, scenario: str, config: LookaheadConfig = LookaheadConfig()) -> None:
        self.scenario = scenario
        self.config = config
        self.candidates = config.candidates or default_candidates(scenario)
        self.name = {"true": "lookahead", "cv": "lookahead_cv"}.get(
            config.svs, f"lookahead_{config.svs}"
        )
        self._env: Any = None

    def reset(self, seed: int | None = None) -> None:
        pass

    def attach_env(self, env: Any) -> None:
        """Plan on ``env`` (a scenario env, wrapped or not) from now on."""
        self._env = getattr(env, "unwrapped", env)

    def act(self, table: np.ndarray) -> int:
        if self._env is None:
            raise RuntimeError(
                "the lookahead policy reads the simulator: run it through "
                "`intent-decision evaluate` / `render` (it cannot drive over ROS)"
            )
        best, best_key = self.candidates[0], None
        for action in self.candidates:
            key = self._score(action)
            if best_key is None or key > best_key:
                best, best_key = action, key
        return int(best)

    def _score(self, action: int) -> tuple[float, ...]:
        env = copy.deepcopy(self._env)
        if self.config.svs == "cv":
            _freeze_svs(env)
        elif self.config.svs == "route":
            _route_svs(env)
        total = 0.0
        for k in range(self.config.horizon):
            _, reward, terminated, truncated, info = env.step(int(action))
            total += float(reward)
            outcome = info.get("outcome")
            if outcome in ("collision", "offroad"):
                return (0.0, float(k), 0.0, 0.0)  # fail later is better
            if outcome == "success":
                return (1.0, 1.0, -float(k), total)
            if terminated or truncated:
                break
        return (1.0, 0.0, 0.0, total)
