"""Checkpoints of the agent nodes: the ``checkpoint`` parameter resolved (the shipped
weights of ``scenario`` when it is ''), the weights' checksum published on /diagnostics
and the in-place weight swap of ``~/reload``."""

from __future__ import annotations


def resolve_checkpoint(checkpoint: str, scenario: str, runtime: bool = True) -> str:
    """The ``checkpoint`` parameter, or the shipped default of ``scenario`` when it is '':
    with ``runtime`` its runtime weights (``.npz`` beside the ``.pt``, the same decisions
    without torch) where they ship, else (and for the trainer, which learns) the ``.pt``.

    :raises ValueError: when both are empty.
    """
    if checkpoint:
        return checkpoint
    if not scenario:
        raise ValueError("set the 'checkpoint' parameter (or 'scenario' for its shipped weights)")
    from intent_decision.resources import default_checkpoint

    path = default_checkpoint(scenario)
    weights = path.with_suffix(".npz")
    return str(weights if runtime and weights.is_file() else path)


def weights_checksum(model) -> str:
    """CRC32 (8 hex digits) over a model's ``state_dict`` tensors, in key order
    (:func:`~intent_decision.models.checkpoint.weights_crc32`).

    Published by predictor/planner on /diagnostics (``weights_crc32``) and in the reload
    answer, so a client can tell which weights a node is running.
    """
    from intent_decision.models.checkpoint import weights_crc32

    return weights_crc32(model)


def reload_agent(agent, path: str, lock) -> str:
    """Swap ``path``'s weights into ``agent``; returns the new weights checksum.

    The weights are read and checked *outside* ``lock`` (disk + unpickling is the slow
    part, :meth:`~intent_decision.models.agent.IntentAgent.read`); only the in-place swap
    holds it, so a reload blocks a running prediction/decision for well under a
    millisecond and vice versa.
    """
    loaded = agent.read(path)
    with lock:
        agent.apply(loaded, path)
        return agent.weights_crc32()
