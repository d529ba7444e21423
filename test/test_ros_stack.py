"""The key test: the 4-process closed loop over DDS gives the same metrics as ``evaluate``.

Also: bag write -> read -> replay round trip (outcomes, ADE/FDE, planner agreement), a
truncated bag, sqlite3 storage, and the bridge's deadline fallback.
"""

from __future__ import annotations

import os
import shutil
import threading

import pytest

os.environ["ROS_DOMAIN_ID"] = "62"
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from intent_decision.ros import bags, contracts
from intent_decision.ros.replay import analyse_bag
from intent_decision.ros.stack import make_untrained_checkpoint, run_stack

SCENARIO = "straight_road"
OVERRIDES = {"duration": 4.0}


@pytest.fixture(scope="module")
def closed_loop(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stack")
    ckpt = make_untrained_checkpoint(tmp / "ours.pt", SCENARIO, seed=0)
    out = run_stack(
        scenario=SCENARIO,
        checkpoint=str(ckpt),
        episodes=3,
        seed=0,
        bag=str(tmp / "bag"),
        processes=True,
        domain_id=62,
        bridge_overrides=OVERRIDES,
        quiet=True,
        timeout_s=150,
    )
    return out, ckpt, tmp


def test_closed_loop_matches_in_process_evaluate(closed_loop):
    from intent_decision.evaluation.evaluate import evaluate

    out, ckpt, _ = closed_loop
    rep = evaluate(SCENARIO, str(ckpt), episodes=3, seed=0, progress=False, **OVERRIDES)
    got = [(r["seed"], r["outcome"], r["steps"], r["time"], r["return"]) for r in out["results"]]
    want = [(r["seed"], r["outcome"], r["steps"], r["time"], r["return"]) for r in rep["episodes"]]
    assert got == want
    assert out["summary"] == rep["summary"]
    assert all(r["deadline_misses"] == 0 for r in out["results"])


def test_bag_replay_round_trip(closed_loop):
    out, ckpt, _ = closed_loop
    rep = analyse_bag(out["bag"], SCENARIO, str(ckpt), str(ckpt))
    assert rep["problems"] == [] and rep["unknown_topics"] == []
    assert rep["summary"] == out["summary"]
    steps = sum(r["steps"] for r in out["results"])
    assert rep["states"] == steps + len(out["results"])  # + one terminal state per episode
    # the planner also answers the terminal state of each episode (ignored by the bridge)
    assert rep["agreement"]["compared"] >= steps and rep["agreement"]["agreement"] == 1.0
    assert rep["prediction"]["samples"] > 0 and rep["prediction"]["ade_m"] >= 0.0
    assert rep["counts"][contracts.TOPIC_INTENTIONS] == rep["states"]


def test_truncated_bag_reports_and_evaluates_readable_part(closed_loop, tmp_path):
    out, _, _ = closed_loop
    bad = tmp_path / "bag"
    shutil.copytree(out["bag"], bad)
    data = next(bad.glob("*.mcap"))
    raw = data.read_bytes()
    data.write_bytes(raw[: len(raw) * 2 // 3])
    rep = analyse_bag(bad, SCENARIO)
    assert rep["problems"], "truncation must be reported"
    assert rep["states"] >= 0  # no crash (mcap without its summary: see report)


def test_sqlite3_bag_and_unknown_topic(tmp_path):
    from std_msgs.msg import String

    w = bags.BagWriter(tmp_path / "b", storage="sqlite3")
    from rclpy.serialization import serialize_message

    w.write(
        contracts.TOPIC_EPISODE_EVENTS,
        serialize_message(
            contracts.event_to_msg(
                {
                    "event": "end",
                    "episode": 0,
                    "seed": 5,
                    "outcome": "success",
                    "time": 30.0,
                    "return": 1.0,
                    "steps": 150,
                }
            )
        ),
        10,
    )
    w.add_topic("/other", "std_msgs/msg/String", contracts.QOS_RELIABLE)
    w.write("/other", serialize_message(String(data="x")), 11)
    w.close()
    meta = (tmp_path / "b" / "metadata.yaml").read_text()
    assert "version: 9" in meta and "offered_qos_profiles" in meta
    rep = analyse_bag(tmp_path / "b", SCENARIO)
    assert rep["unknown_topics"] == ["/other"]
    assert rep["episodes"][0]["outcome"] == "success"


def test_bridge_deadline_falls_back_to_idle():
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from intent_decision.ros.sim_bridge_node import SimBridgeNode

    os.environ["ROS_DOMAIN_ID"] = "64"
    rclpy.init()
    try:
        node = SimBridgeNode(
            parameter_overrides=[
                Parameter("episodes", value=1),
                Parameter("deadline_s", value=0.02),
                Parameter("wait_for_subscribers", value=0),
                Parameter("overrides", value='{"duration": 1.0}'),
            ]
        )
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        done = threading.Event()
        while not node.done.is_set():
            ex.spin_once(timeout_sec=0.05)
        done.set()
        assert len(node.results) == 1
        assert node.deadline_misses == node.results[0]["steps"] > 0
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
