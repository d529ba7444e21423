"""What our learner's checkpoints hold beyond the model: :func:`save_learner_checkpoint`
writes the ``training`` metadata (counters, seeds, run config), and the resume state of
exact ``--resume`` travels packed in it (:func:`pack_state`, :func:`read_resume_state`).

Written by :class:`~intent_decision.learning.joint_ppo.JointPPO` (``final.pt``,
``checkpoints/*.pt``) and by the ROS trainer's update
(:func:`~intent_decision.learning.transitions.update_from_transitions`).
"""

from __future__ import annotations

import io
import pickle
import time
import warnings
from pathlib import Path
from typing import Any

import torch

from intent_decision.features.state_matrix import StateMatrixConfig
from intent_decision.learning.config import JointPPOConfig
from intent_decision.models.checkpoint import save_checkpoint
from intent_decision.models.networks import IntentModel

RESUME_STATE_VERSION = 1
"""Version of the ``training["resume_state"]`` layout
(:meth:`~intent_decision.learning.joint_ppo.JointPPO._training_state`)."""


def pack_state(state: Any) -> torch.Tensor:
    """``state`` pickled into a uint8 tensor: checkpoints stay loadable with
    ``torch.load(weights_only=True)`` (:func:`~intent_decision.models.checkpoint.load_checkpoint`),
    which reads it as an opaque tensor."""
    buf = io.BytesIO()
    pickle.dump(state, buf, protocol=pickle.HIGHEST_PROTOCOL)
    return torch.frombuffer(bytearray(buf.getvalue()), dtype=torch.uint8)


def unpack_state(packed: torch.Tensor) -> Any:
    """The object :func:`pack_state` packed (unpickled: read only checkpoints of your own
    runs, as ``--resume`` does)."""
    return pickle.loads(packed.numpy().tobytes())


def save_learner_checkpoint(
    path: Path,
    model: IntentModel,
    config: JointPPOConfig,
    state_matrix_config: StateMatrixConfig,
    *,
    global_step: int,
    n_updates: int,
    episodes: int,
    seeds_used: list[int],
    optimizers: dict[str, Any] | None = None,
    resume_state: torch.Tensor | None = None,
) -> Path:
    """Write a checkpoint of the learner: weights and ``training`` metadata (the counters,
    the run's seed and config, the time and torch's generator state), the ``optimizers``'
    state dicts if given, and ``resume_state`` (:func:`pack_state`) under
    ``training["resume_state"]`` if given."""
    training: dict[str, Any] = {
        "global_step": global_step,
        "n_updates": n_updates,
        "episodes": episodes,
        "seed": config.seed,
        "seeds_used": list(seeds_used),
        "config": config.to_dict(),
        "saved_at": time.time(),
        "torch_rng_state": torch.get_rng_state(),
    }
    if resume_state is not None:
        training["resume_state"] = resume_state
    return save_checkpoint(
        path,
        model,
        scenario=config.scenario,
        method=config.method,
        state_matrix=state_matrix_config,
        inference={"torch_threads": 1, "decode_at_inference": config.decode_at_inference},
        training=training,
        optimizers=optimizers,
    )


def read_resume_state(training: dict[str, Any], path: Path) -> dict[str, Any] | None:
    """The resume state of a checkpoint's ``training`` dict
    (:meth:`~intent_decision.learning.joint_ppo.JointPPO._training_state`).
    A checkpoint of an earlier version has only the torch generator's state, and so has
    one whose state this code cannot read (saved by other versions of the classes in it):
    the envs then start new episodes from their seed counts (a warning says so)."""
    fallback = {"torch_rng": training["torch_rng_state"]} if "torch_rng_state" in training else None
    if "resume_state" not in training:
        return fallback
    try:
        state = unpack_state(training["resume_state"])
    except Exception as exc:  # classes changed since: what pickle stored no longer fits
        warnings.warn(
            f"--resume: {path}: unreadable resume state ({exc}); new episodes start "
            "(the resume is not exact)",
            stacklevel=4,
        )
        return fallback
    if not isinstance(state, dict) or state.get("version") != RESUME_STATE_VERSION:
        warnings.warn(
            f"--resume: {path}: resume state of another version; new episodes start "
            "(the resume is not exact)",
            stacklevel=4,
        )
        return fallback
    return state
