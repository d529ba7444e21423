"""The CLI tools and the bridge's real-time mode over real DDS.

* ``intent-decision record OUT`` (a subprocess, stopped with Ctrl-C) writes what the
  contract topics carried into a complete bag, a fast burst of 1000 /clock messages
  included (keep-all queues), and reports nothing missing.
* ``intent-decision replay BAG --republish`` (a subprocess) republishes a bag's messages;
  they arrive at a subscriber with their recorded relative timing.
* sim_bridge ``mode: realtime`` steps at the policy frequency, applying the maneuver that
  answers the current state; with no planner it applies IDLE and counts each miss.
* Fault: in real time, the predictor process killed with SIGKILL mid-run: the planner
  falls back and counts, the bridge keeps stepping, and a restarted predictor is used
  again without restarting the planner.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from ros_helpers import spin_in_background, three_car_table, wait_for

os.environ["ROS_DOMAIN_ID"] = "66"
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Joy, PointCloud2
from std_msgs.msg import String

from intent_decision.maneuvers import IDLE
from intent_decision.ros import bags
from intent_decision.ros import contracts as c

DOMAIN = 66
CLI = str(Path(sys.executable).parent / "intent-decision")


def _env() -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return env


def _event(i: int) -> dict:
    return {
        "event": "step",
        "episode": 0,
        "step": i,
        "stamp_ns": 1_000_000_000 + i,
        "action": 1,
        "reward": 0.0,
        "terminated": False,
        "truncated": False,
    }


@pytest.fixture
def ros_node():
    os.environ["ROS_DOMAIN_ID"] = str(DOMAIN)
    rclpy.init()
    node = rclpy.create_node("tools_probe")
    stop_spinning = spin_in_background(node)
    yield node
    stop_spinning(2.0)
    node.destroy_node()
    rclpy.try_shutdown()


def test_record_cli_writes_complete_bag(ros_node, tmp_path):
    out = tmp_path / "rec"
    from rosgraph_msgs.msg import Clock

    pub_states = ros_node.create_publisher(PointCloud2, c.TOPIC_STATES, c.QOS_RELIABLE)
    pub_events = ros_node.create_publisher(String, c.TOPIC_EPISODE_EVENTS, c.QOS_EVENTS)
    pub_clock = ros_node.create_publisher(Clock, c.TOPIC_CLOCK, c.QOS_CLOCK)
    proc = subprocess.Popen(
        [CLI, "record", str(out)],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert wait_for(
            lambda: (
                pub_states.get_subscription_count() >= 1
                and pub_events.get_subscription_count() >= 1
            ),
            60.0,
        ), "recorder did not subscribe"
        time.sleep(0.3)
        for i in range(10):
            pub_states.publish(c.table_to_states(three_car_table(i), 1_000_000_000 + i, 0, i))
            pub_events.publish(c.event_to_msg(_event(i)))
            time.sleep(0.01)
        assert wait_for(lambda: pub_clock.get_subscription_count() >= 1, 30.0)
        for i in range(1000):  # far more than the publisher's depth of 10, back to back
            pub_clock.publish(Clock(clock=c.ns_to_stamp(1_000_000_000 + i)))
            if i % 10 == 9:
                time.sleep(0.001)
        time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGINT)  # Ctrl-C: the recorder closes the bag
        stdout, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, stdout
    assert f"wrote {out}" in stdout
    got = bags.read_bag(out)
    assert got.problems == [], got.problems  # metadata.yaml + mcap summary present
    by_topic: dict[str, list] = {}
    for r in got.records:
        by_topic.setdefault(r.topic, []).append(r)
    states = [c.states_to_table(bags.deserialize(r)) for r in by_topic[c.TOPIC_STATES]]
    assert [s.step for s in states] == list(range(10))
    np.testing.assert_array_equal(states[3].padded(8), three_car_table(3))
    events = [c.msg_to_event(bags.deserialize(r)) for r in by_topic[c.TOPIC_EPISODE_EVENTS]]
    assert events == [_event(i) for i in range(10)]
    clock = [c.stamp_to_ns(bags.deserialize(r).clock) for r in by_topic[c.TOPIC_CLOCK]]
    assert clock == [1_000_000_000 + i for i in range(1000)]
    assert "missing" not in stdout, stdout
    reports = [
        c.diagnostics_counts(bags.deserialize(r)).get("bag_recorder: recorder")
        for r in by_topic.get(c.TOPIC_DIAGNOSTICS, [])
    ]
    for report in filter(None, reports):  # its own 1 Hz status, every counter present
        assert all(report[f"missing/{t}"] == "0" for t in bags.CONTRACT_TOPICS), report
        assert all(f"recorded/{t}" in report for t in bags.CONTRACT_TOPICS), report


def test_replay_republish_keeps_relative_timing(ros_node, tmp_path):
    bag = tmp_path / "timed"
    w = bags.BagWriter(bag)
    t0 = 5_000_000_000
    offsets_ms = [0, 50, 100, 110, 120, 300, 310, 500, 700, 705, 900, 1000]
    for i, off in enumerate(offsets_ms):
        w.write(
            c.TOPIC_EPISODE_EVENTS, serialize_message(c.event_to_msg(_event(i))), t0 + off * 10**6
        )
    w.close()
    arrivals: dict[int, float] = {}

    def on_event(msg):
        arrivals[c.msg_to_event(msg)["step"]] = time.monotonic()

    ros_node.create_subscription(String, c.TOPIC_EPISODE_EVENTS, on_event, c.QOS_EVENTS)
    res = subprocess.run(
        [CLI, "replay", str(bag), "--republish"],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"republished {len(offsets_ms)} messages" in res.stdout
    assert wait_for(lambda: len(arrivals) == len(offsets_ms), 5.0), sorted(arrivals)
    got = np.array([arrivals[i] - arrivals[0] for i in range(len(offsets_ms))]) * 1e3
    want = np.array(offsets_ms, dtype=float)
    assert np.all(np.diff(got) >= -1.0), got  # order kept
    # each message after the first within 30 ms of its recorded offset (loaded 2-core CI
    # box), measured from the median lag: the first can wait for discovery, so neither
    # its arrival nor its lag is the reference
    lag = (got - want)[1:]
    assert np.max(np.abs(lag - np.median(lag))) < 30.0, (got, want)


class FakePlanner:
    """Answers each state with action ``step % 5`` after ``delay_s`` (wall time)."""

    def __init__(self, node, delay_s: float) -> None:
        self.delay_s = delay_s
        self.pub = node.create_publisher(Joy, c.TOPIC_MANEUVER, c.QOS_COMMAND)
        node.create_subscription(PointCloud2, c.TOPIC_STATES, self._on_states, c.QOS_RELIABLE)

    def _on_states(self, msg):
        sm = c.states_to_table(msg)
        threading.Timer(
            self.delay_s, lambda: self.pub.publish(c.maneuver_to_msg(sm.step % 5, sm.stamp_ns))
        ).start()


def _run_bridge(extra_params: list, node=None):
    from rclpy.parameter import Parameter

    from intent_decision.ros.sim_bridge_node import SimBridgeNode

    bridge = SimBridgeNode(
        parameter_overrides=[
            Parameter("episodes", value=1),
            Parameter("mode", value="realtime"),
            Parameter("overrides", value='{"duration": 1.6}'),
            *extra_params,
        ]
    )
    steps: list[tuple[float, dict]] = []
    bridge.create_subscription(
        String,
        c.TOPIC_EPISODE_EVENTS,
        lambda m: steps.append((time.monotonic(), c.msg_to_event(m))),
        c.QOS_EVENTS,
    )
    ex = SingleThreadedExecutor()
    ex.add_node(bridge)
    if node is not None:
        ex.add_node(node)
    assert bridge._thread is None  # the run starts at activate, not in __init__
    bridge.trigger_configure()
    bridge.trigger_activate()
    t_start = time.monotonic()
    while not bridge.done.is_set() and time.monotonic() - t_start < 60:
        ex.spin_once(timeout_sec=0.01)
    for _ in range(20):
        ex.spin_once(timeout_sec=0.01)
    bridge.destroy_node()
    return bridge, [(t, e) for t, e in steps if e["event"] == "step"]


def test_realtime_bridge_steps_at_policy_frequency_with_answers():
    from rclpy.parameter import Parameter

    os.environ["ROS_DOMAIN_ID"] = "67"
    rclpy.init()
    try:
        planner_node = rclpy.create_node("fake_planner")
        FakePlanner(planner_node, delay_s=0.03)
        bridge, steps = _run_bridge(
            [Parameter("wait_for_subscribers", value=1), Parameter("deadline_s", value=5.0)],
            planner_node,
        )
        planner_node.destroy_node()
    finally:
        rclpy.try_shutdown()
    n = bridge.results[0]["steps"]
    assert n == 8 and len(steps) == n  # 1.6 s at 5 Hz
    assert bridge.deadline_misses == 0
    assert [e["action"] for _, e in steps] == [k % 5 for k in range(n)]  # this state's answer
    gaps = np.diff([t for t, _ in steps])
    assert abs(float(np.median(gaps)) - 0.2) < 0.03, gaps  # policy frequency in wall time
    assert 0.2 * (n - 1) - 0.1 < steps[-1][0] - steps[0][0] < 0.2 * (n - 1) + 0.3


def test_realtime_bridge_without_planner_applies_idle_and_counts():
    from rclpy.parameter import Parameter

    os.environ["ROS_DOMAIN_ID"] = "67"
    rclpy.init()
    try:
        bridge, steps = _run_bridge([Parameter("wait_for_subscribers", value=0)])
    finally:
        rclpy.try_shutdown()
    n = bridge.results[0]["steps"]
    assert n == 8 and len(steps) == n
    assert all(e["action"] == IDLE for _, e in steps)
    assert bridge.deadline_misses == n == bridge.results[0]["deadline_misses"]
    gaps = np.diff([t for t, _ in steps])
    assert abs(float(np.median(gaps)) - 0.2) < 0.03, gaps  # waits one period, not deadline_s


FAULT_DOMAIN = 70


class _FaultRun:
    """Node processes on their own DDS domain and a probe of what they publish (the
    bridge's steps, maneuvers, intentions, /diagnostics), for the kill tests."""

    def __init__(self, tmp_path, domain: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        from intent_decision.resources import default_checkpoint

        self.tmp_path, self.domain = tmp_path, domain
        ckpt = str(default_checkpoint("straight_road"))
        self.agent = {"checkpoint": ckpt, "scenario": "straight_road", "use_sim_time": "true"}
        self.procs: list[subprocess.Popen] = []
        self.logs: list = []
        self.steps: list[float] = []
        self.intentions: list[float] = []
        self.maneuvers: list[float] = []
        self.diag: dict[str, dict[str, str]] = {}
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        rclpy.init()
        self.node = node = rclpy.create_node("fault_probe")
        node.create_subscription(
            String,
            c.TOPIC_EPISODE_EVENTS,
            lambda m: c.msg_to_event(m)["event"] == "step" and self.steps.append(time.monotonic()),
            c.QOS_EVENTS,
        )
        node.create_subscription(
            PointCloud2, c.TOPIC_INTENTIONS, lambda m: self.intentions.append(time.monotonic()), 10
        )
        node.create_subscription(
            Joy, c.TOPIC_MANEUVER, lambda m: self.maneuvers.append(time.monotonic()), c.QOS_COMMAND
        )
        node.create_subscription(
            DiagnosticArray,
            c.TOPIC_DIAGNOSTICS,
            lambda m: self.diag.update(c.diagnostics_counts(m)),
            c.QOS_DIAGNOSTICS,
        )
        self._stop_spinning = spin_in_background(node)

    def counter(self, status: str, key: str) -> int:
        return int(self.diag.get(status, {}).get(key, -1))

    def start(self, module: str, params: dict, log: str) -> subprocess.Popen:
        cmd = [sys.executable, "-m", f"intent_decision.ros.{module}", "--ros-args"]
        for name, value in params.items():
            cmd += ["-p", f"{name}:={value}"]
        self.logs.append(open(self.tmp_path / f"{log}.log", "w"))  # noqa: SIM115
        env = dict(_env(), ROS_DOMAIN_ID=str(self.domain))
        proc = subprocess.Popen(cmd, env=env, stdout=self.logs[-1], stderr=subprocess.STDOUT)
        self.procs.append(proc)
        return proc

    def start_bridge(self) -> subprocess.Popen:
        params = {
            "mode": "realtime",
            "episodes": 20,
            "wait_for_subscribers": 2,
            "overrides": "'{\"duration\": 40.0}'",
        }
        return self.start("sim_bridge_node", params, "bridge")

    def close(self) -> None:
        from intent_decision.ros.stack import stop_processes

        stop_processes(list(reversed(self.procs)))
        self._stop_spinning(5.0)
        self.node.destroy_node()
        rclpy.try_shutdown()
        for f in self.logs:
            f.close()


def test_predictor_killed_mid_run_planner_falls_back_and_uses_a_restarted_one(tmp_path):
    run = _FaultRun(tmp_path, FAULT_DOMAIN)
    steps, intentions = run.steps, run.intentions

    def fallbacks() -> int:
        return run.counter("planner: contracts", "fallbacks_without_intentions")

    try:
        pred = run.start("predictor_node", {**run.agent, "autostart": "true"}, "pred1")
        plan = run.start("planner_node", {**run.agent, "intention_timeout_s": 0.12}, "plan")
        assert wait_for(
            lambda: "predictor: contracts" in run.diag and "planner: contracts" in run.diag, 180.0
        ), "predictor/planner did not configure themselves (autostart)"
        bridge = run.start_bridge()
        assert wait_for(lambda: len(steps) >= 10 and len(intentions) >= 10, 120.0)
        assert wait_for(lambda: fallbacks() >= 0, 10.0)
        fb_before = fallbacks()
        pred.kill()  # SIGKILL mid-run
        pred.wait(timeout=10)
        n_kill = len(steps)
        assert wait_for(lambda: len(steps) >= n_kill + 15, 30.0), "bridge stopped stepping"
        assert wait_for(lambda: fallbacks() >= fb_before + 10, 30.0), run.diag
        # restart the predictor alone: the planner (never restarted) pairs its intentions
        n_int = len(intentions)
        run.start("predictor_node", {**run.agent, "autostart": "true"}, "pred2")
        assert wait_for(lambda: len(intentions) >= n_int + 10, 180.0), "no intentions again"
        time.sleep(1.5)  # one diagnostics period
        fb0, s0 = fallbacks(), len(steps)
        assert wait_for(lambda: len(steps) >= s0 + 20, 60.0), "bridge stopped stepping"
        time.sleep(1.5)
        fb1, s1 = fallbacks(), len(steps)
        assert fb1 - fb0 < (s1 - s0) / 2, (fb0, fb1, s0, s1)  # decided with intentions again
        assert plan.poll() is None and bridge.poll() is None  # neither was restarted
    finally:
        run.close()


def test_planner_killed_mid_run_bridge_counts_deadline_misses_and_a_restarted_one_answers(
    tmp_path,
):
    """The planner killed (SIGKILL) mid-run: the real-time bridge applies IDLE at every
    decision it misses, counts them (``deadline_misses``) and keeps stepping; a planner
    started again answers, and the misses stop."""
    run = _FaultRun(tmp_path, 72)
    steps, maneuvers = run.steps, run.maneuvers

    def misses() -> int:
        return run.counter("sim_bridge: contracts", "deadline_misses")

    try:
        run.start("predictor_node", {**run.agent, "autostart": "true"}, "pred")
        plan = run.start("planner_node", run.agent, "plan1")
        assert wait_for(lambda: "planner: contracts" in run.diag, 180.0), "no planner"
        bridge = run.start_bridge()
        assert wait_for(lambda: len(steps) >= 10 and len(maneuvers) >= 10, 120.0)
        assert wait_for(lambda: misses() >= 0, 10.0)
        m0 = misses()
        plan.kill()  # SIGKILL mid-run
        plan.wait(timeout=10)
        n_kill = len(steps)
        assert wait_for(lambda: len(steps) >= n_kill + 15, 30.0), "bridge stopped stepping"
        assert wait_for(lambda: misses() >= m0 + 10, 30.0), run.diag.get("sim_bridge: contracts")
        n_man = len(maneuvers)
        run.start("planner_node", run.agent, "plan2")
        assert wait_for(lambda: len(maneuvers) >= n_man + 10, 180.0), "no maneuvers again"
        time.sleep(1.5)  # one diagnostics period
        d0, s0 = misses(), len(steps)
        assert wait_for(lambda: len(steps) >= s0 + 20, 60.0), "bridge stopped stepping"
        time.sleep(1.5)
        d1, s1 = misses(), len(steps)
        assert d1 - d0 < (s1 - s0) / 2, (d0, d1, s0, s1)  # answered again
        assert bridge.poll() is None  # the run went on
    finally:
        run.close()


def test_replay_exits_2_on_a_missing_or_unreadable_bag(tmp_path):
    """A missing path and a bag with nothing readable are errors (status 2, one line on
    stderr); replay --help explains its arguments."""
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "junk_0.mcap").write_bytes(b"not an mcap file at all")
    for bag in (tmp_path / "missing", junk):
        res = subprocess.run(
            [CLI, "replay", str(bag)], env=_env(), capture_output=True, text=True, timeout=60
        )
        assert res.returncode == 2, res.stdout + res.stderr
        assert res.stderr.count("\n") == 1 and "error:" in res.stderr
    res = subprocess.run([CLI, "replay", "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0
    for arg in ("--checkpoint", "--policy", "--scenario", "--republish", "--rate", "--json"):
        assert arg in res.stdout
    assert "shield:CKPT" in res.stdout and "status 2" in res.stdout
