"""One ``.pt`` file per trained agent: weights, full config, normalisation, metadata.

Layout (a plain dict saved with :func:`torch.save`, loadable with ``weights_only=True``):

=====================  ============================================================
key                    content
=====================  ============================================================
``format``             ``"intent_decision/checkpoint-v1"``
``scenario``           scenario name the agent was trained on
``method``             ``"ours"`` or ``"ppo_ablation"``
``model_config``       :class:`~intent_decision.models.networks.ModelConfig` as a dict
                       (n_svs, spectral = H / STFT / normalisation, architecture,
                       use_intentions)
``state_matrix``       the :class:`~intent_decision.features.StateMatrixConfig` dict
                       (policy-input normalisation)
``inference``          ``{"torch_threads": 1, "decode_at_inference": False}``, and
                       optionally ``"backend"`` (``numpy`` when absent; see
                       :class:`~intent_decision.models.agent.IntentAgent`)
``state_dict``         :class:`~intent_decision.models.networks.IntentModel` weights
                       (predictor + decoder + actor + critic)
``training``           metadata: global_step, episodes, seed, train config, time...
``optimizers``         (optional) optimizer states, for ``train --resume``
=====================  ============================================================
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.models.networks import IntentModel, ModelConfig
from intent_decision.models.runtime import CheckpointMismatchError as CheckpointMismatchError
from intent_decision.models.runtime import check_fits

FORMAT = "intent_decision/checkpoint-v1"


@dataclass
class Checkpoint:
    """A loaded checkpoint: the model (eval mode) and everything saved with it."""

    model: IntentModel
    scenario: str
    method: str
    model_config: ModelConfig
    state_matrix: StateMatrixConfig
    inference: dict[str, Any] = field(default_factory=dict)
    training: dict[str, Any] = field(default_factory=dict)
    optimizers: dict[str, Any] | None = None
    path: Path | None = None


def save_checkpoint(
    path: str | Path,
    model: IntentModel,
    *,
    scenario: str,
    method: str,
    state_matrix: StateMatrixConfig,
    inference: dict[str, Any] | None = None,
    training: dict[str, Any] | None = None,
    optimizers: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically (temp file + rename) and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "scenario": str(scenario),
        "method": str(method),
        "model_config": model.config.to_dict(),
        "state_matrix": dataclasses.asdict(state_matrix),
        "inference": {"torch_threads": 1, "decode_at_inference": False, **(inference or {})},
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "training": dict(training or {}),
    }
    if optimizers is not None:
        payload["optimizers"] = optimizers
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return path


def load_checkpoint(path: str | Path, scenario: str | None = None) -> Checkpoint:
    """Load a checkpoint, checking it against ``scenario`` (if given).

    :raises FileNotFoundError: if ``path`` does not exist.
    :raises CheckpointMismatchError: not a checkpoint of this project, trained on another
        scenario, a scenario with a different number of SVs, or weights whose shapes do
        not match the saved config.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt file, pickle of another kind
        raise CheckpointMismatchError(f"{path}: not a readable checkpoint ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointMismatchError(f"{path}: not an intent_decision checkpoint ({FORMAT})")
    saved = data["scenario"]
    try:
        config = ModelConfig.from_dict(data["model_config"])
    except TypeError as exc:
        raise CheckpointMismatchError(f"{path}: unreadable model config ({exc})") from exc
    check_fits(path, saved, scenario, config)
    model = IntentModel(config)
    try:
        model.load_state_dict(data["state_dict"], strict=True)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        detail = first[1].strip() if len(first) > 1 else first[0]
        raise CheckpointMismatchError(f"{path}: weights do not match the config: {detail}") from exc
    model.eval()
    return Checkpoint(
        model=model,
        scenario=saved,
        method=data.get("method", "ours"),
        model_config=config,
        state_matrix=StateMatrixConfig(**data.get("state_matrix", {})),
        inference=dict(data.get("inference", {})),
        training=dict(data.get("training", {})),
        optimizers=data.get("optimizers"),
        path=path,
    )


def weights_crc32(model: IntentModel) -> str:
    """CRC-32 (8 hex digits) over a model's ``state_dict`` tensors, in key order: which
    weights a node runs (/diagnostics ``weights_crc32``, the reload answer)."""
    crc = 0
    for key, value in model.state_dict().items():
        crc = zlib.crc32(key.encode(), crc)
        crc = zlib.crc32(value.detach().cpu().contiguous().numpy().tobytes(), crc)
    return f"{crc:08x}"
