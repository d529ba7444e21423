"""Topic contracts: the ONLY code that knows the message layouts (see ``msg_docs/``).

Every conversion between the core's arrays and ROS messages lives here (the serialized
fast path in :mod:`intent_decision.ros.cdr`, the RViz displays in
:mod:`intent_decision.ros.markers`), with validation
that raises :class:`ContractError` (a ``ValueError``) carrying a one-line reason. The
``reason`` attribute is a short key used to count drops per reason on ``/diagnostics``.

Checks that need history (a stamp going backwards) are made in the nodes with
:class:`StampMonotonicity`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from sensor_msgs.msg import Joy, PointCloud2, PointField
from std_msgs.msg import Header, String

from intent_decision.features.vehicle_table import (
    COS,
    ID,
    N_COLUMNS,
    PRESENCE,
    SIN,
    VX,
    VY,
    InvalidTableError,
    X,
    Y,
    empty_table,
    validate_table,
)
from intent_decision.maneuvers import MANEUVERS

# --------------------------------------------------------------------------- topics
NAMESPACE = "/intent_decision"
TOPIC_STATES = f"{NAMESPACE}/vehicle_states"
TOPIC_INTENTIONS = f"{NAMESPACE}/intentions"
TOPIC_MANEUVER = f"{NAMESPACE}/maneuver"
TOPIC_EPISODE_EVENTS = f"{NAMESPACE}/episode_events"
TOPIC_TRAJECTORIES = f"{NAMESPACE}/predicted_trajectories"
TOPIC_MANEUVER_MARKER = f"{NAMESPACE}/maneuver_marker"
TOPIC_FRAMES = f"{NAMESPACE}/frames"
TOPIC_CLOCK = "/clock"
TOPIC_DIAGNOSTICS = "/diagnostics"
WORLD_FRAME = "world"

#: The default frame of every table-like message: the states a node takes must carry its
#: ``frame_id`` parameter (this by default), and what it publishes is stamped with it.
FRAME_ID = WORLD_FRAME


# --------------------------------------------------------------------------- QoS
def _reliable_qos(
    depth: int, durability: DurabilityPolicy = DurabilityPolicy.VOLATILE
) -> QoSProfile:
    """A reliable profile keeping the last ``depth`` samples."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=durability,
    )


#: Lockstep / reliable streams: nothing may be lost, the bridge waits for every answer.
QOS_RELIABLE = _reliable_qos(50)
#: Real-time state streams where a lost sample is tolerable (rclpy's sensor-data profile).
QOS_SENSOR = qos_profile_sensor_data
#: Commands (maneuvers) are always reliable.
QOS_COMMAND = QOS_RELIABLE
#: Episode events: reliable and latched (transient local) so late joiners see the last ones.
QOS_EVENTS = _reliable_qos(100, DurabilityPolicy.TRANSIENT_LOCAL)
#: /clock as rclpy's time source subscribes to it (reliable keeps sim time exact).
QOS_CLOCK = _reliable_qos(10)
QOS_DIAGNOSTICS = _reliable_qos(10)

STREAM_QOS_CHOICES = ("reliable", "sensor_data")

#: Every reason a received message can be dropped for (``dropped/<reason>`` on /diagnostics,
#: each present from a node's first report, at 0). ``field_layout`` covers every problem of
#: a PointCloud2's layout: other fields, big-endian data, a ``point_step`` other than the
#: record size, ``width``/``row_step``/data size that disagree (truncated data).
DROP_REASONS = (
    "field_layout",
    "non_finite",
    "duplicate_ids",
    "zero_vehicles",
    "no_ego",
    "frame_id",
    "invalid_table",
    "episode_step",
    "stamp_backwards",
    "bad_maneuver",
    "bad_event",
)


def stream_qos(name: str) -> QoSProfile:
    """QoS of the state/intention streams: ``reliable`` (lockstep) or ``sensor_data``."""
    if name == "reliable":
        return QOS_RELIABLE
    if name == "sensor_data":
        return QOS_SENSOR
    raise ValueError(f"stream_qos must be one of {STREAM_QOS_CHOICES}, got {name!r}")


# --------------------------------------------------------------------------- errors
class ContractError(ValueError):
    """A message that does not follow its contract; ``reason`` is a short counting key."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


# --------------------------------------------------------------------------- time
def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class StampMonotonicity:
    """Per-stream check that stamps never go backwards (equal stamps are also refused)."""

    def __init__(self) -> None:
        self.last_ns: int | None = None

    def check(self, stamp_ns: int) -> None:
        if self.last_ns is not None and stamp_ns <= self.last_ns:
            raise ContractError(
                "stamp_backwards",
                f"stamp {stamp_ns} ns is not after the previous one ({self.last_ns} ns)",
            )
        self.last_ns = stamp_ns

    def reset(self) -> None:
        self.last_ns = None


# --------------------------------------------------------------------------- PointCloud2
_DTYPES = {
    PointField.UINT32: np.dtype("<u4"),
    PointField.FLOAT32: np.dtype("<f4"),
}


def _fields(spec: list[tuple[str, int, int]]) -> list[PointField]:
    out, offset = [], 0
    for name, datatype, count in spec:
        out.append(PointField(name=name, offset=offset, datatype=datatype, count=count))
        offset += _DTYPES[datatype].itemsize * count
    return out


def _struct_dtype(fields: list[PointField]) -> np.dtype:
    names, formats, offsets = [], [], []
    for f in fields:
        base = _DTYPES[f.datatype]
        names.append(f.name)
        formats.append(base if f.count == 1 else np.dtype((base, (f.count,))))
        offsets.append(f.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets})


def _layout(fields: list[PointField]) -> tuple[tuple[str, int, int, int], ...]:
    return tuple((f.name, int(f.offset), int(f.datatype), int(f.count)) for f in fields)


STATE_FIELDS: list[PointField] = _fields(
    [
        ("id", PointField.UINT32, 1),
        ("x", PointField.FLOAT32, 1),
        ("y", PointField.FLOAT32, 1),
        ("vx", PointField.FLOAT32, 1),
        ("vy", PointField.FLOAT32, 1),
        ("sin_psi", PointField.FLOAT32, 1),
        ("cos_psi", PointField.FLOAT32, 1),
        ("episode", PointField.UINT32, 1),
        ("step", PointField.UINT32, 1),
    ]
)
STATE_DTYPE = _struct_dtype(STATE_FIELDS)
_STATE_LAYOUT = _layout(STATE_FIELDS)
_KIN_FIELDS = (("x", X), ("y", Y), ("vx", VX), ("vy", VY), ("sin_psi", SIN), ("cos_psi", COS))


def intention_fields(dim: int) -> list[PointField]:
    return _fields([("id", PointField.UINT32, 1), ("intention", PointField.FLOAT32, int(dim))])


def _cloud(header: Header, fields: list[PointField], records: np.ndarray) -> PointCloud2:
    msg = PointCloud2()
    msg.header = header
    msg.height = 1
    msg.width = len(records)
    msg.fields = fields
    msg.is_bigendian = False
    msg.point_step = records.dtype.itemsize
    msg.row_step = msg.point_step * msg.width
    msg.is_dense = True
    msg.data = records.tobytes()
    return msg


def _records(msg: PointCloud2, fields: list[PointField], what: str) -> np.ndarray:
    got = _layout(msg.fields)
    want = _layout(fields)
    if got != want:
        names = ",".join(f"{n}@{o}:{t}x{c}" for n, o, t, c in got) or "none"
        raise ContractError("field_layout", f"{what}: wrong field layout ({names})")
    dtype = _struct_dtype(fields)
    if msg.is_bigendian:
        raise ContractError("field_layout", f"{what}: big-endian data is not supported")
    if msg.point_step != dtype.itemsize:
        raise ContractError(
            "field_layout", f"{what}: point_step {msg.point_step} != {dtype.itemsize}"
        )
    n = int(msg.width) * int(msg.height)
    if msg.row_step != msg.point_step * msg.width or len(msg.data) != n * dtype.itemsize:
        raise ContractError(
            "field_layout", f"{what}: data size {len(msg.data)} does not match {n} records"
        )
    if n == 0:
        raise ContractError("zero_vehicles", f"{what}: message holds zero vehicles")
    return np.frombuffer(bytes(msg.data), dtype=dtype, count=n)


# --------------------------------------------------------------------------- states
@dataclass(frozen=True)
class StateMessage:
    """A decoded ``/intent_decision/vehicle_states`` message."""

    stamp_ns: int
    episode: int
    step: int
    table: np.ndarray
    """Vehicle table ``(K, 8)`` of the K present vehicles (ego first), float32."""

    def kept(self, n_svs: int) -> np.ndarray:
        """The rows a model with capacity ``n_svs`` sees: ego and every SV when there are at
        most ``n_svs``, else ego and the ``n_svs`` SVs nearest to ego (distance in x, y; ties
        by message order), in message order."""
        return keep_nearest(self.table, n_svs)

    def beyond(self, n_svs: int) -> int:
        """SVs of this message left out by :meth:`kept` (0 within capacity)."""
        return max(0, len(self.table) - 1 - int(n_svs))

    def padded(self, n_svs: int) -> np.ndarray:
        """:meth:`kept` padded to ``1 + n_svs`` rows as the scenarios emit them."""
        return pad_table(self.kept(n_svs), n_svs)


def keep_nearest(table: np.ndarray, n_svs: int) -> np.ndarray:
    """Ego and at most ``n_svs`` SV rows of a present-rows table ``(K, 8)``: all of them
    within capacity (unchanged), else the ``n_svs`` nearest to ego, in their table order."""
    if len(table) - 1 <= n_svs:
        return table
    d2 = (table[1:, X] - table[0, X]) ** 2 + (table[1:, Y] - table[0, Y]) ** 2
    nearest = np.sort(np.argsort(d2, kind="stable")[: int(n_svs)]) + 1
    return np.concatenate([table[:1], table[nearest]])


def pad_table(table: np.ndarray, n_svs: int) -> np.ndarray:
    """Present rows first, then padding rows of :func:`empty_table`, ``1 + n_svs`` rows."""
    out = empty_table(n_svs)
    k = min(len(table), 1 + n_svs)
    out[:k] = table[:k]
    return out


def table_to_states(
    table: np.ndarray, stamp_ns: int, episode: int, step: int, frame_id: str = FRAME_ID
) -> PointCloud2:
    """Encode the present rows of a vehicle table ``(1+N, 8)`` (ego first)."""
    table = np.asarray(table, dtype=np.float32)
    try:
        validate_table(table)
    except InvalidTableError as exc:
        raise ContractError("invalid_table", f"vehicle table: {exc}") from exc
    present = table[table[:, PRESENCE] == 1.0]
    rec = np.zeros(len(present), dtype=STATE_DTYPE)
    rec["id"] = present[:, ID].astype(np.uint32)
    for name, col in _KIN_FIELDS:
        rec[name] = present[:, col]
    rec["episode"] = int(episode)
    rec["step"] = int(step)
    return _cloud(Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id), STATE_FIELDS, rec)


def states_to_table(msg: PointCloud2, frame_id: str = FRAME_ID) -> StateMessage:
    """Decode and validate a states message whose ``header.frame_id`` must be
    ``frame_id`` (raises :class:`ContractError`)."""
    rec = _records(msg, STATE_FIELDS, "vehicle_states")
    if msg.header.frame_id != frame_id:
        raise ContractError(
            "frame_id", f"vehicle_states: frame_id {msg.header.frame_id!r} != {frame_id!r}"
        )
    return _state_message(rec, stamp_to_ns(msg.header.stamp))


def _state_message(rec: np.ndarray, stamp_ns: int) -> StateMessage:
    """The checked :class:`StateMessage` of ``K >= 1`` state records."""
    table = np.zeros((len(rec), N_COLUMNS), dtype=np.float32)
    table[:, PRESENCE] = 1.0
    ids = rec["id"]
    table[:, ID] = ids
    for name, col in _KIN_FIELDS:
        table[:, col] = rec[name]
    if not np.isfinite(table).all():
        raise ContractError("non_finite", "vehicle_states: NaN or inf in a field")
    if len(ids) > 1 and len(np.unique(ids)) != len(ids):
        raise ContractError("duplicate_ids", "vehicle_states: duplicate vehicle ids")
    if ids[0] != 0:
        raise ContractError("no_ego", f"vehicle_states: first record has id {ids[0]}, not ego 0")
    if ids.max() >= 2**24:
        raise ContractError("invalid_table", "vehicle_states: id not exact in float32")
    ep, st = rec["episode"], rec["step"]
    if (ep != ep[0]).any() or (st != st[0]).any():
        raise ContractError("episode_step", "vehicle_states: episode/step differ between records")
    return StateMessage(stamp_ns, int(ep[0]), int(st[0]), table)


# --------------------------------------------------------------------------- intentions
@dataclass(frozen=True)
class IntentionMessage:
    stamp_ns: int
    ids: np.ndarray
    """Vehicle ids ``(K,)`` int64."""
    intentions: np.ndarray
    """Intention vectors ``(K, D)`` float32."""

    def for_table(self, table: np.ndarray) -> np.ndarray:
        """``(N, D)`` rows aligned with the SV rows 1..N of ``table`` (zeros where absent)."""
        n = table.shape[0] - 1
        out = np.zeros((n, self.intentions.shape[1]), dtype=np.float32)
        index = {int(i): k for k, i in enumerate(self.ids)}
        for row in range(1, table.shape[0]):
            if table[row, PRESENCE] == 1.0:
                k = index.get(int(table[row, ID]))
                if k is not None:
                    out[row - 1] = self.intentions[k]
        return out


def intention_records(ids, intentions) -> tuple[np.ndarray, np.ndarray]:
    """``(ids (K,), intentions (K, D) float32)`` to encode, checked (one place for the
    message and its serialized fast path). :raises ContractError: a bad shape."""
    intentions = np.asarray(intentions, dtype=np.float32)
    ids = np.asarray(ids).reshape(-1)
    if intentions.ndim != 2 or intentions.shape[0] != len(ids) or intentions.shape[1] < 1:
        raise ContractError("field_layout", f"intentions: bad shape {intentions.shape}")
    return ids, intentions


def intentions_to_msg(
    ids: np.ndarray, intentions: np.ndarray, stamp_ns: int, frame_id: str = FRAME_ID
) -> PointCloud2:
    """Encode ``(K, D)`` intentions of vehicles ``ids``; ``stamp_ns`` = the state's stamp."""
    ids, intentions = intention_records(ids, intentions)
    fields = intention_fields(intentions.shape[1])
    rec = np.zeros(len(ids), dtype=_struct_dtype(fields))
    rec["id"] = ids.astype(np.uint32)
    rec["intention"] = intentions
    return _cloud(Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id), fields, rec)


def msg_to_intentions(msg: PointCloud2, dim: int | None = None) -> IntentionMessage:
    """Decode an intentions message. ``dim`` is the expected D (None: take the message's).

    A message with zero records is valid here (a scene with no SVs) and decodes to K=0.
    """
    if dim is None:
        dims = [f.count for f in msg.fields if f.name == "intention"]
        dim = int(dims[0]) if dims else 1
    fields = intention_fields(dim)
    if msg.width * msg.height == 0 and _layout(msg.fields) == _layout(fields):
        return IntentionMessage(
            stamp_to_ns(msg.header.stamp),
            np.zeros(0, np.int64),
            np.zeros((0, dim), np.float32),
        )
    rec = _records(msg, fields, "intentions")
    vec = np.array(rec["intention"], dtype=np.float32).reshape(len(rec), dim)
    if not np.all(np.isfinite(vec)):
        raise ContractError("non_finite", "intentions: NaN or inf in a field")
    ids = rec["id"].astype(np.int64)
    if len(np.unique(ids)) != len(ids):
        raise ContractError("duplicate_ids", "intentions: duplicate vehicle ids")
    return IntentionMessage(stamp_to_ns(msg.header.stamp), ids, vec)


# --------------------------------------------------------------------------- maneuver
def maneuver_to_msg(action: int, stamp_ns: int, frame_id: str = FRAME_ID) -> Joy:
    """A maneuver answering the state stamped ``stamp_ns`` (in frame ``frame_id``):
    one-hot ``buttons`` of 5."""
    action = int(action)
    if not 0 <= action < len(MANEUVERS):
        raise ContractError("bad_maneuver", f"maneuver {action} not in 0..{len(MANEUVERS) - 1}")
    msg = Joy()
    msg.header = Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)
    buttons = [0] * len(MANEUVERS)
    buttons[action] = 1
    msg.buttons = buttons
    msg.axes = []
    return msg


def msg_to_maneuver(msg: Joy) -> tuple[int, int]:
    """``(stamp_ns, action)`` of a maneuver message (raises :class:`ContractError`)."""
    buttons = list(msg.buttons)
    if len(buttons) != len(MANEUVERS) or any(b not in (0, 1) for b in buttons):
        raise ContractError(
            "bad_maneuver", f"maneuver: buttons must be one-hot of 5, got {buttons}"
        )
    if sum(buttons) != 1:
        raise ContractError(
            "bad_maneuver", f"maneuver: exactly one button must be 1, got {buttons}"
        )
    return stamp_to_ns(msg.header.stamp), buttons.index(1)


# --------------------------------------------------------------------------- events
EVENT_KINDS = ("start", "step", "end")


def event_to_msg(event: dict) -> String:
    """An episode event (JSON object with at least ``event`` and ``episode``)."""
    if event.get("event") not in EVENT_KINDS or "episode" not in event:
        raise ContractError("bad_event", f"episode event needs event in {EVENT_KINDS} + episode")
    return String(data=json.dumps(event, sort_keys=True, allow_nan=False))


def msg_to_event(msg: String) -> dict:
    try:
        event = json.loads(msg.data)
    except json.JSONDecodeError as exc:
        raise ContractError("bad_event", f"episode event: invalid JSON ({exc.msg})") from exc
    if not isinstance(event, dict) or event.get("event") not in EVENT_KINDS:
        raise ContractError("bad_event", f"episode event: 'event' must be one of {EVENT_KINDS}")
    if not isinstance(event.get("episode"), int):
        raise ContractError("bad_event", "episode event: 'episode' must be an integer")
    return event


# --------------------------------------------------------------------------- diagnostics
def diagnostics_msg(
    node_name: str, stamp_ns: int, dropped: dict[str, int], extra: dict[str, object] | None = None
) -> DiagnosticArray:
    """One DiagnosticStatus ``<node>: contracts`` with ``dropped/<reason>`` counts."""
    status = DiagnosticStatus()
    status.name = f"{node_name}: contracts"
    status.hardware_id = "intent_decision"
    total = sum(dropped.values())
    status.level = DiagnosticStatus.OK if total == 0 else DiagnosticStatus.WARN
    status.message = "ok" if total == 0 else f"{total} messages dropped"
    values = [KeyValue(key="dropped_total", value=str(total))]
    values += [KeyValue(key=f"dropped/{k}", value=str(v)) for k, v in sorted(dropped.items())]
    for k, v in (extra or {}).items():
        values.append(KeyValue(key=str(k), value=str(v)))
    status.values = values
    arr = DiagnosticArray()
    arr.header = Header(stamp=ns_to_stamp(stamp_ns))
    arr.status = [status]
    return arr


def diagnostics_counts(msg: DiagnosticArray) -> dict[str, dict[str, str]]:
    """``{status name: {key: value}}`` of a diagnostics message (for tests/tools)."""
    return {s.name: {kv.key: kv.value for kv in s.values} for s in msg.status}
