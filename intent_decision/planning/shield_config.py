"""The prediction shield's configuration (:class:`ShieldConfig`), its per-scenario
defaults, the pinned check of the ``plan_features`` policies (:func:`pinned_check_config`), its
statistics and the ``shield:CKPT[,key=value...]`` spec parser; the shield itself is
:mod:`~intent_decision.planning.shield`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from intent_decision.models.config import PREDICTIONS

CV_LANES: tuple[str, ...] = ("straight", "nearest", "all")
"""What the constant-velocity futures follow: a straight line, the lane branch nearest the
decoded future, every lane branch, or every lane branch with the ego answering each once
it shows (:attr:`ShieldConfig.cv_lanes`)."""

PROGRESS_BY_SCENARIO: dict[str, bool] = {
    "straight_road": True,
    "intersection_v0": True,
    "intersection_v1": True,
    "roundabout": True,
}
"""``progress`` where the config leaves it None, per scenario (chosen on validation
episodes: docs/planning.md, the shield's options)."""


CV_LANES_BY_SCENARIO: dict[str, str] = {
    "straight_road": "straight",
    "intersection_v0": "straight",
    "intersection_v1": "straight",
    "roundabout": "all",
}
"""``cv_lanes`` where the config leaves it None, per scenario (chosen on validation
episodes: docs/planning.md and results/experiments/lane_futures)."""


@dataclass(frozen=True)
class ShieldConfig:
    """Parameters of :class:`PredictionShield` (checkpoint-independent; YAML ``shield:``)."""

    horizon_s: float = 3.2
    """Rollout length [s] (at most the predictor's horizon H * dt)."""
    margin: float = 0.5
    """Extra clearance between the two rectangles that still counts as a collision [m]."""
    tau_lateral: float = 0.8
    """Time constant of the ego's lateral offset decay onto the target lane [s]."""
    max_wait_s: float = 0.0
    """Standing still longer than this [s], the ego moves off (FASTER) as soon as that
    rollout is collision-free, whatever the policy proposes (a policy that rarely saw the
    ego stand may keep asking to stay); ``inf``: never."""
    progress: bool | None = None
    """Where the policy asks for less than the top target speed, send FASTER whenever its
    rollout is collision-free (the shield then also chooses the speed: the policy's lane
    choices stand, its hesitation does not). None: :data:`PROGRESS_BY_SCENARIO`."""
    predictions: str = "both"
    """SV futures: ``decoded`` (the trajectory decoder), ``cv`` (constant velocity) or
    ``both`` (a maneuver must clear each SV on both)."""
    keep_clear: bool = True
    """Never stand in the junction: a rollout in which the ego stands still (below
    ``STOPPED``, not moving off) inside the intersection's box (:func:`junction_box`)
    counts as colliding from that step, as the SVs with the right of way do not yield to
    a vehicle standing in their path. No effect on a road without a junction (chosen on
    validation episodes: results/experiments/keep_clear)."""

    cv_lanes: str | None = None
    """What the constant-velocity future follows: ``straight`` (a straight line),
    ``nearest`` (the map: each SV at its current speed along the centre line of the lane
    it is on, :class:`~.route.LaneMap`, through the roads after it on the branch nearest
    its decoded future, with ``predictions: cv`` nearest the straight line) or ``all``
    (along the lane, one future per branch: straight on, turning, leaving; a maneuver
    must clear them all). The lateral offset decays with ``tau_lateral``; a straight
    line where an SV is on no lane. None: :data:`CV_LANES_BY_SCENARIO`."""

    def __post_init__(self) -> None:
        if not self.horizon_s > 0:
            raise ValueError(f"shield horizon_s must be > 0 s, got {self.horizon_s}")
        if self.margin < 0:
            raise ValueError(f"shield margin must be >= 0 m, got {self.margin}")
        if not self.tau_lateral > 0:
            raise ValueError(f"shield tau_lateral must be > 0 s, got {self.tau_lateral}")
        if not self.max_wait_s >= 0:
            raise ValueError(f"shield max_wait_s must be >= 0 s, got {self.max_wait_s}")
        if self.cv_lanes is not None and self.cv_lanes not in CV_LANES:
            raise ValueError(
                f"shield cv_lanes must be one of {', '.join(CV_LANES)}, got {self.cv_lanes!r}"
            )
        if self.predictions not in PREDICTIONS:
            raise ValueError(
                f"shield predictions must be one of {', '.join(PREDICTIONS)}, "
                f"got {self.predictions!r}"
            )


@dataclass
class ShieldStats:
    """What the shield did so far (per object, across episodes)."""

    decisions: int = 0
    vetoes: int = 0
    """Proposals replaced because their rollout collided."""
    restorations: int = 0
    """Proposals re-read towards the target speed the policy asked for (after a veto)."""
    all_unsafe: int = 0
    """Decisions where every candidate's rollout collided."""
    move_offs: int = 0
    """Stops ended by ``max_wait_s`` (FASTER sent where the policy asked otherwise)."""
    last: dict = field(default_factory=dict)
    """The last decision: proposal, command, action, first colliding step per candidate."""


def pinned_check_config(keep_clear: bool = False, predictions: str = "both") -> ShieldConfig:
    """The check behind ``ours_plan``'s plan features (:meth:`PredictionShield.clearances`),
    every field pinned (a later change of the shield's defaults must not change what a
    trained policy reads): the check the shipped ``ours_plan`` checkpoints were trained
    with (straight-line futures; standing in a junction counted only with ``keep_clear``,
    ``ModelConfig.plan_keep_clear``; the decoded and the constant-velocity futures unless
    ``predictions`` says otherwise, ``ModelConfig.plan_predictions``)."""
    return ShieldConfig(
        horizon_s=3.2,
        margin=0.5,
        tau_lateral=0.8,
        max_wait_s=0.0,
        progress=None,
        predictions=str(predictions),
        keep_clear=bool(keep_clear),
        cv_lanes="straight",
    )


def _boolean(value: str) -> bool:
    if value.lower() not in ("true", "false", "1", "0"):
        raise ValueError(f"expected true or false, got {value!r}")
    return value.lower() in ("true", "1")


def auto_value(value: str) -> str | None:
    """``auto`` -> None (the scenario's default, as the node parameters say), else the value."""
    return None if value == "auto" else value


def parse_shield_spec(spec: str) -> tuple[str, ShieldConfig]:
    """``shield:CKPT[,key=value...]`` -> (checkpoint path, config); keys are the
    :class:`ShieldConfig` fields. :raises ValueError: for a bad key or value."""
    body = spec.split(":", 1)[1] if ":" in spec else ""
    path, *items = body.split(",")
    if not path:
        raise ValueError("policy 'shield:CKPT' needs a .pt checkpoint after 'shield:'")
    return path, parse_shield_options(items)


def parse_shield_options(items: Sequence[str]) -> ShieldConfig:
    """``["key=value", ...]`` (the options of a ``shield:`` spec) -> :class:`ShieldConfig`.
    :raises ValueError: for a bad key or value."""
    kwargs: dict[str, object] = {}
    types = {
        "horizon_s": float,
        "margin": float,
        "tau_lateral": float,
        "max_wait_s": float,
        "progress": _boolean,
        "predictions": str,
        "keep_clear": _boolean,
        "cv_lanes": auto_value,
    }
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in types:
            raise ValueError(
                f"shield option {item!r}: use key=value with key in {', '.join(types)}"
            )
        try:
            kwargs[key] = types[key](value)
        except ValueError:
            raise ValueError(f"shield option {key}: bad value {value!r}") from None
    return ShieldConfig(**kwargs)  # type: ignore[arg-type]
