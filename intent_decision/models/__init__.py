"""Models of the integrated framework: spectrum attention net, trajectory decoder, planner.

* :mod:`intent_decision.models.networks`: :class:`ModelConfig`, :class:`SpectrumAttentionNet`,
  :class:`TrajectoryDecoder`, :class:`EgoAttentionNet`, :class:`IntentModel`,
  :func:`prediction_loss`;
* :mod:`intent_decision.models.checkpoint`: :func:`save_checkpoint`, :func:`load_checkpoint`,
  :class:`CheckpointMismatchError`;
* :mod:`intent_decision.models.agent`: :class:`IntentAgent` (a checkpoint at inference,
  run by the decision pipeline of :mod:`intent_decision.planning.pipeline`);
* :mod:`intent_decision.models.backends`: the :class:`InferenceBackend` protocol the agent
  runs the networks through, its ``numpy`` and ``torch`` implementations, ``BACKENDS``.
"""

from intent_decision.models.checkpoint import (
    Checkpoint,
    CheckpointMismatchError,
    load_checkpoint,
    save_checkpoint,
)
from intent_decision.models.networks import (
    EgoAttentionNet,
    IntentModel,
    ModelConfig,
    SpectrumAttentionNet,
    TrajectoryDecoder,
    prediction_loss,
)

__all__ = [
    "Checkpoint",
    "CheckpointMismatchError",
    "EgoAttentionNet",
    "IntentModel",
    "ModelConfig",
    "SpectrumAttentionNet",
    "TrajectoryDecoder",
    "load_checkpoint",
    "prediction_loss",
    "save_checkpoint",
]
