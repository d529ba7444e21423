"""The model's configuration and the shapes every host shares (torch-free).

:class:`ModelConfig` is saved with every checkpoint and runtime weight file; the networks
themselves (torch) are in :mod:`intent_decision.models.networks`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from intent_decision.features.spectral_config import SpectralConfig

#: Inference backends by name (the first is the default; :mod:`~.backends`).
BACKENDS: tuple[str, ...] = ("numpy", "torch")

N_ACTIONS = 5
STATE_DIM = 7
N_KIN = 6
N_PLAN = N_ACTIONS
"""Plan features per decision (``plan_features``): one per candidate maneuver."""


def with_plan(intentions: np.ndarray, plan: np.ndarray) -> np.ndarray:
    """Intentions ``(..., N, D)`` with the ego's row ``(..., 1 + N, D)`` in front: the
    plan features ``(..., N_PLAN)`` in its first entries, zeros after them (the policy
    input of ``plan_features`` models; :meth:`EgoAttentionNet.prepare`)."""
    intentions = np.asarray(intentions, dtype=np.float32)
    ego = np.zeros((*intentions.shape[:-2], 1, intentions.shape[-1]), np.float32)
    ego[..., 0, :N_PLAN] = plan
    return np.concatenate([ego, intentions], axis=-2)


def check_at_least_one(config: object, names: tuple[str, ...], prefix: str = "") -> None:
    """A config's check of its counts: each field of ``names`` at least 1, else the
    one-line ``ValueError`` ``"<prefix><name> must be >= 1, got <value>"``."""
    for name in names:
        if int(getattr(config, name)) < 1:
            raise ValueError(f"{prefix}{name} must be >= 1, got {getattr(config, name)}")


PREDICTIONS: tuple[str, ...] = ("decoded", "cv", "both")
"""Where a check's SV futures come from (the plan check's ``plan_predictions``, the
shield's ``predictions``): the trajectory decoder, constant velocity, or both (a maneuver
must clear each SV on both futures)."""


@dataclass(frozen=True)
class ModelConfig:
    """Shapes and architecture of predictor, decoder and policy (saved in checkpoints).

    Also the ``model`` section of a training config
    (:attr:`~intent_decision.learning.config.JointPPOConfig.model`): the one place its
    fields and their defaults are defined. ``n_svs``, ``use_intentions`` and
    ``spectral.dt`` are not set there: the learner takes them from the scenario and the
    method."""

    n_svs: int = 8
    """N: surrounding-vehicle rows of the state matrix (the scenario's)."""
    spectral: SpectralConfig = field(default_factory=SpectralConfig)
    """History horizon, STFT and normalisation."""
    d_model: int = 32
    """Token width of the spectrum attention net."""
    n_heads: int = 4
    """Attention heads of the spectrum attention net."""
    intention_dim: int = 16
    """D: width of the intention tensor P per SV."""
    pred_hidden: int = 128
    """Hidden width of the intention decoder and trajectory decoder MLPs."""
    policy_hidden: int = 64
    """Per-vehicle encoder / attention width of actor and critic."""
    policy_heads: int = 4
    """Ego-attention heads of actor and critic."""
    use_intentions: bool = True
    """Feed the predicted intentions to the policy (False: the PPO ablation; the
    training config's ``method``)."""
    decision_period: int = 1
    """Env steps each maneuver is held for: the policy decides at the first step of an
    episode and every ``decision_period`` steps after it, and repeats its maneuver in
    between (1: a decision at every step, the paper's 0.2 s; 5: a decision every 1 s).
    The trajectory buffer and the predictor keep the env's rate. In training, PPO's
    transitions are the decisions, with the rewards of the held steps discounted by
    ``gamma`` per env step into one, and ``gamma ** decision_period`` between decisions;
    evaluation and the nodes hold alike."""
    residual_cv: bool = False
    """The trajectory decoder predicts the future as constant-velocity extrapolation of
    the history's latest sample plus a learned residual (its last layer starts at zero,
    so an untrained predictor predicts constant velocity). False: the paper's decoder,
    the whole future from ``P``."""
    plan_features: bool = False
    """Beyond the paper (row ``ours_plan``): the actor and critic also get the
    prediction-based check of each candidate maneuver
    (:meth:`~intent_decision.planning.shield.PredictionShield.clearances`: the time to its
    first predicted collision on the ego's motion model against the decoded SV futures),
    in the ego row's intention slot (its first :data:`N_PLAN` entries; the other rows
    keep ``P``). Without the predictor (``use_intentions`` false, row
    ``ppo_ablation_plan``) the SV rows' slots hold zeros and the check clears constant
    velocity alone (``plan_predictions: cv``)."""
    plan_keep_clear: bool = False
    """The plan features' check also counts the ego standing still inside an
    intersection's box as a collision (the shield's ``keep_clear``). False: the check the
    shipped ``ours_plan`` checkpoints were trained with; saved in the checkpoint, so a
    policy reads at inference what it was trained on."""
    plan_predictions: str = "both"
    """The SV futures the plan features' check clears a candidate against (the shield's
    ``predictions``): ``both`` (the decoded future and the constant-velocity one, the
    check of the shipped ``ours_plan`` checkpoints), ``decoded`` or ``cv`` (constant
    velocity alone: what the check is worth without the predictor's futures)."""

    def __post_init__(self) -> None:
        check_at_least_one(self, ("decision_period",))
        if self.plan_features and not self.use_intentions and self.plan_predictions != "cv":
            raise ValueError(
                "plan_features without the predictor (use_intentions false) check constant "
                "velocity alone: plan_predictions must be cv"
            )
        if self.plan_features and self.intention_dim < N_PLAN:
            raise ValueError(f"plan_features needs intention_dim >= {N_PLAN}")
        if self.plan_predictions not in PREDICTIONS:
            raise ValueError(
                f"plan_predictions must be one of {', '.join(PREDICTIONS)}, "
                f"got {self.plan_predictions!r}"
            )

    @property
    def horizon(self) -> int:
        return self.spectral.horizon

    @property
    def policy_takes_p(self) -> bool:
        """Whether the policy's rows carry a D-wide input beside the state: the SVs'
        intentions, and the ego row's plan features (``plan_features``; zeros in the SV
        rows without the predictor)."""
        return self.use_intentions or self.plan_features

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        data = dict(data)
        data["spectral"] = SpectralConfig(**data.get("spectral", {}))
        return cls(**data)
