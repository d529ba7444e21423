"""The interactive planner's configuration (:class:`InteractiveConfig`), its per-scenario
choices (:data:`CONFIG_BY_SCENARIO`) and what it counts (:class:`PlannerStats`); the
planner is :mod:`intent_decision.planning.interactive`."""

from __future__ import annotations

from dataclasses import dataclass, field

from intent_decision.planning.route_belief import BeliefParams
from intent_decision.planning.traffic import TrafficParams


@dataclass(frozen=True)
class InteractiveConfig:
    """Parameters of :class:`InteractivePlanner`."""

    horizon_s: float = 4.0
    """Length of a rollout [s]."""
    holds: tuple[int, ...] = (1, 3, 8)
    """For how many decisions a sequence holds its first maneuver before its second [-]."""
    margin: float = 0.3
    """Clearance between the ego's and an SV's rectangles that still counts as a
    collision [m]."""
    tau_lateral: float = 0.8
    """Time constant of the ego's lateral offset decay onto its target lane [s]."""
    terminal_speed_s: float = 0.0
    """Progress counts the final speed times this on top of the distance travelled [s]."""
    progress_tol: float = 0.5
    """Sequences this close to the best progress count as equal [m]."""
    frame_check: bool = True
    """Test collisions at every simulation frame (positions interpolated between the
    rollout's steps) as highway-env does; False: at the decision steps only."""
    contingent: bool = True
    """With hypotheses: a sequence is acceptable if it is safe in world 0 (every SV on its
    most likely route) and, for every other world, some sequence that agrees with it
    until that world's SV has visibly taken its other route (:attr:`part_distance`,
    :attr:`reveal_delay`) is safe there; its value is the worst world's best such
    sequence's progress. False: one sequence safe in every world."""
    part_distance: float = 1.5
    """Branches of an SV are told apart once its positions on them differ by this [m]."""
    reveal_delay: int = 1
    """Decisions after the branches part before the planner may act on it [-]."""
    regulation_offset: int | None = None
    """Simulation frames before the first decision (highway-env's intersection reset
    simulates 3 s at 15 Hz), which with the decision count gives the phase of the right
    of way checks; None: unknown (the fixed ``TrafficParams.regulation_phase``)."""
    yield_state: bool = False
    """Infer which SVs are yielding now (:meth:`InteractivePlanner._yielding`); False:
    none until the first check."""
    yield_decel: float = 4.5
    """Braking harder than this since the last decision counts as yielding [m/s2]."""
    estimate_targets: bool = False
    """Estimate each SV's IDM target speed from its observed acceleration (see
    :meth:`InteractivePlanner._targets`); False: its observed speed."""
    target_acc_min: float = 0.3
    """Accelerations below this do not raise an SV's target speed estimate [m/s2]."""
    keep_clear: bool = True
    """A rollout in which the ego stands still (below ``STOPPED``, not moving off) inside
    the junction's box (:func:`~.shield.junction_box`) counts as colliding from then on:
    the SVs with the right of way pass by a vehicle standing there, not always clear of
    it. No effect on a road without a junction."""
    reactive: bool = True
    """SVs answer the ego (IDM behind it, right of way); False: constant speed along
    their branches (ablation)."""
    hypotheses: bool = False
    """Route hypotheses per SV (one world per other hypothesis, see :attr:`contingent`);
    False (the default, best on validation: results/experiments/interactive_planner):
    each SV on its most likely branch only."""
    risk_budget: float | None = None
    """With hypotheses: accept a sequence whose collision probability is at most this
    (per SV, the probability mass of its route hypotheses under which the sequence meets
    it, over world 0 and that SV's own deviations; SVs taken as independent) instead of
    the contingent or strict test; the safest sequence where none is within it. None:
    :attr:`contingent` decides."""
    prune_distance: float | None = 10.0
    """With hypotheses: an SV's other route hypothesis gets no world of its own where its
    branch, as far as the SV can drive in the horizon, stays farther than this from every
    candidate's ego positions (it cannot bring the SV to the ego; its probability counts
    as safe) [m]. None: every hypothesis above ``p_min`` gets one."""
    max_worlds: int = 17
    """At most this many joint hypotheses per decision (the most probable) [-]."""
    p_min: float = 0.05
    """Route hypotheses below this probability are dropped [-]."""
    reach_slack: float = 15.0
    """An SV's branches count as one while they part more than its speed times the
    horizon plus this ahead of it [m]."""
    traffic: TrafficParams | None = None
    """The SVs' model; None: :meth:`TrafficParams.for_scenario`."""
    belief: BeliefParams = field(default_factory=BeliefParams)
    """How route probabilities follow the SVs' motion (its ``p_min`` is replaced by
    :attr:`p_min`)."""

    @classmethod
    def for_scenario(cls, scenario: str, **overrides) -> InteractiveConfig:
        """The defaults with :data:`CONFIG_BY_SCENARIO`'s entries for ``scenario``, then
        ``overrides``, applied."""
        return cls(**{**CONFIG_BY_SCENARIO.get(scenario, {}), **overrides})

    def __post_init__(self) -> None:
        if not self.horizon_s > 0:
            raise ValueError(f"horizon_s must be > 0 s, got {self.horizon_s}")
        if self.margin < 0:
            raise ValueError(f"margin must be >= 0 m, got {self.margin}")
        if not self.holds or min(self.holds) < 1:
            raise ValueError(f"holds must be >= 1 decisions, got {self.holds}")


CONFIG_BY_SCENARIO: dict[str, dict] = {}
"""Where a scenario's best configuration differs from :class:`InteractiveConfig`'s
defaults, chosen on validation episodes (see
``results/experiments/interactive_planner/README.md``). Empty: the defaults (each SV on
its most likely route) are the best on every scenario measured. On 200 validation
episodes (seeds 900200..900399) route hypotheses with a risk budget of 0.4 gave 76.0 %
success and 82.0 % safety on intersection_v0 against 79.5 / 88.5 % with the most likely
route, and on intersection_v1 no budget beat the most likely route's 82.5 %. Used by
:meth:`InteractiveConfig.for_scenario`, ``InteractivePlanner(scenario)``, ``interactive:``
policy specs and the nodes' ``interactive`` parameter."""


@dataclass
class PlannerStats:
    """What the planner did so far (per object, across episodes)."""

    decisions: int = 0
    overrides: int = 0
    """Decisions whose maneuver differs from the proposal."""
    all_unsafe: int = 0
    """Decisions where every sequence collided in some world (contingent: in world 0)."""
    uncovered: int = 0
    """Contingent planning: decisions where no first maneuver covered every world; with a
    risk budget: where none was within it (the least uncovered probability, or risk, was
    taken)."""
    worlds: int = 0
    """Joint hypotheses rolled out, summed over decisions."""
    latency_s: list[float] = field(default_factory=list)
    """Wall time of each decision [s]."""
    last: dict = field(default_factory=dict)
    """The last decision: proposal, action, the chosen sequence, safe sequences."""
