"""Predictor and planner alone over real DDS, against a test node written from msg_docs.

Covers lifecycle transitions, the reload service, stamp pairing, every malformed input
(dropped + counted on /diagnostics + node alive), every documented counter present at 0
from the first report, a burst of 500 states (newest wins, the rest counted), a state
with 200 SVs (the nearest 8 kept, the rest counted), the fused decision_node, the
planner's fallback when the predictor is silent, its check made on a state's arrival
and used for that state's answer, and the RViz markers (vehicle cubes, trajectories, the
chosen maneuver's name).
"""

from __future__ import annotations

import os
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from ros_helpers import spin_in_background, wait_for

os.environ["ROS_DOMAIN_ID"] = "61"
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import MultiThreadedExecutor
from sensor_msgs.msg import Joy, PointCloud2, PointField
from std_srvs.srv import Trigger

from intent_decision.features.vehicle_table import empty_table
from intent_decision.ros import cdr, markers
from intent_decision.ros import contracts as c
from intent_decision.ros.stack import make_untrained_checkpoint

SCENARIO = "straight_road"


def _table(step: int, n_present: int = 4) -> np.ndarray:
    t = empty_table(8)
    t[:n_present, 0] = 1.0
    t[:n_present, 1] = np.arange(n_present)
    t[:n_present, 2] = 20.0 * np.arange(n_present) + 5.0 * step
    t[:n_present, 3] = 4.0 * (np.arange(n_present) % 3)
    t[:n_present, 4] = 25.0
    t[:n_present, 7] = 1.0
    return t


class Probe:
    """The test side: publishes states/intentions, collects everything the nodes send."""

    def __init__(self, node) -> None:
        self.node = node
        self.pub_states = node.create_publisher(PointCloud2, c.TOPIC_STATES, c.QOS_RELIABLE)
        self.pub_int = node.create_publisher(PointCloud2, c.TOPIC_INTENTIONS, c.QOS_RELIABLE)
        self.intentions: dict[int, object] = {}
        self.maneuvers: dict[int, int] = {}
        self.diag: dict[str, dict[str, str]] = {}
        self.first_diag: dict[str, dict[str, str]] = {}
        node.create_subscription(PointCloud2, c.TOPIC_INTENTIONS, self._on_int, c.QOS_RELIABLE)
        node.create_subscription(Joy, c.TOPIC_MANEUVER, self._on_man, c.QOS_COMMAND)
        node.create_subscription(
            DiagnosticArray, c.TOPIC_DIAGNOSTICS, self._on_diag, c.QOS_DIAGNOSTICS
        )

    def _on_int(self, msg):
        im = c.msg_to_intentions(msg)
        self.intentions[im.stamp_ns] = im

    def _on_man(self, msg):
        stamp, action = c.msg_to_maneuver(msg)
        self.maneuvers[stamp] = action

    def _on_diag(self, msg):
        counts = c.diagnostics_counts(msg)
        for name, values in counts.items():
            self.first_diag.setdefault(name, values)
        self.diag.update(counts)


@pytest.fixture(scope="module")
def ros(tmp_path_factory):
    ckpt = make_untrained_checkpoint(tmp_path_factory.mktemp("ck") / "a.pt", SCENARIO, seed=1)
    ckpt2 = make_untrained_checkpoint(tmp_path_factory.mktemp("ck") / "b.pt", SCENARIO, seed=2)
    os.environ["ROS_DOMAIN_ID"] = "61"  # set here too: all modules are imported first
    rclpy.init()
    from rclpy.parameter import Parameter

    from intent_decision.ros.planner_node import PlannerNode
    from intent_decision.ros.predictor_node import PredictorNode

    params = [Parameter("checkpoint", value=str(ckpt)), Parameter("scenario", value=SCENARIO)]
    predictor = PredictorNode(parameter_overrides=params)
    planner = PlannerNode(
        parameter_overrides=[*params, Parameter("intention_timeout_s", value=1.0)]
    )
    probe_node = rclpy.create_node("probe")
    probe = Probe(probe_node)
    executor = MultiThreadedExecutor(num_threads=4)
    for n in (predictor, planner, probe_node):
        executor.add_node(n)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    retired: list = []  # nodes a test took out of the executor: destroyed once it stops
    yield {
        "executor": executor,
        "predictor": predictor,
        "planner": planner,
        "probe": probe,
        "ckpt": ckpt,
        "ckpt2": ckpt2,
        "node": probe_node,
        "retired": retired,
    }
    executor.shutdown(timeout_sec=2.0)
    for n in (predictor, planner, probe_node, *retired):
        n.destroy_node()
    rclpy.try_shutdown()


def _retire(ros, node) -> None:
    """Deactivate ``node`` and take it out of the spinning executor. It is destroyed only
    after the executor stops: destroying a node the executor's wait set may still hold
    kills the executor's thread (``InvalidHandle``), and with it every later test."""
    if node._state_machine.current_state[1] == "active":
        node.trigger_deactivate()
    ros["executor"].remove_node(node)
    ros["retired"].append(node)


@contextmanager
def _listener(name: str):
    """A plain node of the test, spun in its own thread, for subscriptions a test makes
    and drops: its executor is stopped before the node (and so its subscriptions) is
    destroyed, never while a wait set holds them."""
    node = rclpy.create_node(name)
    stop = spin_in_background(node)
    try:
        yield node
    finally:
        stop(5.0)
        node.destroy_node()


class Stamps:
    ns = 1_000_000_000

    @classmethod
    def next(cls) -> int:
        cls.ns += 200_000_000
        return cls.ns


def test_lifecycle_and_inactive_nodes_ignore_states(ros):
    from lifecycle_msgs.msg import State

    pred, plan, probe = ros["predictor"], ros["planner"], ros["probe"]
    assert pred._state_machine.current_state[1] == "unconfigured"
    pred.trigger_configure()
    assert pred._state_machine.current_state[0] == State.PRIMARY_STATE_INACTIVE
    plan.trigger_configure()
    assert wait_for(lambda: probe.pub_states.get_subscription_count() >= 2)
    stamp = Stamps.next()
    probe.pub_states.publish(c.table_to_states(_table(0), stamp, 0, 0))
    time.sleep(0.5)
    assert stamp not in probe.intentions and stamp not in probe.maneuvers
    pred.trigger_activate()
    plan.trigger_activate()
    assert pred._state_machine.current_state[0] == State.PRIMARY_STATE_ACTIVE
    assert plan._state_machine.current_state[0] == State.PRIMARY_STATE_ACTIVE


def test_intentions_stamped_and_maneuver_paired(ros):
    probe, pred = ros["probe"], ros["predictor"]
    stamps = []
    for step in range(5):
        stamp = Stamps.next()
        stamps.append(stamp)
        probe.pub_states.publish(c.table_to_states(_table(step), stamp, 1, step))
        assert wait_for(lambda s=stamp: s in probe.maneuvers, 5.0)
    for s in stamps:
        im = probe.intentions[s]
        assert list(im.ids) == [1, 2, 3]
        assert im.intentions.shape == (3, pred.agent.intention_dim)
    assert ros["planner"].fallbacks == 0


def test_every_documented_counter_is_in_the_first_report_at_zero(ros):
    probe = ros["probe"]
    assert wait_for(
        lambda: all(f"{n}: contracts" in probe.first_diag for n in ("predictor", "planner")),
        10.0,
    ), probe.first_diag
    own = {
        "planner": ("fallbacks_without_intentions", "superseded", "svs_beyond_capacity"),
        "predictor": ("superseded", "svs_beyond_capacity"),
    }
    for name, extra in own.items():
        first = probe.first_diag[f"{name}: contracts"]
        assert first["dropped_total"] == "0", first
        for key in [f"dropped/{r}" for r in c.DROP_REASONS] + list(extra):
            assert first.get(key) == "0", (name, key, first)
        assert "checkpoint" in first and len(first["weights_crc32"]) == 8
        assert "shield_vetoes" not in first  # only with shield:=true


def test_burst_newest_state_wins_and_every_skipped_state_is_counted(ros):
    """500 states of one episode as fast as they can be published: the planner answers
    the newest and counts every other one as superseded (answered + superseded = 500);
    the predictor's intentions + its superseded = 500 too."""
    probe, plan, pred = ros["probe"], ros["planner"], ros["predictor"]
    n = 500
    sup0, psup0 = plan.superseded, pred.superseded
    stamps = [Stamps.next() for _ in range(n)]
    msgs = [c.table_to_states(_table(k), s, 40, k) for k, s in enumerate(stamps)]
    for msg in msgs:
        probe.pub_states.publish(msg)

    def settled():
        answered = sum(s in probe.maneuvers for s in stamps)
        predicted = sum(s in probe.intentions for s in stamps)
        return answered + plan.superseded - sup0 == n and predicted + pred.superseded - psup0 == n

    assert wait_for(settled, 60.0), (
        sum(s in probe.maneuvers for s in stamps),
        plan.superseded - sup0,
        sum(s in probe.intentions for s in stamps),
        pred.superseded - psup0,
    )
    assert stamps[-1] in probe.maneuvers  # the newest state is answered
    answered = sum(s in probe.maneuvers for s in stamps)
    assert answered <= n // 2  # stale states were skipped, not answered late
    assert wait_for(
        lambda: int(probe.diag["planner: contracts"]["superseded"]) == plan.superseded, 5.0
    )
    assert answered + plan.superseded - sup0 == n


def test_more_svs_than_capacity_keeps_the_nearest_and_counts_the_rest(ros):
    probe, plan, pred = ros["probe"], ros["planner"], ros["predictor"]
    rng = np.random.default_rng(3)
    k = 200
    t = np.zeros((1 + k, 8), np.float32)
    t[:, 0] = 1.0
    t[:, 1] = np.arange(1 + k)
    t[1:, 2] = rng.uniform(-400, 400, k)  # SVs in random order, not nearest first
    t[1:, 3] = rng.uniform(-8, 8, k)
    t[:, 4] = 25.0
    t[:, 7] = 1.0
    d = np.hypot(t[1:, 2] - t[0, 2], t[1:, 3] - t[0, 3])
    nearest = sorted(int(i) for i in t[1:, 1][np.argsort(d)[:8]])
    b_plan, b_pred = plan.svs_beyond, pred.svs_beyond
    stamp = Stamps.next()
    probe.pub_states.publish(c.table_to_states(t, stamp, 41, 0))
    assert wait_for(lambda: stamp in probe.maneuvers and stamp in probe.intentions, 10.0)
    im = probe.intentions[stamp]
    assert sorted(im.ids.tolist()) == nearest
    assert list(im.ids) == [i for i in t[1:, 1].astype(int) if i in nearest]  # message order
    assert plan.svs_beyond - b_plan == pred.svs_beyond - b_pred == k - 8
    for name in ("planner", "predictor"):
        assert wait_for(
            lambda n=name: int(probe.diag[f"{n}: contracts"]["svs_beyond_capacity"]) >= k - 8,
            5.0,
        )


def test_planner_event_driven_pairs_either_order_and_answers_terminal_state(ros):
    probe, plan, pred = ros["probe"], ros["planner"], ros["predictor"]
    # the usual order: state, then the predictor's intentions -> decided in that callback
    stamp = Stamps.next()
    probe.pub_states.publish(c.table_to_states(_table(0), stamp, 2, 0))
    assert wait_for(lambda: stamp in probe.maneuvers and stamp in probe.intentions, 5.0)
    assert plan._timer.is_canceled()  # the one-shot time-out is idle between decisions
    pred.trigger_deactivate()
    try:
        # intentions first (the real predictor's, re-stamped), state 0.2 s later
        early = Stamps.next()
        im = probe.intentions[stamp]
        probe.pub_int.publish(c.intentions_to_msg(im.ids, im.intentions, early))
        time.sleep(0.2)
        probe.pub_states.publish(c.table_to_states(_table(1), early, 2, 1))
        assert wait_for(lambda: early in probe.maneuvers, 0.25)  # well before the time-out
    finally:
        pred.trigger_activate()
    # an episode's terminal state followed at once by the next episode's first state:
    # both answered (only a newer state of the same episode supersedes a waiting one)
    n0 = plan.fallbacks
    last, first = Stamps.next(), Stamps.next()
    probe.pub_states.publish(c.table_to_states(_table(2), last, 2, 2))
    probe.pub_states.publish(c.table_to_states(_table(0), first, 3, 0))
    assert wait_for(lambda: last in probe.maneuvers and first in probe.maneuvers, 5.0)
    assert plan.fallbacks == n0
    assert wait_for(plan._timer.is_canceled, 1.0)


def _malformed(kind: str, stamp: int) -> PointCloud2:
    msg = c.table_to_states(_table(9), stamp, 1, 9)
    rec = np.frombuffer(bytes(msg.data), dtype=c.STATE_DTYPE).copy()
    if kind == "field_layout":
        msg.fields = [PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1)]
    elif kind == "non_finite":
        rec["x"][1] = np.inf
    elif kind == "duplicate_ids":
        rec["id"][2] = 1
    elif kind == "zero_vehicles":
        msg.width, msg.row_step, msg.data = 0, 0, b""
        return msg
    msg.data = rec.tobytes()
    return msg


def test_bad_inputs_dropped_counted_and_nodes_alive(ros):
    probe = ros["probe"]
    kinds = ["field_layout", "non_finite", "duplicate_ids", "zero_vehicles"]
    for kind in kinds:
        probe.pub_states.publish(_malformed(kind, Stamps.next()))
    good = Stamps.next()
    probe.pub_states.publish(c.table_to_states(_table(10), good, 1, 10))
    assert wait_for(lambda: good in probe.maneuvers, 5.0)
    back = good - 100_000_000  # stamp going backwards
    probe.pub_states.publish(c.table_to_states(_table(11), back, 1, 11))
    for name in ("predictor", "planner"):
        key = f"{name}: contracts"
        assert wait_for(
            lambda k=key: all(
                int(probe.diag.get(k, {}).get(f"dropped/{r}", 0)) >= 1
                for r in [*kinds, "stamp_backwards"]
            ),
            5.0,
        ), probe.diag.get(key)
    assert back not in probe.maneuvers and back not in probe.intentions
    alive = Stamps.next()
    probe.pub_states.publish(c.table_to_states(_table(12), alive, 1, 12))
    assert wait_for(lambda: alive in probe.maneuvers and alive in probe.intentions, 5.0)


def _remove_decision_node(ros, node) -> None:
    """Take a test's decision_node out of the executor; the split pair answers again."""
    if node is not None:
        _retire(ros, node)
    ros["predictor"].trigger_activate()
    ros["planner"].trigger_activate()


def test_fused_decision_node_answers_as_the_split_pair(ros):
    """decision_node (predictor + planner in one callback) gives the same intentions and
    maneuvers as predictor_node + planner_node on the same states, counts a burst, and
    reports its counters from the first report."""
    from rclpy.parameter import Parameter

    from intent_decision.ros.decision_node import DecisionNode

    probe, pred, plan = ros["probe"], ros["predictor"], ros["planner"]
    params = [
        Parameter("checkpoint", value=str(pred.checkpoint)),
        Parameter("scenario", value=SCENARIO),
    ]
    node = DecisionNode(parameter_overrides=params)
    ros["executor"].add_node(node)
    tables = [_table(k, n_present=3 + k % 3) for k in range(8)]

    def run(episode: int) -> list:
        stamps = []
        for k, t in enumerate(tables):
            stamp = Stamps.next()
            stamps.append(stamp)
            probe.pub_states.publish(c.table_to_states(t, stamp, episode, k))
            assert wait_for(lambda s=stamp: s in probe.maneuvers and s in probe.intentions, 10.0)
        return [(probe.maneuvers[s], probe.intentions[s]) for s in stamps]

    try:
        split = run(50)
        pred.trigger_deactivate()
        plan.trigger_deactivate()
        node.trigger_configure()
        node.trigger_activate()
        assert wait_for(lambda: "decision: contracts" in probe.first_diag, 10.0)
        first = probe.first_diag["decision: contracts"]
        for key in [f"dropped/{r}" for r in c.DROP_REASONS] + [
            "superseded",
            "svs_beyond_capacity",
        ]:
            assert first.get(key) == "0", (key, first)
        fused = run(51)
        assert [a for a, _ in fused] == [a for a, _ in split]
        for (_, f), (_, p) in zip(fused, split, strict=True):
            assert list(f.ids) == list(p.ids)
            np.testing.assert_array_equal(f.intentions, p.intentions)
        n, sup0 = 300, node.superseded
        stamps = [Stamps.next() for _ in range(n)]
        for k, stamp in enumerate(stamps):
            probe.pub_states.publish(c.table_to_states(_table(k), stamp, 52, k))
        assert wait_for(
            lambda: sum(s in probe.maneuvers for s in stamps) + node.superseded - sup0 == n,
            60.0,
        ), (sum(s in probe.maneuvers for s in stamps), node.superseded - sup0)
        assert stamps[-1] in probe.maneuvers
    finally:
        _remove_decision_node(ros, node)


def _bridge_run(ros, params: list) -> list[dict]:
    """One short lockstep episode of a sim_bridge_node with ``params`` (the nodes under
    test answer it): its end events."""
    from rclpy.parameter import Parameter

    from intent_decision.ros.sim_bridge_node import SimBridgeNode

    bridge = SimBridgeNode(
        parameter_overrides=[
            Parameter("episodes", value=1),
            Parameter("overrides", value='{"duration": 2.0}'),
            Parameter("wait_for_subscribers", value=1),
            Parameter("deadline_s", value=3.0),
            Parameter("autostart", value=False),
            *params,
        ]
    )
    ros["executor"].add_node(bridge)
    try:
        bridge.trigger_configure()
        bridge.trigger_activate()
        assert wait_for(bridge.done.is_set, 120.0), "the bridge's run did not end"
        return list(bridge.results)
    finally:
        _retire(ros, bridge)


@pytest.mark.parametrize("layout", ["split", "fused"])
def test_nodes_in_another_frame_answer_its_states_and_drop_world_ones(ros, layout):
    """Started with ``frame_id:=map``, predictor + planner (or decision_node) answer states
    in ``map`` with intentions, a maneuver and markers stamped ``map``, and drop states
    in ``world`` (counted as ``frame_id``)."""
    from rclpy.parameter import Parameter
    from visualization_msgs.msg import Marker, MarkerArray

    from intent_decision.ros.decision_node import DecisionNode
    from intent_decision.ros.planner_node import PlannerNode
    from intent_decision.ros.predictor_node import PredictorNode

    probe, pred, plan = ros["probe"], ros["predictor"], ros["planner"]
    params = [
        Parameter("checkpoint", value=str(ros["ckpt"])),
        Parameter("scenario", value=SCENARIO),
        Parameter("frame_id", value="map"),
    ]
    if layout == "fused":
        nodes = [DecisionNode(parameter_overrides=params)]
    else:  # beside the fixture's (inactive) pair of the same names
        nodes = [
            PredictorNode(parameter_overrides=params, namespace="in_map"),
            PlannerNode(parameter_overrides=params, namespace="in_map"),
        ]
    with _listener("frames") as node:  # dropped, with its subscriptions, at the end
        frames: dict[str, dict[int, str]] = {}

        def keep(topic: str, header_of):
            def on(msg) -> None:
                h = header_of(msg)
                frames.setdefault(topic, {})[c.stamp_to_ns(h.stamp)] = h.frame_id

            return on

        heads = {
            c.TOPIC_STATES: (PointCloud2, lambda m: m.header),
            c.TOPIC_INTENTIONS: (PointCloud2, lambda m: m.header),
            c.TOPIC_MANEUVER: (Joy, lambda m: m.header),
            c.TOPIC_TRAJECTORIES: (MarkerArray, lambda m: m.markers[0].header),
            c.TOPIC_MANEUVER_MARKER: (Marker, lambda m: m.header),
        }
        for topic, (ty, head) in heads.items():
            node.create_subscription(ty, topic, keep(topic, head), c.QOS_RELIABLE)
        pred.trigger_deactivate()
        plan.trigger_deactivate()
        try:
            for n in nodes:
                ros["executor"].add_node(n)
                n.trigger_configure()
                n.trigger_activate()
                assert n.frame_id == "map"
            assert wait_for(
                lambda: probe.pub_states.get_subscription_count() >= 2 + len(nodes), 20.0
            )
            shows = [
                getattr(n, pub)
                for n in nodes
                for pub in ("pub_markers", "pub_maneuver_marker")
                if hasattr(n, pub)
            ]
            assert wait_for(lambda: all(p.get_subscription_count() >= 1 for p in shows), 20.0)
            for k in range(3):
                in_world, in_map = Stamps.next(), Stamps.next()
                dropped = [n.drops.counts["frame_id"] for n in nodes]
                probe.pub_states.publish(c.table_to_states(_table(k), in_world, 80, 2 * k))
                probe.pub_states.publish(
                    c.table_to_states(_table(k), in_map, 80, 2 * k + 1, frame_id="map")
                )
                assert wait_for(
                    lambda s=in_map: all(s in frames.get(t, {}) for t in heads), 30.0
                ), {t: in_map in frames.get(t, {}) for t in heads}
                assert wait_for(
                    lambda s=in_map: s in probe.maneuvers and s in probe.intentions, 10.0
                )
                assert {t: frames[t][in_map] for t in heads} == dict.fromkeys(heads, "map")
                assert [n.drops.counts["frame_id"] for n in nodes] == [d + 1 for d in dropped]
                assert in_world not in probe.maneuvers and in_world not in probe.intentions
            assert all(n.fallbacks == 0 for n in nodes if hasattr(n, "fallbacks"))  # paired
            if layout == "fused":  # and on /diagnostics
                assert wait_for(
                    lambda: int(probe.diag["decision: contracts"]["dropped/frame_id"]) >= 3, 30.0
                ), probe.diag.get("decision: contracts")
                # the whole loop in map: the bridge's states answered in lockstep, no miss
                frames.clear()
                results = _bridge_run(ros, [Parameter("frame_id", value="map")])
                assert len(results) == 1 and results[0]["deadline_misses"] == 0, results
                assert set(frames[c.TOPIC_STATES].values()) == {"map"}
                answered = set(frames[c.TOPIC_MANEUVER])
                assert len(answered) >= results[0]["steps"] and set(
                    frames[c.TOPIC_MANEUVER].values()
                ) == {"map"}
        finally:
            for n in nodes:
                _retire(ros, n)
            pred.trigger_activate()
            plan.trigger_activate()
    stamp = Stamps.next()  # the fixture's pair, in world, answers again
    probe.pub_states.publish(c.table_to_states(_table(3), stamp, 81, 0))
    # (a loaded machine: the reactivated pair's first answer can take seconds)
    assert wait_for(lambda: stamp in probe.maneuvers and stamp in probe.intentions, 30.0)


def test_reload_swaps_weights_and_service_answers(ros):
    pred, node = ros["predictor"], ros["node"]
    before = {k: v.clone() for k, v in pred.agent.model.state_dict().items()}
    from rclpy.parameter import Parameter

    pred.set_parameters([Parameter("checkpoint", value=str(ros["ckpt2"]))])
    client = node.create_client(Trigger, "/predictor/reload")
    assert client.wait_for_service(timeout_sec=5.0)
    t0 = time.monotonic()
    future = client.call_async(Trigger.Request())
    assert wait_for(future.done, 10.0)
    assert future.result().success, future.result().message
    after = pred.agent.model.state_dict()
    assert any(not (before[k] == after[k]).all() for k in before)
    # the running backend computes with the new weights (its fused snapshot followed)
    from intent_decision.models.agent import IntentAgent

    fresh = IntentAgent.load(ros["ckpt2"], SCENARIO)
    hist = np.cumsum(np.random.default_rng(0).normal(1, 0.1, (8, 16, 6)), 1).astype(np.float32)
    mask = np.ones((8, 16), bool)
    assert pred.agent.backend == fresh.backend == "numpy"
    assert np.array_equal(
        pred.agent.predict_intentions(hist, mask), fresh.predict_intentions(hist, mask)
    )
    assert time.monotonic() - t0 < 5.0
    stamp = Stamps.next()
    ros["probe"].pub_states.publish(c.table_to_states(_table(13), stamp, 1, 13))
    assert wait_for(lambda: stamp in ros["probe"].maneuvers, 5.0)
    # a corrupt checkpoint: the answer says why, the weights running stay as they were
    corrupt = Path(str(ros["ckpt2"]) + ".corrupt.pt")
    corrupt.write_bytes(Path(ros["ckpt2"]).read_bytes()[:1000])
    crc = pred.agent.weights_crc32()
    pred.set_parameters([Parameter("checkpoint", value=str(corrupt))])
    future = client.call_async(Trigger.Request())
    assert wait_for(future.done, 10.0)
    assert not future.result().success and "not a readable checkpoint" in future.result().message
    assert pred.agent.weights_crc32() == crc
    pred.set_parameters([Parameter("checkpoint", value=str(ros["ckpt2"]))])
    stamp = Stamps.next()
    ros["probe"].pub_states.publish(c.table_to_states(_table(14), stamp, 1, 14))
    assert wait_for(lambda: stamp in ros["probe"].maneuvers, 5.0)


def test_planner_falls_back_when_predictor_silent(ros):
    pred, plan, probe = ros["predictor"], ros["planner"], ros["probe"]
    pred.trigger_deactivate()
    n0 = plan.fallbacks
    stamps = [Stamps.next() for _ in range(2)]
    for k, s in enumerate(stamps):
        t0 = time.monotonic()
        probe.pub_states.publish(c.table_to_states(_table(20 + k), s, 1, 20 + k))
        assert wait_for(lambda s=s: s in probe.maneuvers, 5.0)
        assert time.monotonic() - t0 < 2.0
        assert s not in probe.intentions
    assert plan.fallbacks == n0 + 2
    pred.trigger_activate()


def test_bad_backend_parameter_fails_configure_and_the_node_can_retry(ros):
    from lifecycle_msgs.msg import State
    from rclpy.parameter import Parameter

    from intent_decision.ros.planner_node import PlannerNode

    params = [
        Parameter("checkpoint", value=str(ros["ckpt2"])),
        Parameter("scenario", value=SCENARIO),
        Parameter("backend", value="onnx"),
    ]
    node = PlannerNode(parameter_overrides=params)
    try:
        node.trigger_configure()
        assert node._state_machine.current_state[0] == State.PRIMARY_STATE_UNCONFIGURED
        assert node.agent is None
        node.set_parameters([Parameter("backend", value="torch")])
        node.trigger_configure()
        assert node._state_machine.current_state[0] == State.PRIMARY_STATE_INACTIVE
        assert node.agent.backend == "torch"
    finally:
        node.destroy_node()


def _heading_table(step: int) -> np.ndarray:
    """:func:`_table` with a different heading per vehicle."""
    t = _table(step)
    psi = np.array([0.0, 0.3, -0.5, 2.0], dtype=np.float32)
    t[:4, 6], t[:4, 7] = np.sin(psi), np.cos(psi)
    return t


def _check_display(got: dict, stamp: int, table: np.ndarray, action: int) -> None:
    """The trajectories topic's vehicle cubes sit at the state's poses; the maneuver
    marker's text is the maneuver's name."""
    from visualization_msgs.msg import Marker

    from intent_decision.maneuvers import MANEUVERS

    arr, text = got["markers"][stamp], got["maneuver"][stamp]
    cubes = {m.id: m for m in arr.markers if m.ns == "vehicles"}
    assert sorted(cubes) == [0, 1, 2, 3]
    assert sorted(m.id for m in arr.markers if m.ns == "predicted") == [1, 2, 3]
    for row in table[:4]:
        m = cubes[int(row[1])]
        assert m.type == Marker.CUBE and m.header.frame_id == "world"
        assert (m.pose.position.x, m.pose.position.y) == pytest.approx((row[2], row[3]))
        q = m.pose.orientation
        psi = 2.0 * np.arctan2(q.z, q.w)
        assert (np.sin(psi), np.cos(psi)) == pytest.approx((row[6], row[7]), abs=1e-6)
    assert cubes[0].color != cubes[1].color
    assert text.type == Marker.TEXT_VIEW_FACING and text.ns == "maneuver"
    assert text.text == MANEUVERS[action]
    assert (text.pose.position.x, text.pose.position.y) == pytest.approx(tuple(table[0, 2:4]))


def test_rviz_markers_show_vehicles_and_the_chosen_maneuver(ros, monkeypatch):
    """With a subscriber, the predictor (decision_node) adds a cube per vehicle to the
    trajectories' MarkerArray and the planner (decision_node) publishes the maneuver's
    name as a text marker; without one, they publish neither."""
    from rclpy.parameter import Parameter
    from visualization_msgs.msg import Marker, MarkerArray

    from intent_decision.ros.decision_node import DecisionNode

    probe, pred, plan = ros["probe"], ros["predictor"], ros["planner"]
    got: dict[str, dict] = {"markers": {}, "maneuver": {}}
    with _listener("displays") as node:  # dropped, with its subscriptions, at the end
        node.create_subscription(
            MarkerArray,
            c.TOPIC_TRAJECTORIES,
            lambda m: got["markers"].__setitem__(c.stamp_to_ns(m.markers[0].header.stamp), m),
            c.QOS_RELIABLE,
        )
        node.create_subscription(
            Marker,
            c.TOPIC_MANEUVER_MARKER,
            lambda m: got["maneuver"].__setitem__(c.stamp_to_ns(m.header.stamp), m),
            c.QOS_RELIABLE,
        )
        decision = None

        def drive(episode: int) -> None:
            for k in range(3):
                stamp, table = Stamps.next(), _heading_table(k)
                probe.pub_states.publish(c.table_to_states(table, stamp, episode, k))
                assert wait_for(lambda s=stamp: s in got["markers"] and s in got["maneuver"], 20.0)
                assert wait_for(lambda s=stamp: s in probe.maneuvers, 10.0)
                _check_display(got, stamp, table, probe.maneuvers[stamp])

        try:
            assert wait_for(lambda: pred.pub_markers.get_subscription_count() >= 1, 20.0)
            assert wait_for(lambda: plan.pub_maneuver_marker.get_subscription_count() >= 1, 20.0)
            drive(70)
            pred.trigger_deactivate()
            plan.trigger_deactivate()
            decision = DecisionNode(
                parameter_overrides=[
                    Parameter("checkpoint", value=str(pred.checkpoint)),
                    Parameter("scenario", value=SCENARIO),
                ]
            )
            ros["executor"].add_node(decision)
            decision.trigger_configure()
            decision.trigger_activate()
            assert wait_for(lambda: decision.pub_markers.get_subscription_count() >= 1, 20.0)
            assert wait_for(
                lambda: decision.pub_maneuver_marker.get_subscription_count() >= 1, 20.0
            )
            drive(71)
        finally:
            _remove_decision_node(ros, decision)
    # nobody subscribes any more: the nodes answer and build no markers
    assert wait_for(lambda: pred.pub_markers.get_subscription_count() == 0, 20.0)
    assert wait_for(lambda: plan.pub_maneuver_marker.get_subscription_count() == 0, 20.0)
    built = []
    for name in ("trajectories_to_markers", "maneuver_marker", "vehicle_markers"):
        monkeypatch.setattr(markers, name, lambda *a, name=name: built.append(name))
    stamp = Stamps.next()
    probe.pub_states.publish(c.table_to_states(_heading_table(3), stamp, 72, 0))
    assert wait_for(lambda: stamp in probe.maneuvers and stamp in probe.intentions, 5.0)
    assert built == []


def _entities(node) -> tuple[int, ...]:
    """How many publishers, subscriptions, services, clients and timers ``node`` has."""
    return tuple(
        len(x)
        for x in (
            node._publishers,
            node._subscriptions,
            node._services,
            node._clients,
            node._timers,
        )
    )


@pytest.mark.parametrize("kind", ["predictor", "planner", "decision", "trainer"])
def test_cleanup_then_configure_reads_a_new_checkpoint_and_shutdown_releases(ros, kind):
    """on_configure reads every parameter (cleanup -> configure with another checkpoint
    runs the new weights), on_cleanup and on_shutdown release what configure made."""
    import importlib

    from lifecycle_msgs.msg import State
    from rclpy.parameter import Parameter

    from intent_decision.models.checkpoint import load_checkpoint
    from intent_decision.ros.checkpoints import weights_checksum

    module = importlib.import_module(f"intent_decision.ros.{kind}_node")
    cls = getattr(module, f"{kind.capitalize()}Node")
    ckpt, ckpt2 = str(ros["ckpt"]), str(ros["ckpt2"])
    node = cls(
        parameter_overrides=[
            Parameter("checkpoint", value=ckpt),
            Parameter("scenario", value=SCENARIO),
            *([Parameter("reload_nodes", value="")] if kind == "trainer" else []),
        ]
    )

    def crc() -> str:
        model = node.ckpt.model if kind == "trainer" else node.agent.model
        return weights_checksum(model)

    def crc_of(path: str) -> str:
        return weights_checksum(load_checkpoint(path, SCENARIO).model)

    try:
        bare = _entities(node)
        node.trigger_configure()
        assert node._state_machine.current_state[0] == State.PRIMARY_STATE_INACTIVE
        assert node.checkpoint == ckpt and crc() == crc_of(ckpt)
        made = _entities(node)
        assert made != bare and all(m >= b for m, b in zip(made, bare, strict=True))
        node.trigger_cleanup()
        assert node._state_machine.current_state[0] == State.PRIMARY_STATE_UNCONFIGURED
        assert _entities(node) == bare
        assert (node.ckpt if kind == "trainer" else node.agent) is None
        new = [Parameter("checkpoint", value=ckpt2)]
        if kind == "planner":
            new.append(Parameter("intention_timeout_s", value=0.25))
        if kind == "trainer":
            new.append(Parameter("batch_steps", value=7))
        node.set_parameters(new)
        node.trigger_configure()
        assert node.checkpoint == ckpt2 and crc() == crc_of(ckpt2) != crc_of(ckpt)
        if kind == "planner":
            assert node.intention_timeout_s == 0.25
            assert node._timer.timer_period_ns == 250_000_000
        if kind == "trainer":
            assert node.batch_steps == 7
        else:
            assert node.drops.extra["checkpoint"] == ckpt2
            assert node.drops.extra["weights_crc32"] == crc_of(ckpt2)
        assert _entities(node) == made
        node.trigger_activate()
        node.trigger_shutdown()  # from active
        assert node._state_machine.current_state[0] == State.PRIMARY_STATE_FINALIZED
        assert _entities(node) == bare
        assert (node.ckpt if kind == "trainer" else node.agent) is None
    finally:
        node.destroy_node()


def test_bridge_starts_its_run_at_activate_and_releases_at_cleanup(ros):
    """The bridge makes nothing in __init__, its publishers at configure, starts the run's
    thread at activate, stops it at deactivate and releases everything at cleanup."""
    from rclpy.parameter import Parameter

    from intent_decision.ros.sim_bridge_node import SimBridgeNode

    bridge = SimBridgeNode(
        parameter_overrides=[
            Parameter("wait_for_subscribers", value=100),  # waits: the run never steps
            Parameter("start_timeout_s", value=60.0),
        ]
    )
    try:
        bare = _entities(bridge)
        assert bridge._thread is None
        bridge.set_parameters([Parameter("mode", value="sometimes")])
        bridge.trigger_configure()
        assert bridge._state_machine.current_state[1] == "unconfigured"
        assert "mode must be one of" in bridge.error and _entities(bridge) == bare
        bridge.set_parameters([Parameter("mode", value="realtime")])
        bridge.trigger_configure()
        assert bridge._state_machine.current_state[1] == "inactive"
        assert bridge.mode == "realtime" and bridge._thread is None
        made = _entities(bridge)
        assert made != bare
        bridge.trigger_activate()
        thread = bridge._thread
        assert thread is not None and thread.is_alive() and not bridge.done.is_set()
        bridge.trigger_deactivate()
        assert not thread.is_alive() and bridge._thread is None and bridge.done.is_set()
        bridge.trigger_cleanup()
        assert _entities(bridge) == bare
    finally:
        bridge.destroy_node()


def test_planner_answers_each_state_with_its_own_check_and_futures(ros):
    """planner_node checks a state when it arrives; when an older state is answered after
    a newer one was checked (an episode's last state, whose intentions come after the
    next episode's first state), the policy and the shield still get the answered
    state's own check and decoded futures (a real node, its callbacks driven directly)."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from intent_decision.ros.planner_node import PlannerNode

    planner = PlannerNode(
        parameter_overrides=[
            Parameter("checkpoint", value="checkpoints/straight_road/ours_plan_seed1.pt"),
            Parameter("scenario", value=SCENARIO),
            Parameter("shield", value=True),
            Parameter("intention_timeout_s", value=30.0),
        ]
    )
    try:
        planner.trigger_configure()
        planner.trigger_activate()
        made: dict[int, object] = {}  # step -> the futures its check decoded
        given: list[tuple[int, object]] = []  # (step, futures) the shield was given
        pipeline = planner.pipeline
        observe, choose = pipeline.observe, pipeline.safety.choose
        answering: list[int] = []  # the step of the state being answered

        def spy_observe(table, episode, step, *args, **kwargs):
            obs = observe(table, episode, step, *args, **kwargs)
            made[step] = obs.futures
            return obs

        def spy_apply(obs, proposal, apply=pipeline.apply):
            answering.append(obs.step)
            return apply(obs, proposal)

        def spy_choose(table, futures, proposal):
            given.append((answering[-1], futures))
            return choose(table, futures, proposal)

        pipeline.observe, pipeline.apply, pipeline.safety.choose = (
            spy_observe,
            spy_apply,
            spy_choose,
        )
        dim = planner.agent.intention_dim
        states = [(Stamps.next(), 0, 7), (Stamps.next(), 1, 0)]  # episode 0's last, 1's first
        for seq, (stamp, episode, step) in enumerate(states, 1):
            msg = serialize_message(c.table_to_states(_table(step), stamp, episode, step))
            planner._on_states(msg, {"publication_sequence_number": seq})
        assert set(made) == {step for _, _, step in states} and given == []
        for stamp, _, _ in states:  # the intentions come in order, after both states
            ids = np.arange(1, 4)
            planner._on_intentions(cdr.intentions_cdr(ids, np.zeros((3, dim)), stamp))
        assert [step for step, _ in given] == [step for _, _, step in states]
        for step, futures in given:
            assert futures is made[step]
        assert made[7] is not made[0]
    finally:
        planner.destroy_node()


def test_planner_burst_checks_only_the_states_it_answers(ros):
    """In a burst (each state superseding the one before it) the planner makes no check
    for a state it never answers: only the first state, which superseded nothing, and
    the newest, when its intentions come (a real node, its callbacks driven directly)."""
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message

    from intent_decision.ros.planner_node import PlannerNode

    planner = PlannerNode(
        parameter_overrides=[
            Parameter("checkpoint", value="checkpoints/straight_road/ours_plan_seed1.pt"),
            Parameter("scenario", value=SCENARIO),
            Parameter("intention_timeout_s", value=30.0),
        ]
    )
    try:
        planner.trigger_configure()
        planner.trigger_activate()
        checked: list[int] = []  # the steps the pipeline observed (and checked)
        observe = planner.pipeline.observe

        def spy_observe(table, episode, step, *args, **kwargs):
            checked.append(step)
            return observe(table, episode, step, *args, **kwargs)

        planner.pipeline.observe = spy_observe
        stamps = [Stamps.next() for _ in range(20)]
        for step, stamp in enumerate(stamps):
            msg = serialize_message(c.table_to_states(_table(step), stamp, 0, step))
            planner._on_states(msg, {"publication_sequence_number": step + 1})
        assert checked == [0]
        assert planner.superseded == 19
        dim = planner.agent.intention_dim
        planner._on_intentions(cdr.intentions_cdr(np.arange(1, 4), np.zeros((3, dim)), stamps[-1]))
        assert checked == [0, 19]
        assert planner.decisions == 1
    finally:
        planner.destroy_node()
