"""The registry of the methods the project trains and evaluates: the rows of Table II.

Every list of method names (the ``train --method`` choices, the runs ``reproduce`` and
``sweep`` can train, the rows and paper rows of the tables, the checkpoint suffixes) is
derived from :data:`REGISTRY`; nothing else names the methods.

Families:

* ``joint``: :class:`~intent_decision.learning.joint_ppo.JointPPO` (Algorithm 1), with the
  learner's ``method`` (``ours`` or ``ppo_ablation``) and config overrides;
* ``sb3``: a Stable-Baselines3 baseline (its section of ``config/baselines.yaml``);
* ``derived``: evaluated from another method's checkpoints with a policy-spec prefix
  (e.g. ``shield:``), not trained.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

FAMILIES: tuple[str, ...] = ("joint", "sb3", "derived")


@dataclass(frozen=True)
class Method:
    """One method (a Table II row)."""

    name: str
    """Row and checkpoint name (``checkpoints/<scenario>/<name>_seed<k>.pt``)."""
    family: str
    """``joint``, ``sb3`` or ``derived`` (see the module docstring)."""
    paper_row: str
    """The paper's Table II row it is read against (``""``: none)."""
    learner: str = ""
    """``joint``: ``JointPPOConfig.method`` (``ours`` or ``ppo_ablation``)."""
    config: dict[str, Any] = field(default_factory=dict)
    """``joint``: ``JointPPOConfig`` fields set for this method (under the run's own;
    nested as in a YAML config, e.g. ``{"model": {"plan_features": True}}``)."""
    teacher: dict[str, Any] | None = None
    """``joint``: a DAgger warm start before joint PPO (``ours_teacher``), its
    :class:`~intent_decision.learning.teacher.TeacherConfig` fields (a field may be
    ``{scenario: value, "default": value}``,
    :func:`~intent_decision.learning.teacher.teacher_config`); the run trains the
    student first (``<run_dir>/teacher.pt``, resumable after each round) and PPO starts
    from it (``init_checkpoint``). None: PPO from scratch."""
    base: str = ""
    """``derived``: the trained method whose checkpoints it evaluates."""
    policy_prefix: str = ""
    """``derived``: the policy-spec prefix put before the base checkpoint's path."""
    algorithm: str = ""
    """``sb3``: the Stable-Baselines3 algorithm (``DQN``, ``A2C``, ``PPO``)."""
    plan_check: bool = False
    """The policy also reads each maneuver's predicted time to collision (the candidates'
    check, ``plan_features`` / an SB3 observation with the check)."""
    beyond_paper: bool = False
    """A row of ours beyond the paper's method (labelled so in the tables)."""
    summary: str = ""
    """One line for tables and ``--help``."""

    @property
    def trained(self) -> bool:
        return self.family != "derived"

    @property
    def suffix(self) -> str:
        """The checkpoint file suffix: ``.zip`` for SB3, ``.pt`` otherwise."""
        return ".zip" if self.family == "sb3" else ".pt"


PLAN_FEATURES: dict[str, Any] = {"model": {"plan_features": True}}
"""The training config of the methods whose policy also reads the candidates' check."""

REGISTRY: dict[str, Method] = {
    m.name: m
    for m in (
        Method(
            "sb3_a2c", "sb3", "A2C", algorithm="A2C", summary="SB3 A2C on the flat state matrix"
        ),
        Method(
            "sb3_dqn", "sb3", "DQN", algorithm="DQN", summary="SB3 DQN on the flat state matrix"
        ),
        Method(
            "sb3_ppo", "sb3", "PPO", algorithm="PPO", summary="SB3 PPO on the flat state matrix"
        ),
        Method(
            "sb3_ppo_plan",
            "sb3",
            "PPO",
            algorithm="PPO",
            plan_check=True,
            beyond_paper=True,
            summary="SB3 PPO, the state matrix with each maneuver's time to collision with "
            "the SVs at constant velocity",
        ),
        Method(
            "ppo_ablation",
            "joint",
            "PPO",
            learner="ppo_ablation",
            summary="our planner without the intentions",
        ),
        Method("ours", "joint", "Ours", learner="ours", summary="the paper's method"),
        Method(
            "ours_shield",
            "derived",
            "Ours",
            base="ours",
            policy_prefix="shield:",
            beyond_paper=True,
            summary="ours with the prediction-based veto at inference",
        ),
        Method(
            "ours_plan",
            "joint",
            "Ours",
            learner="ours",
            config=PLAN_FEATURES,
            plan_check=True,
            beyond_paper=True,
            summary="ours, the policy also given each maneuver's predicted time to collision",
        ),
        Method(
            "ours_plan_shield",
            "derived",
            "Ours",
            base="ours_plan",
            policy_prefix="shield:",
            beyond_paper=True,
            summary="ours_plan with the prediction-based veto at inference",
        ),
        Method(
            "ours_plan_interactive",
            "derived",
            "Ours",
            base="ours_plan",
            policy_prefix="interactive:",
            beyond_paper=True,
            summary="ours_plan proposing, the interactive planner deciding: maneuver "
            "sequences against SVs that react, each on its most likely route",
        ),
        Method(
            "ppo_ablation_plan",
            "joint",
            "PPO",
            learner="ppo_ablation",
            config={"model": {"plan_features": True, "plan_predictions": "cv"}},
            plan_check=True,
            beyond_paper=True,
            summary="the ablation, the policy given each maneuver's time to collision with the "
            "SVs at constant velocity",
        ),
        Method(
            "ours_teacher",
            "joint",
            "Ours",
            learner="ours",
            config=PLAN_FEATURES,
            # rounds of about as many decisions everywhere: 1 900-2 900 per round of 50
            # episodes on the intersections and the roundabout, about 120 per straight-road
            # episode of the teacher (success after about 24 s at 5 Hz)
            teacher={
                "teacher": "lookahead",
                "rounds": 4,
                "episodes_per_round": {"default": 50, "straight_road": 20},
            },
            plan_check=True,
            beyond_paper=True,
            summary="ours_plan warm-started by DAgger from the lookahead, then joint PPO",
        ),
        Method(
            "ours_teacher_shield",
            "derived",
            "Ours",
            base="ours_teacher",
            policy_prefix="shield:",
            beyond_paper=True,
            summary="ours_teacher with the prediction-based veto at inference",
        ),
    )
}
"""Every method, in the order of the tables."""

METHODS: tuple[str, ...] = tuple(REGISTRY)
TRAINED: tuple[str, ...] = tuple(n for n, m in REGISTRY.items() if m.trained)
JOINT: tuple[str, ...] = tuple(n for n, m in REGISTRY.items() if m.family == "joint")
SB3: tuple[str, ...] = tuple(n for n, m in REGISTRY.items() if m.family == "sb3")
LEARNERS: tuple[str, ...] = tuple(dict.fromkeys(REGISTRY[n].learner for n in JOINT))
"""The joint learner's variants (``JointPPOConfig.method``): ``ours``, ``ppo_ablation``."""
DERIVED: tuple[str, ...] = tuple(n for n, m in REGISTRY.items() if m.family == "derived")


SHIPPED: dict[str, str] = {
    "straight_road": "ours_plan_shield",
    "intersection_v0": "ours_plan_interactive",
    "intersection_v1": "ours_plan_interactive",
    "roundabout": "ours_plan_interactive",
}
"""The row the shipped planner is per scenario: the best of Table II among the rows a
planner node runs (``ours_shield``, ``ours_plan_shield``, ``ours_plan_interactive``) by
success, then safety, then efficiency (``results/table2.md``, 3 training seeds x 100
evaluation episodes): ``ours_plan_interactive`` on the intersections and the roundabout,
``ours_plan_shield`` on the straight road (100 % against 99.7 %; see
docs/planning.md#the-shipped-planner). The nodes load the checkpoints of its trained
base by default (:func:`shipped_checkpoint_method`); the safety layer is the planner's
``interactive`` parameter for the interactive row, ``shield`` for the shield rows (on in
``config/demo.yaml``)."""


def shipped_checkpoint_method(scenario: str) -> str:
    """The trained method whose checkpoints the nodes load by default for ``scenario``
    (the base of its :data:`SHIPPED` row; ``ours`` for a scenario not listed)."""
    method = REGISTRY[SHIPPED.get(scenario, "ours")]
    return method.base or method.name


def policy_name(uses_intentions: bool, plan_features: bool, layer: str = "") -> str:
    """The row a joint checkpoint's policy is, from what it reads (intentions, the plan
    check) and its safety layer (``""``, ``"shield"`` or ``"interactive"``): the registered
    joint method without a teacher, then the derived row of that layer over it
    (``<base>_<layer>`` where none is registered)."""
    learner = "ours" if uses_intentions else "ppo_ablation"
    base = next(
        n
        for n, m in REGISTRY.items()
        if m.family == "joint"
        and m.learner == learner
        and m.plan_check == plan_features
        and m.teacher is None
    )
    if not layer:
        return base
    prefix = f"{layer}:"
    derived = (n for n, m in REGISTRY.items() if m.base == base and m.policy_prefix == prefix)
    return next(derived, f"{base}_{layer}")


def get_method(name: str) -> Method:
    """The registered method ``name``; a one-line ``ValueError`` naming the known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r} (one of {', '.join(METHODS)})") from None
