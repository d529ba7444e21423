"""Contracts: table/intentions/maneuver <-> messages round trips and one-line rejections."""

from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import Joy, PointField

from intent_decision.features.vehicle_table import empty_table
from intent_decision.ros import cdr, markers
from intent_decision.ros import contracts as c


def _table(n=8, present=5, seed=0):
    rng = np.random.default_rng(seed)
    t = empty_table(n)
    t[:present, 0] = 1.0
    t[:present, 1] = [0, *rng.choice(np.arange(1, 100), present - 1, replace=False)]
    t[:present, 2:6] = rng.normal(0, 30, (present, 4)).astype(np.float32)
    psi = rng.uniform(-np.pi, np.pi, present)
    t[:present, 6], t[:present, 7] = np.sin(psi), np.cos(psi)
    return t


def test_states_round_trip_is_bit_exact():
    t = _table()
    msg = c.table_to_states(t, 1_200_000_000, episode=3, step=7)
    sm = c.states_to_table(msg)
    assert (sm.stamp_ns, sm.episode, sm.step) == (1_200_000_000, 3, 7)
    assert sm.table.shape == (5, 8)
    np.testing.assert_array_equal(sm.padded(8), t)


def test_intentions_and_maneuver_round_trip():
    ids = np.array([4, 9, 2])
    vec = np.arange(3 * 6, dtype=np.float32).reshape(3, 6) / 7
    im = c.msg_to_intentions(c.intentions_to_msg(ids, vec, 5), dim=6)
    assert im.stamp_ns == 5
    np.testing.assert_array_equal(im.intentions, vec)
    table = empty_table(4)
    table[:3, 0] = 1
    table[:3, 1] = [0, 9, 4]
    m = im.for_table(table)
    np.testing.assert_array_equal(m[0], vec[1])
    np.testing.assert_array_equal(m[1], vec[0])
    assert not m[2:].any()
    empty = c.msg_to_intentions(c.intentions_to_msg([], np.zeros((0, 6)), 5), dim=6)
    assert empty.intentions.shape == (0, 6)
    for a in range(5):
        assert c.msg_to_maneuver(c.maneuver_to_msg(a, 77)) == (77, a)


def _bad(kind):
    msg = c.table_to_states(_table(), 10, 0, 0)
    if kind == "field_layout":
        msg.fields = [PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1)]
    elif kind == "non_finite":
        rec = np.frombuffer(bytes(msg.data), dtype=c.STATE_DTYPE).copy()
        rec["vx"][2] = np.nan
        msg.data = rec.tobytes()
    elif kind == "duplicate_ids":
        rec = np.frombuffer(bytes(msg.data), dtype=c.STATE_DTYPE).copy()
        rec["id"][2] = rec["id"][1]
        msg.data = rec.tobytes()
    elif kind == "zero_vehicles":
        msg.width, msg.row_step, msg.data = 0, 0, b""
    return msg


@pytest.mark.parametrize("kind", ["field_layout", "non_finite", "duplicate_ids", "zero_vehicles"])
def test_malformed_states_raise_one_line(kind):
    with pytest.raises(c.ContractError) as err:
        c.states_to_table(_bad(kind))
    assert err.value.reason == kind
    assert "\n" not in str(err.value)


def test_bad_maneuver_and_backwards_stamp():
    bad = Joy(buttons=[1, 1, 0, 0, 0])
    with pytest.raises(c.ContractError, match="exactly one"):
        c.msg_to_maneuver(bad)
    mono = c.StampMonotonicity()
    mono.check(5)
    with pytest.raises(c.ContractError) as err:
        mono.check(4)
    assert err.value.reason == "stamp_backwards"


def test_every_drop_reason_is_documented():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "msg_docs" / "diagnostics.md").read_text()
    for reason in c.DROP_REASONS:
        assert f"`{reason}`" in doc, reason
    assert "`shield_vetoes`" in doc and "`superseded`" in doc and "`svs_beyond_capacity`" in doc


def test_keep_nearest_svs_beyond_capacity():
    t = _table(n=12, present=13)
    t[:, 2] = [0.0, 90, 5, 80, 10, 70, 15, 60, 20, 50, 25, 40, 30]  # x; y random
    t[:, 3] = 0.0
    msg = c.states_to_table(c.table_to_states(t, 10, 0, 0))
    assert msg.beyond(8) == 4 and msg.beyond(12) == 0
    kept = msg.kept(8)
    assert kept.shape == (9, 8)
    np.testing.assert_array_equal(kept[0], msg.table[0])
    assert sorted(kept[1:, 2].tolist()) == [5, 10, 15, 20, 25, 30, 40, 50]
    assert kept[1:, 2].tolist() == [5, 10, 15, 20, 50, 25, 40, 30]  # message order kept
    assert msg.padded(8).shape == (9, 8)
    np.testing.assert_array_equal(msg.kept(12), msg.table)  # within capacity: unchanged


def test_sequence_gaps_per_publisher():
    from intent_decision.ros.diagnostics import SequenceGaps

    g = SequenceGaps()
    assert [g.see(s) for s in (1, 2, 3, 5, 6, 9)] == [0, 0, 0, 1, 0, 2]
    assert (g.missing, g.before_first) == (3, 0)
    g = SequenceGaps()  # two publishers interleaved, one restarted at 1, one first seen at 4
    for s in (1, 1, 2, 2, 3, 4, 3, 1, 2, 4, 5):
        g.see({"publication_sequence_number": s})
    assert (g.missing, g.before_first) == (0, 0)
    g.see({"publication_sequence_number": 8})
    assert g.missing == 2
    g = SequenceGaps()
    g.see(4)
    assert (g.missing, g.before_first) == (0, 3)
    assert g.see({"publication_sequence_number": None}) == 0  # RMW without numbers


def _serialized(msg) -> bytes:
    from rclpy.serialization import serialize_message

    return serialize_message(msg)


def _scribble_padding(raw: bytes, layout) -> bytes:
    """The same message with its padding bytes set to garbage (Fast CDR leaves them)."""
    out = bytearray(raw)
    for i in range(len(layout.mask)):
        if layout.mask[i] == 0 and not layout.width_at - 12 <= i < layout.width_at - 8:
            out[12 + i] = 0xAB
    return bytes(out)


@pytest.mark.parametrize("present", [1, 5, 9])
def test_serialized_fast_path_decodes_as_rclpy(present):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    msg = c.table_to_states(_table(present=present), 1_234_567_891, episode=3, step=7)
    raw = _scribble_padding(_serialized(msg), cdr._state_layout())
    assert cdr._state_layout().parse(raw) is not None  # the fast path, garbage padding and all
    a, b = c.states_to_table(msg), cdr.states_from_cdr(raw)
    assert (a.stamp_ns, a.episode, a.step) == (b.stamp_ns, b.episode, b.step)
    np.testing.assert_array_equal(a.table, b.table)
    ids, vec = np.array([4, 9, 2]), np.arange(48, dtype=np.float32).reshape(3, 16) / 7
    raw = cdr.intentions_cdr(ids, vec, 5)
    assert deserialize_message(raw, PointCloud2) == c.intentions_to_msg(ids, vec, 5)
    im = cdr.intentions_from_cdr(_scribble_padding(raw, cdr._intention_layout(16)), 16)
    assert im.stamp_ns == 5 and im.ids.tolist() == [4, 9, 2]
    np.testing.assert_array_equal(im.intentions, vec)
    empty = cdr.intentions_from_cdr(cdr.intentions_cdr([], np.zeros((0, 16)), 5), 16)
    assert empty.intentions.shape == (0, 16)


def test_serialized_maneuver_is_the_message():
    from rclpy.serialization import deserialize_message

    for a in range(5):
        assert deserialize_message(cdr.maneuver_cdr(a, 77), Joy) == c.maneuver_to_msg(a, 77)
    with pytest.raises(c.ContractError):
        cdr.maneuver_cdr(5, 77)


@pytest.mark.parametrize("kind", ["field_layout", "non_finite", "duplicate_ids", "zero_vehicles"])
def test_serialized_malformed_states_give_the_same_reason(kind):
    with pytest.raises(c.ContractError) as err:
        cdr.states_from_cdr(_serialized(_bad(kind)))
    assert err.value.reason == kind


def _padding(msg) -> set[int]:
    """Offsets of the padding bytes of a serialized PointCloud2 or Joy ``msg`` (plain CDR,
    aligned from the end of the 4-byte encapsulation header): any value on the wire."""
    pos, pad = 12, set()  # encapsulation + stamp

    def align(n: int) -> None:
        nonlocal pos
        k = (-(pos - 4)) % n
        pad.update(range(pos, pos + k))
        pos += k

    def string(text: str) -> None:
        nonlocal pos
        align(4)
        pos += 4 + len(text.encode()) + 1

    string(msg.header.frame_id)
    align(4)
    if isinstance(msg, Joy):
        return pad  # axes and buttons: 4-byte items from here on
    pos += 12  # height, width, len(fields)
    for f in msg.fields:
        string(f.name)
        align(4)
        pos += 5  # offset, datatype
        align(4)
        pos += 4  # count
    pos += 1  # is_bigendian
    align(4)
    return pad


def _assert_rclpy_bytes(raw: bytes, msg) -> None:
    """``raw`` is the rclpy serializer's bytes of ``msg``, byte for byte but the padding."""
    from rclpy.serialization import serialize_message

    want = serialize_message(msg)
    assert len(raw) == len(want)
    pad = _padding(msg)
    differ = [i for i in range(len(raw)) if raw[i] != want[i] and i not in pad]
    assert differ == [], differ


@pytest.mark.parametrize("frame", ["map", "m", "odom", "base_link", "utm_zone_32N"])
def test_serialized_fast_path_in_another_frame_matches_rclpy(frame):
    """The fast path's layouts follow the frame (its length moves the alignment): states
    parsed and intentions and maneuvers serialized in ``frame`` as rclpy does, and a
    message in another frame refused as ``frame_id`` by both paths."""
    msg = c.table_to_states(_table(present=5), 1_234_567_891, episode=3, step=7, frame_id=frame)
    assert msg.header.frame_id == frame
    raw = _scribble_padding(_serialized(msg), cdr._state_layout(frame))
    assert cdr._state_layout(frame).parse(raw) is not None  # the fast path, not rclpy's
    a, b = c.states_to_table(msg, frame), cdr.states_from_cdr(raw, frame)
    assert (b.stamp_ns, b.episode, b.step) == (1_234_567_891, 3, 7)
    assert (a.stamp_ns, a.episode, a.step) == (b.stamp_ns, b.episode, b.step)
    np.testing.assert_array_equal(a.table, b.table)
    in_world = _serialized(c.table_to_states(_table(), 10, 0, 0))
    for data, expected in ((raw, "world"), (in_world, frame)):  # the frame differs
        assert cdr._state_layout(expected).parse(data) is None
        with pytest.raises(c.ContractError) as err:
            cdr.states_from_cdr(data, expected)
        assert err.value.reason == "frame_id" and "\n" not in str(err.value)
        with pytest.raises(c.ContractError) as err:
            c.states_to_table(_deserialized(data), expected)
        assert err.value.reason == "frame_id"
    ids, vec = np.array([4, 9, 2]), np.arange(48, dtype=np.float32).reshape(3, 16) / 7
    for k in (ids, ids[:0]):
        raw = cdr.intentions_cdr(k, vec[: len(k)], 5, frame)
        _assert_rclpy_bytes(raw, c.intentions_to_msg(k, vec[: len(k)], 5, frame))
        im = cdr.intentions_from_cdr(
            _scribble_padding(raw, cdr._intention_layout(16, frame)), 16, frame
        )
        assert im.stamp_ns == 5 and im.ids.tolist() == k.tolist()
        np.testing.assert_array_equal(im.intentions, vec[: len(k)])
    assert (
        cdr._intention_layout(16, frame).parse(cdr.intentions_cdr(ids, vec, 5, frame)) is not None
    )
    assert cdr._intention_layout(16).parse(cdr.intentions_cdr(ids, vec, 5, frame)) is None
    for action in range(5):
        raw = cdr.maneuver_cdr(action, 77, frame)
        _assert_rclpy_bytes(raw, c.maneuver_to_msg(action, 77, frame))
        assert _deserialized(raw, Joy).header.frame_id == frame


def test_serialized_default_frame_is_world_byte_for_byte():
    ids, vec = np.array([4, 9, 2]), np.arange(48, dtype=np.float32).reshape(3, 16) / 7
    _assert_rclpy_bytes(cdr.intentions_cdr(ids, vec, 5), c.intentions_to_msg(ids, vec, 5))
    assert cdr.intentions_cdr(ids, vec, 5) == cdr.intentions_cdr(ids, vec, 5, "world")
    for action in range(5):
        _assert_rclpy_bytes(cdr.maneuver_cdr(action, 77), c.maneuver_to_msg(action, 77))
        assert c.maneuver_to_msg(action, 77).header.frame_id == "world"


def _deserialized(raw: bytes, msg_type=None):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    return deserialize_message(raw, msg_type or PointCloud2)


def _yaw(q) -> float:
    """Heading about z of a quaternion with x = y = 0."""
    assert q.x == 0.0 and q.y == 0.0
    return 2.0 * np.arctan2(q.z, q.w)


def test_markers_show_vehicles_trajectories_and_the_maneuver():
    from visualization_msgs.msg import Marker

    t = _table(present=4)
    ids = t[1:4, 1].astype(np.int64)
    traj = np.arange(3 * 5 * 2, dtype=np.float32).reshape(3, 5, 2)
    arr = markers.trajectories_to_markers(ids, traj, 123, vehicles=t)
    assert arr.markers[0].action == Marker.DELETEALL
    lines = [m for m in arr.markers[1:] if m.ns == "predicted"]
    cubes = [m for m in arr.markers[1:] if m.ns == "vehicles"]
    assert [m.id for m in lines] == list(ids) and len(lines[0].points) == 5
    assert [m.id for m in cubes] == list(t[:4, 1].astype(int))  # ego first, padding skipped
    for m, row in zip(cubes, t[:4], strict=True):
        assert m.type == Marker.CUBE and m.header.frame_id == c.WORLD_FRAME == "world"
        assert (m.pose.position.x, m.pose.position.y) == pytest.approx((row[2], row[3]))
        assert np.isclose(np.sin(_yaw(m.pose.orientation)), row[6], atol=1e-6)
        assert np.isclose(np.cos(_yaw(m.pose.orientation)), row[7], atol=1e-6)
        assert (m.scale.x, m.scale.y) == (5.0, 2.0)
    assert cubes[0].color != cubes[1].color == cubes[2].color  # ego in its own colour
    assert all(m.ns != "vehicles" for m in markers.trajectories_to_markers(ids, traj, 1).markers)
    for action, name in enumerate(("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")):
        m = markers.maneuver_marker(action, t, 456)
        assert (m.type, m.ns, m.text) == (Marker.TEXT_VIEW_FACING, "maneuver", name)
        assert (m.pose.position.x, m.pose.position.y) == pytest.approx((t[0, 2], t[0, 3]))
        assert m.pose.position.z > 0 and m.header.stamp == c.ns_to_stamp(456)
    with pytest.raises(c.ContractError, match="maneuver 5"):
        markers.maneuver_marker(5, t, 0)


def test_markers_are_stamped_with_the_frame_given():
    t = _table(present=4)
    ids, traj = t[1:4, 1].astype(np.int64), np.zeros((3, 5, 2), np.float32)
    arr = markers.trajectories_to_markers(ids, traj, 123, t, "map")
    assert len(arr.markers) == 1 + 3 + 4
    assert {m.header.frame_id for m in arr.markers} == {"map"}
    assert markers.maneuver_marker(1, t, 456, "map").header.frame_id == "map"
    assert {
        m.header.frame_id for m in markers.trajectories_to_markers(ids, traj, 1, t).markers
    } == {"world"}
