"""Message intake: a message decoded by a :mod:`contracts` decoder, or dropped and
counted (:func:`decoded`), and the ``vehicle_states`` check of the agent nodes (contract
and increasing stamps, :func:`accept_states`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from intent_decision.ros import cdr, contracts
from intent_decision.ros.diagnostics import DropCounter

T = TypeVar("T")


def accept_states(msg, monotonic, drops, frame_id: str = contracts.FRAME_ID):
    """Decode a ``vehicle_states`` message (or its serialized CDR bytes) in frame
    ``frame_id`` (the node's ``frame_id`` parameter), or drop and count it (``None``).

    Checks the contract (:func:`contracts.states_to_table`) and that stamps increase
    (``monotonic``); episode 0 step 0 starts a new run, so the stamp order restarts there.
    """
    try:
        if isinstance(msg, bytes | bytearray | memoryview):  # a raw subscription's CDR
            states = cdr.states_from_cdr(msg, frame_id)
        else:
            states = contracts.states_to_table(msg, frame_id)
        if states.episode == 0 and states.step == 0:
            monotonic.reset()
        monotonic.check(states.stamp_ns)
    except contracts.ContractError as exc:
        drops.drop(exc.reason, str(exc))
        return None
    return states


def decoded(drops: DropCounter, decode: Callable[..., T], msg, *args) -> T | None:
    """``decode(msg, *args)`` (a :mod:`contracts` decoder), or None after counting the drop
    (a :class:`contracts.ContractError`, under its ``reason``)."""
    try:
        return decode(msg, *args)
    except contracts.ContractError as exc:
        drops.drop(exc.reason, str(exc))
        return None
