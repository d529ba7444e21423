"""The serialized fast path of the contracts: vehicle_states / intentions decoded from,
and intentions / maneuvers encoded to, the CDR bytes rclpy would give or publish."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import PointCloud2, PointField

from intent_decision.maneuvers import MANEUVERS
from intent_decision.ros.contracts import (
    FRAME_ID,
    STATE_FIELDS,
    ContractError,
    IntentionMessage,
    StateMessage,
    _state_message,
    _struct_dtype,
    intention_fields,
    intention_records,
    msg_to_intentions,
    stamp_to_ns,
    states_to_table,
)

# The nodes take vehicle_states / intentions as serialized CDR (raw subscriptions) and
# publish maneuvers / intentions serialized: the same bytes rclpy would produce, without
# building rclpy message objects field by field (a PointCloud2 of 9 PointFields costs
# ~0.1 ms to deserialize and check that way). Anything the fast path does not recognise
# (another layout, frame, height, a malformed message) goes through rclpy's
# deserialization and the checks of :mod:`contracts`, so the reasons and messages are
# the same.
_CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: plain CDR, little-endian


class _CdrWriter:
    """Little-endian CDR with alignment relative to the end of the encapsulation header."""

    def __init__(self) -> None:
        self.buf = bytearray(_CDR_LE)
        self.padding: list[int] = []  # offsets of padding bytes (any value on the wire)

    def align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        self.padding += range(len(self.buf), len(self.buf) + pad)
        self.buf += b"\0" * pad

    def u32(self, value: int) -> None:
        self.align(4)
        self.buf += int(value).to_bytes(4, "little")

    def u8(self, value: int) -> None:
        self.buf.append(int(value))

    def string(self, text: str) -> None:
        data = text.encode() + b"\0"
        self.u32(len(data))
        self.buf += data

    def fields(self, fields: list[PointField]) -> None:
        self.u32(len(fields))
        for f in fields:
            self.string(f.name)
            self.u32(f.offset)
            self.u8(f.datatype)
            self.u32(f.count)


def _stamp_bytes(stamp_ns: int) -> bytes:
    stamp_ns = int(stamp_ns)
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return sec.to_bytes(4, "little", signed=True) + nsec.to_bytes(4, "little")


class _CloudLayout:
    """The serialized form of one PointCloud2 layout in frame ``frame_id`` (height 1)."""

    def __init__(self, fields: list[PointField], frame_id: str = FRAME_ID) -> None:
        self.fields = fields
        self.frame_id = frame_id
        self.dtype = _struct_dtype(fields)
        w = _CdrWriter()
        w.buf += b"\0" * 8  # stamp
        w.string(frame_id)
        w.u32(1)  # height
        self.width_at = len(w.buf)
        w.u32(0)  # width
        w.fields(fields)
        self.tail_at = len(w.buf)  # is_bigendian
        w.u8(0)
        # frame_id, height, fields and is_bigendian must be these bytes, compared where they
        # are data: the width varies, and padding bytes may hold anything (Fast CDR
        # leaves them uninitialised)
        prefix = np.frombuffer(bytes(w.buf[12:]), np.uint8)
        mask = np.full(len(prefix), 0xFF, np.uint8)
        mask[self.width_at - 12 : self.width_at - 8] = 0
        mask[[i - 12 for i in w.padding if i >= 12]] = 0
        self.mask, self.prefix = mask, prefix & mask
        self.head = bytes(w.buf[12 : self.width_at])  # frame_id + height (for serialize)
        self.fields_block = bytes(w.buf[self.width_at + 4 : self.tail_at])
        # point_step/row_step are aligned at 4 after the bool: where, from tail_at
        self.steps_at = self.tail_at + 1 + ((-(self.tail_at + 1 - 4)) % 4)

    def parse(self, raw) -> np.ndarray | None:
        """The records of a serialized message of this layout, or None (not this layout,
        or anything unusual: the caller then takes the slow path)."""
        if len(raw) < self.steps_at + 12 or raw[:4] != _CDR_LE:
            return None
        got = np.frombuffer(raw, np.uint8, len(self.prefix), 12)
        if not np.array_equal(got & self.mask, self.prefix):
            return None
        width_at = self.width_at
        width = int.from_bytes(raw[width_at : width_at + 4], "little")
        at = self.steps_at
        point_step = int.from_bytes(raw[at : at + 4], "little")
        row_step = int.from_bytes(raw[at + 4 : at + 8], "little")
        size = int.from_bytes(raw[at + 8 : at + 12], "little")
        n = self.dtype.itemsize * width
        if (
            width == 0
            or point_step != self.dtype.itemsize
            or row_step != n
            or size != n
            or len(raw) < at + 12 + n
        ):
            return None
        return np.frombuffer(raw, dtype=self.dtype, count=width, offset=at + 12)

    def serialize(self, records: np.ndarray, stamp_ns: int) -> bytes:
        width = len(records)
        n = self.dtype.itemsize * width
        out = bytearray(_CDR_LE)
        out += _stamp_bytes(stamp_ns)
        out += self.head
        out += width.to_bytes(4, "little")
        out += self.fields_block
        out += b"\0" * (self.steps_at - self.tail_at)  # is_bigendian false + padding
        out += self.dtype.itemsize.to_bytes(4, "little") + n.to_bytes(4, "little")
        out += n.to_bytes(4, "little")
        out += records.tobytes()
        out.append(1)  # is_dense
        return bytes(out)


# built once per frame (and intention size) a node uses: a node has one frame_id
@lru_cache(maxsize=16)
def _state_layout(frame_id: str = FRAME_ID) -> _CloudLayout:
    return _CloudLayout(STATE_FIELDS, frame_id)


@lru_cache(maxsize=64)
def _intention_layout(dim: int, frame_id: str = FRAME_ID) -> _CloudLayout:
    return _CloudLayout(intention_fields(dim), frame_id)


def _deserialize(raw, msg_type):
    from rclpy.serialization import deserialize_message

    return deserialize_message(bytes(raw), msg_type)


def states_from_cdr(raw, frame_id: str = FRAME_ID) -> StateMessage:
    """:func:`states_to_table` of a serialized vehicle_states message that must be in
    frame ``frame_id`` (the same checks, reasons and messages; raises
    :class:`ContractError`)."""
    rec = _state_layout(frame_id).parse(raw)
    if rec is None:
        return states_to_table(_deserialize(raw, PointCloud2), frame_id)
    return _state_message(rec, stamp_to_ns(Time(**_stamp_of(raw))))


def _stamp_of(raw) -> dict:
    return {
        "sec": int.from_bytes(raw[4:8], "little", signed=True),
        "nanosec": int.from_bytes(raw[8:12], "little"),
    }


def intentions_from_cdr(raw, dim: int, frame_id: str = FRAME_ID) -> IntentionMessage:
    """:func:`msg_to_intentions` of a serialized intentions message with D = ``dim`` (the
    fast path takes those in frame ``frame_id``, any other goes the slow path)."""
    layout = _intention_layout(int(dim), frame_id)
    rec = layout.parse(raw)
    if rec is None:
        return msg_to_intentions(_deserialize(raw, PointCloud2), dim)
    vec = np.array(rec["intention"], dtype=np.float32).reshape(len(rec), dim)
    if not np.isfinite(vec).all():
        raise ContractError("non_finite", "intentions: NaN or inf in a field")
    ids = rec["id"].astype(np.int64)
    if len(ids) > 1 and len(np.unique(ids)) != len(ids):
        raise ContractError("duplicate_ids", "intentions: duplicate vehicle ids")
    stamp = _stamp_of(raw)
    return IntentionMessage(stamp["sec"] * 1_000_000_000 + stamp["nanosec"], ids, vec)


def intentions_cdr(
    ids: np.ndarray, intentions: np.ndarray, stamp_ns: int, frame_id: str = FRAME_ID
) -> bytes:
    """:func:`intentions_to_msg`, serialized (the bytes rclpy would publish)."""
    ids, intentions = intention_records(ids, intentions)
    layout = _intention_layout(intentions.shape[1], frame_id)
    rec = np.zeros(len(ids), dtype=layout.dtype)
    rec["id"] = ids.astype(np.uint32)
    rec["intention"] = intentions
    return layout.serialize(rec, stamp_ns)


@lru_cache(maxsize=16)
def _maneuver_tails(frame_id: str = FRAME_ID) -> tuple[bytes, ...]:
    """What follows the stamp in a serialized maneuver in frame ``frame_id``, per action."""
    tails = []
    for action in range(len(MANEUVERS)):
        w = _CdrWriter()
        w.buf += b"\0" * 8  # stamp
        w.string(frame_id)
        w.u32(0)  # axes: float32[0]
        w.u32(len(MANEUVERS))
        for k in range(len(MANEUVERS)):
            w.u32(1 if k == action else 0)  # buttons: int32, one-hot
        tails.append(bytes(w.buf[12:]))
    return tuple(tails)


def maneuver_cdr(action: int, stamp_ns: int, frame_id: str = FRAME_ID) -> bytes:
    """:func:`maneuver_to_msg`, serialized (the bytes rclpy would publish)."""
    action = int(action)
    if not 0 <= action < len(MANEUVERS):
        raise ContractError("bad_maneuver", f"maneuver {action} not in 0..{len(MANEUVERS) - 1}")
    return _CDR_LE + _stamp_bytes(stamp_ns) + _maneuver_tails(frame_id)[action]
