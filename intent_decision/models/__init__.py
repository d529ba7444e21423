"""Models of the integrated framework: spectrum attention net, trajectory decoder, planner.

* :mod:`intent_decision.models.networks`: :class:`ModelConfig`, :class:`SpectrumAttentionNet`,
  :class:`TrajectoryDecoder`, :class:`EgoAttentionNet`, :class:`IntentModel`,
  :func:`prediction_loss`;
* :mod:`intent_decision.models.checkpoint`: :func:`save_checkpoint`, :func:`load_checkpoint`,
  :class:`CheckpointMismatchError`;
* :mod:`intent_decision.models.agent`: :class:`IntentAgent` (a checkpoint at inference,
  run by the decision pipeline of :mod:`intent_decision.planning.pipeline`);
* :mod:`intent_decision.models.backends`: the :class:`InferenceBackend` protocol the agent
  runs the networks through, its ``numpy`` and ``torch`` implementations, ``BACKENDS``;
* :mod:`intent_decision.models.runtime`: the torch-free weight files of the inference
  runtime (the numpy engine's fused arrays with their configs and checksum).
"""

from importlib import import_module
from typing import Any

_EXPORTS = {
    "Checkpoint": "checkpoint",
    "CheckpointMismatchError": "runtime",
    "load_checkpoint": "checkpoint",
    "save_checkpoint": "checkpoint",
    "EgoAttentionNet": "networks",
    "IntentModel": "networks",
    "ModelConfig": "config",
    "SpectrumAttentionNet": "networks",
    "TrajectoryDecoder": "networks",
    "prediction_loss": "networks",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    """The names above, imported on first use: importing a torch-free module of this
    package (the numpy engine, the runtime weights, the config) does not import torch."""
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{_EXPORTS[name]}"), name)
