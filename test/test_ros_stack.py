"""The key test: the 4-process closed loop over DDS gives the same metrics as ``evaluate``.

Also: bag write -> read -> replay round trip (outcomes, ADE/FDE, planner agreement), every
message published on the contract topics in the bag over three stacks (split and fused
layouts), a bag cut in half (tolerant mcap reader, uncompressed, zstd and lz4 chunks),
sqlite3 storage, the trainer learning from the stack's bag and the predictor/planner reloading its
checkpoint, and the bridge's deadline fallback. The planners over ROS (the shield, held
maneuvers, plan features) against ``evaluate``: test_ros_planning.py.
"""

from __future__ import annotations

import os
import shutil
import threading

import pytest
from ros_helpers import assert_bag_complete, wait_for

os.environ["ROS_DOMAIN_ID"] = "62"
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

from intent_decision.ros import bags, contracts
from intent_decision.ros.replay import analyse_bag
from intent_decision.ros.stack import make_untrained_checkpoint, run_stack

SCENARIO = "straight_road"
OVERRIDES = {"duration": 4.0}


def _stack(ckpt, bag, **kwargs) -> dict:
    """:func:`run_stack` of :data:`SCENARIO` with ``ckpt``, recording ``bag``: the nodes in
    processes, the bridge's :data:`OVERRIDES`, quiet, at most 150 s."""
    common = {"processes": True, "bridge_overrides": OVERRIDES, "quiet": True, "timeout_s": 150}
    return run_stack(scenario=SCENARIO, checkpoint=str(ckpt), bag=str(bag), **common, **kwargs)


@pytest.fixture(scope="module")
def closed_loop(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stack")
    ckpt = make_untrained_checkpoint(tmp / "ours.pt", SCENARIO, seed=0)
    out = _stack(ckpt, tmp / "bag", episodes=3, seed=0, domain_id=73)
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
    # the planner also answers the terminal state of each episode (ignored by the bridge),
    # and the stack waits for those last answers to reach the bag before shutting down
    assert rep["maneuvers"] == rep["states"]
    assert rep["agreement"]["compared"] == rep["states"]
    assert rep["agreement"]["agreement"] == 1.0
    pred = rep["prediction"]
    assert pred["samples"] > 0 and pred["ade_m"] >= 0.0 and 0.0 < pred["cv_ade_m"] < 5.0
    assert rep["counts"][contracts.TOPIC_INTENTIONS] == rep["states"]
    # /clock (msg_docs/clock.md): one period before the first state, then each state's stamp
    contents = bags.read_bag(out["bag"])
    clock = [
        bags.deserialize(r).clock for r in contents.records if r.topic == contracts.TOPIC_CLOCK
    ]
    clock_ns = [c.sec * 10**9 + c.nanosec for c in clock]
    stamps = sorted(
        contracts.states_to_table(bags.deserialize(r)).stamp_ns
        for r in contents.records
        if r.topic == contracts.TOPIC_STATES
    )
    assert clock_ns == [stamps[0] - 200_000_000, *stamps] and stamps[0] == 10**9


def test_every_published_message_is_in_the_bag_over_repeated_runs(closed_loop, tmp_path):
    """Three stacks (the module's, a split one and a fused one): per topic the bag holds
    exactly what was published, and the recorder counted nothing missing. The fused run
    also gives the in-process evaluate's episodes."""
    from intent_decision.evaluation.evaluate import evaluate

    out, ckpt, _ = closed_loop
    assert_bag_complete(out)
    for k, layout in enumerate(("split", "fused")):
        run = _stack(
            ckpt, tmp_path / f"bag_{layout}", episodes=2, seed=3, layout=layout, domain_id=74
        )
        assert run["layout"] == layout
        assert_bag_complete(run)
        if k == 1:
            rep = evaluate(SCENARIO, str(ckpt), episodes=2, seed=3, progress=False, **OVERRIDES)
            got = [(r["seed"], r["outcome"], r["steps"], r["return"]) for r in run["results"]]
            want = [(r["seed"], r["outcome"], r["steps"], r["return"]) for r in rep["episodes"]]
            assert got == want


def _cut_in_half(src, dst):
    shutil.copytree(src, dst)
    data = next(dst.glob("*.mcap"))
    raw = data.read_bytes()
    data.write_bytes(raw[: len(raw) // 2])
    return data


def test_truncated_bag_reports_and_evaluates_readable_part(closed_loop, tmp_path):
    import re

    out, _, _ = closed_loop
    full = bags.read_bag(out["bag"])
    _cut_in_half(out["bag"], tmp_path / "bag")
    half = bags.read_bag(tmp_path / "bag")
    msg = [p for p in half.problems if p.startswith("bag truncated after")]
    assert msg, half.problems
    n = int(re.match(r"bag truncated after (\d+) messages", msg[0]).group(1))
    assert 0 < n < len(full.records) and n == len(half.records)
    # what was read is exactly the first part of the recording (rosbags writes in order)
    key = [(r.topic, r.timestamp_ns, r.raw) for r in full.records]
    assert sorted(key[:n]) == sorted((r.topic, r.timestamp_ns, r.raw) for r in half.records)
    rep = analyse_bag(tmp_path / "bag", SCENARIO)
    assert 0 < rep["states"] < sum(r["steps"] + 1 for r in out["results"])
    assert rep["malformed"] == {}
    # without metadata.yaml (a recorder killed before close) the same messages are read
    (tmp_path / "bag" / "metadata.yaml").unlink()
    assert len(bags.read_bag(tmp_path / "bag").records) == n


def _events_bag(path, n: int, compression: str = "none"):
    from rclpy.serialization import serialize_message

    w = bags.BagWriter(path, compression=compression)
    for i in range(n):
        ev = {"event": "step", "episode": 0, "step": i, "stamp_ns": i, "action": 1}
        ev.update(reward=0.5, terminated=False, truncated=False)
        w.write(contracts.TOPIC_EPISODE_EVENTS, serialize_message(contracts.event_to_msg(ev)), i)
    w.close()
    return path


def test_truncated_zstd_and_lz4_chunks(tmp_path):
    """Compressed chunks (zstd: rosbags storage compression; lz4: re-encoded) cut in half."""
    import struct

    import lz4.frame

    for comp in ("zstd", "lz4"):
        src = _events_bag(tmp_path / f"{comp}_full", 4000, "zstd" if comp == "zstd" else "none")
        f = next(src.glob("*.mcap"))
        raw = f.read_bytes()
        off = 8 + 9 + struct.unpack_from("<Q", raw, 9)[0]  # the first chunk, after the header
        assert raw[off] == 0x06
        size = struct.unpack_from("<Q", raw, off + 1)[0]
        if comp == "lz4":  # rewrite the data section as one lz4 chunk (a valid mcap prefix)
            body = raw[off + 9 : off + 9 + size]
            t0, t1, usize, _crc, slen = struct.unpack_from("<QQQII", body)
            assert slen == 0  # rosbags: uncompressed chunk
            packed = lz4.frame.compress(body[28 + 4 + 8 :])
            chunk = struct.pack("<QQQI", t0, t1, usize, 0) + struct.pack("<I", 3) + b"lz4"
            chunk += struct.pack("<Q", len(packed)) + packed
            raw = raw[:off] + b"\x06" + struct.pack("<Q", len(chunk)) + chunk
            size = len(chunk)
        half = tmp_path / f"{comp}_half"
        shutil.copytree(src, half)
        next(half.glob("*.mcap")).write_bytes(raw[: off + 9 + size // 2])  # chunk cut in half
        got = bags.read_bag(tmp_path / f"{comp}_half")
        assert any(p.startswith("bag truncated after") for p in got.problems), got.problems
        assert 0 < len(got.records) < 4000, comp
        steps = [contracts.msg_to_event(bags.deserialize(r))["step"] for r in got.records]
        assert steps == list(range(len(steps)))  # a clean prefix, nothing garbled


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


def _diagnostics_probe(name: str):
    """A node of that name and what it hears on /diagnostics (``{status: {key: value}}``,
    the latest per status)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    probe = rclpy.create_node(name)
    diag: dict[str, dict[str, str]] = {}
    probe.create_subscription(
        DiagnosticArray,
        contracts.TOPIC_DIAGNOSTICS,
        lambda m: diag.update(contracts.diagnostics_counts(m)),
        contracts.QOS_DIAGNOSTICS,
    )
    return probe, diag


def test_trainer_updates_from_stack_bag_and_nodes_reload(closed_loop, tmp_path):
    """Trainer fed the stack's bag: one update when the batch is full, a new checkpoint,
    predictor and planner pointed at it and reloaded (new weights crc on /diagnostics)."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from intent_decision.models.checkpoint import load_checkpoint
    from intent_decision.ros.checkpoints import weights_checksum
    from intent_decision.ros.planner_node import PlannerNode
    from intent_decision.ros.predictor_node import PredictorNode
    from intent_decision.ros.trainer_node import TrainerNode

    out, ckpt, _ = closed_loop
    n_transitions = sum(r["steps"] for r in out["results"])
    batch = n_transitions - 10  # exactly one full batch in the bag
    os.environ["ROS_DOMAIN_ID"] = "65"
    rclpy.init()
    common = [Parameter("checkpoint", value=str(ckpt)), Parameter("scenario", value=SCENARIO)]
    pred = PredictorNode(parameter_overrides=common)
    plan = PlannerNode(parameter_overrides=common)
    trainer = TrainerNode(
        parameter_overrides=[
            *common,
            Parameter("bags", value=[out["bag"]]),
            Parameter("batch_steps", value=batch),
            Parameter("output_dir", value=str(tmp_path / "trainer")),
        ]
    )
    probe, diag = _diagnostics_probe("trainer_probe")

    def runs_weights(crc: str) -> bool:
        """Predictor and planner both report the weights ``crc`` on /diagnostics."""
        return all(
            diag.get(f"{n}: contracts", {}).get("weights_crc32") == crc
            for n in ("predictor", "planner")
        )

    ex = MultiThreadedExecutor(num_threads=3)
    nodes = (pred, plan, trainer, probe)
    for n in nodes:
        ex.add_node(n)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    try:
        for n in (pred, plan):
            n.trigger_configure()
            n.trigger_activate()
        crc0 = weights_checksum(load_checkpoint(ckpt, SCENARIO).model)
        assert wait_for(lambda: runs_weights(crc0), 15.0), diag
        readers = []  # the threads that read the bag
        ingest = trainer.ingest_bag
        trainer.ingest_bag = lambda path: (readers.append(threading.current_thread()), ingest(path))
        trainer.trigger_configure()
        trainer.trigger_activate()  # ingests the bag -> batch full -> update thread
        new = tmp_path / "trainer" / "update_0.pt"
        assert wait_for(lambda: trainer.drops.extra.get("reload/planner"), 120.0), diag
        assert trainer.bags_read.wait(60.0)  # read off the activate callback, in a thread
        assert readers and threading.current_thread() not in readers
        assert trainer.updates == 1 and new.is_file()
        assert len(trainer.transitions) == n_transitions - batch
        crc1 = weights_checksum(load_checkpoint(new, SCENARIO).model)
        assert crc1 != crc0
        for name, node in (("predictor", pred), ("planner", plan)):
            assert node.get_parameter("checkpoint").value == str(new)
            assert trainer.drops.extra[f"reload/{name}"] == (
                f"reloaded {new} (weights crc32 {crc1})"
            )
        assert wait_for(lambda: runs_weights(crc1), 15.0), diag
        assert weights_checksum(pred.agent.model) == weights_checksum(plan.agent.model) == crc1
        assert diag["trainer: contracts"]["last_checkpoint"] == str(new)
    finally:
        ex.shutdown(timeout_sec=2.0)
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()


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
        node.trigger_configure()
        node.trigger_activate()
        done = threading.Event()
        while not node.done.is_set():
            ex.spin_once(timeout_sec=0.05)
        done.set()
        assert len(node.results) == 1
        assert node.deadline_misses == node.results[0]["steps"] > 0
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
