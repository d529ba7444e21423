"""Faults over real DDS (localhost): a recorder killed with SIGKILL, a lossy and slow link.

* ``intent-decision record`` (a subprocess) killed with SIGKILL while states come: its bag
  holds every message up to its last flush (at least what its last report on
  /diagnostics had counted, as a clean prefix of what was published), ends with that
  report (what it missed: states an end event says were published but never reached
  it), is read by :func:`bags.read_bag` and ``intent-decision replay`` (problems, exit 0)
  and rewritten by ``python -m intent_decision.ros.bags recover`` into a bag rosbags
  opens. Without DDS: a writer killed after its flushes leaves exactly the flushed
  messages, mcap and sqlite3.
* ``stream_qos: sensor_data``, the real-time bridge's states remapped to a raw topic and
  fed to the predictor, planner and recorder through :class:`lossy_relay.LossyRelay`
  (20 % dropped, 10 % delayed within the period, 10 % delayed past newer states): every
  state without an answer in time is a ``deadline_misses`` of the bridge, the planner
  answers no dropped or stale state (those are ``dropped/stamp_backwards``), answers the
  others in stamp order, and the recorder's ``missing/vehicle_states`` equals what the
  relay dropped.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from lossy_relay import LossyRelay
from ros_helpers import spin_in_background, three_car_table, wait_for

os.environ["ROS_DOMAIN_ID"] = "90"
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rosbags.rosbag2 import Reader, ReaderError
from sensor_msgs.msg import Joy, PointCloud2
from std_msgs.msg import String

from intent_decision.maneuvers import IDLE
from intent_decision.ros import bags
from intent_decision.ros import contracts as c

KILL_DOMAIN = 90
LOSSY_DOMAIN = 91
CLI = str(Path(sys.executable).parent / "intent-decision")
STATES = c.TOPIC_STATES
RAW_STATES = "/lossy_link/vehicle_states"


def _env(domain: int) -> dict:
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")


def _step_event(episode: int, step: int, stamp: int) -> dict:
    return {
        "event": "step",
        "episode": episode,
        "step": step,
        "stamp_ns": stamp,
        "action": 1,
        "reward": 0.0,
        "terminated": False,
        "truncated": False,
    }


class _Probe:
    """A node of the test on its own DDS domain, spinning in a thread, with the latest
    /diagnostics values per status and every ``<name>: recorder`` report seen."""

    def __init__(self, domain: int, name: str) -> None:
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        rclpy.init()
        self.node = rclpy.create_node(name)
        self.diag: dict[str, dict[str, str]] = {}
        self.reports: list[tuple[float, dict[str, str]]] = []  # (when seen, values)
        self.node.create_subscription(
            DiagnosticArray, c.TOPIC_DIAGNOSTICS, self._on_diag, c.QOS_DIAGNOSTICS
        )
        self._stop = None

    def spin(self) -> None:
        self._stop = spin_in_background(self.node)

    def _on_diag(self, msg) -> None:
        counts = c.diagnostics_counts(msg)
        self.diag.update(counts)
        if "bag_recorder: recorder" in counts:
            self.reports.append((time.monotonic(), counts["bag_recorder: recorder"]))

    def value(self, status: str, key: str) -> int:
        return int(self.diag.get(status, {}).get(key, -1))

    def close(self) -> None:
        if self._stop is not None:
            self._stop(5.0)
        self.node.destroy_node()
        rclpy.try_shutdown()


# --------------------------------------------------------------------------- SIGKILL
def test_recorder_killed_leaves_a_readable_bag_that_says_what_it_missed(tmp_path):
    out = tmp_path / "killed"
    probe = _Probe(KILL_DOMAIN, "kill_probe")
    pub_states = probe.node.create_publisher(PointCloud2, STATES, c.QOS_RELIABLE)
    pub_events = probe.node.create_publisher(String, c.TOPIC_EPISODE_EVENTS, c.QOS_EVENTS)
    probe.spin()
    proc = subprocess.Popen(
        [CLI, "record", str(out)],
        env=_env(KILL_DOMAIN),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    published: list[int] = []  # stamps, in publication order
    period = 200_000_000
    stamp = 1_000_000_000

    def publish(episode: int, step: int) -> None:
        pub_states.publish(c.table_to_states(three_car_table(step), stamp, episode, step))
        published.append(stamp)

    try:
        assert wait_for(
            lambda: (
                pub_states.get_subscription_count() >= 1
                and pub_events.get_subscription_count() >= 1
                and probe.reports
            ),
            60.0,
        ), "the recorder did not start"
        time.sleep(0.3)
        # episode 0: 20 states, their step events and its end event, as the bridge
        # publishes them, but 3 states never reach the recorder's publisher (lost
        # upstream: no hole in any sequence number the recorder sees)
        lost_upstream = {5, 11, 17}
        for step in range(20):
            stamp += period
            if step not in lost_upstream:
                publish(0, step)
            if step < 19:
                pub_events.publish(c.event_to_msg(_step_event(0, step, stamp)))
            time.sleep(0.01)
        end = {"event": "end", "episode": 0, "seed": 0, "outcome": "timeout", "time": 4.0}
        pub_events.publish(c.event_to_msg({**end, "return": 0.0, "steps": 19, "stamp_ns": stamp}))
        assert wait_for(lambda: probe.reports[-1][1].get(f"missing/{STATES}") == "3", 5.0), (
            probe.reports[-1]
        )
        # episode 1 at 20 Hz; the recorder is killed while it comes
        t_kill = time.monotonic() + 2.2
        step = 0
        while time.monotonic() < t_kill:
            stamp += period
            publish(1, step)
            pub_events.publish(c.event_to_msg(_step_event(1, step, stamp)))
            step += 1
            time.sleep(0.05)
        proc.kill()  # SIGKILL: no drain, no close
        t_kill = time.monotonic()
        proc.wait(timeout=10)
        seen = [values for t, values in probe.reports if t < t_kill]
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)
        probe.close()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "metadata.yaml").exists()  # what only close() writes
    with pytest.raises((FileNotFoundError, ReaderError)):  # rosbags needs a closed bag
        Reader(out).open()

    got = bags.read_bag(out)
    states = [c.states_to_table(bags.deserialize(r)) for r in got.records if r.topic == STATES]
    stamps = [s.stamp_ns for s in states]
    # a clean prefix of what was published, holding all the last report seen had counted
    assert stamps == published[: len(stamps)]
    assert len(stamps) >= int(seen[-1][f"recorded/{STATES}"]) > 17
    lost_at_kill = len(published) - len(stamps)
    assert 0 <= lost_at_kill <= 20 * (bags.FLUSH_S + 0.6), (lost_at_kill, len(published))
    # the bag ends with its recorder's last report: what it had recorded and missed
    assert got.recorder["name"] == "bag_recorder"
    assert got.recorder["missing"] == {t: 3 if t == STATES else 0 for t in bags.CONTRACT_TOPICS}
    assert got.recorder["recorded"][STATES] >= int(seen[-1][f"recorded/{STATES}"])
    assert got.recorder["timestamp_ns"] >= max(
        r.timestamp_ns for r in got.records if r.topic == STATES
    ) - int(1.7e9)
    assert any(p.startswith("bag truncated after") for p in got.problems), got.problems
    assert f"recorder bag_recorder counted 3 messages missing from the bag: {STATES}=3" in (
        got.problems
    )
    assert any(p.startswith("the bag was not closed") for p in got.problems), got.problems
    print(
        f"killed recorder: {len(published)} states published, {len(stamps)} in the bag, "
        f"{lost_at_kill} lost with the recorder (flush_s {bags.FLUSH_S})"
    )

    rep = subprocess.run(
        [CLI, "replay", str(out), "--json"],
        env=_env(KILL_DOMAIN),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert rep.returncode == 0, rep.stdout + rep.stderr
    report = json.loads(rep.stdout)
    assert report["counts"][STATES] == report["states"] == len(stamps)
    assert report["problems"] == got.problems

    fixed = tmp_path / "recovered"
    res = subprocess.run(
        [sys.executable, "-m", "intent_decision.ros.bags", "recover", str(out), str(fixed)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"wrote {fixed}: {len(got.records)} messages" in res.stdout
    reader = Reader(fixed)  # rosbags opens the rewritten bag
    reader.open()
    try:
        assert sum(conn.msgcount for conn in reader.connections) == len(got.records)
    finally:
        reader.close()
    again = bags.read_bag(fixed)
    assert [(r.topic, r.timestamp_ns, r.raw) for r in again.records] == [
        (r.topic, r.timestamp_ns, r.raw) for r in got.records
    ]
    # still says what its recorder missed; no longer truncated
    assert again.problems == [
        f"recorder bag_recorder counted 3 messages missing from the bag: {STATES}=3"
    ]


_KILLED_WRITER = """
import os, signal, sys, time
from rclpy.serialization import serialize_message
from intent_decision.ros import bags, contracts as c
w = bags.BagWriter(sys.argv[1], storage=sys.argv[2], flush_s=0.1)
for i in range(65):
    if i == 60:
        w.flush_s = None  # the last 5 are never flushed, however slow the machine
    ev = {"event": "step", "episode": 0, "step": i}
    w.write(c.TOPIC_EPISODE_EVENTS, serialize_message(c.event_to_msg(ev)), 1_000 + i)
    time.sleep(0.005)
print(w.flushes, w.flushed, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_killed_writer_leaves_exactly_what_it_flushed(tmp_path, storage):
    bag = tmp_path / storage
    res = subprocess.run(
        [sys.executable, "-c", _KILLED_WRITER, str(bag), storage],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == -signal.SIGKILL, res.stderr
    flushes, flushed = map(int, res.stdout.split())
    assert flushes >= 2 and 0 < flushed <= 60, res.stdout
    got = bags.read_bag(bag)
    steps = [c.msg_to_event(bags.deserialize(r))["step"] for r in got.records]
    assert steps == list(range(flushed))  # everything up to the last flush, nothing after
    assert got.problems, got.problems  # not closed: said so


# --------------------------------------------------------------------------- lossy link
def _start(module: str, params: dict, tmp_path, log: str, remap: str = "") -> subprocess.Popen:
    cmd = [sys.executable, "-m", f"intent_decision.ros.{module}", "--ros-args"]
    for name, value in params.items():
        cmd += ["-p", f"{name}:={value}"]
    if remap:
        cmd += ["-r", remap]
    with open(tmp_path / f"{log}.log", "w") as f:
        return subprocess.Popen(cmd, env=_env(LOSSY_DOMAIN), stdout=f, stderr=subprocess.STDOUT)


def _logs(tmp_path) -> str:
    """The last lines of the node logs of ``tmp_path`` (for a failure's message)."""
    return "\n".join(
        f"{f.name}: " + " | ".join(f.read_text().splitlines()[-4:])
        for f in sorted(tmp_path.glob("*.log"))
    )


def test_lossy_slow_link_every_loss_is_counted_and_no_stale_state_is_decided(tmp_path):
    from intent_decision.ros.stack import stop_processes

    bag = tmp_path / "lossy"
    probe = _Probe(LOSSY_DOMAIN, "lossy_probe")
    node = probe.node
    relay = LossyRelay(
        node, RAW_STATES, STATES, c.QOS_SENSOR, short_s=0.05, long_s=0.45, connect=False
    )
    maneuvers: list[tuple[int, float]] = []  # (stamp, when it came), in arrival order
    events: list[dict] = []
    node.create_subscription(
        Joy,
        c.TOPIC_MANEUVER,
        lambda m: maneuvers.append((c.msg_to_maneuver(m)[0], time.monotonic())),
        c.QOS_COMMAND,
    )
    node.create_subscription(
        String, c.TOPIC_EPISODE_EVENTS, lambda m: events.append(c.msg_to_event(m)), c.QOS_EVENTS
    )
    probe.spin()
    agent = {"scenario": "straight_road", "stream_qos": "sensor_data"}
    procs: list[subprocess.Popen] = []
    recorder = subprocess.Popen(
        [CLI, "record", str(bag), "--stream-qos", "sensor_data"],
        env=_env(LOSSY_DOMAIN),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        procs.append(_start("predictor_node", {**agent, "autostart": "true"}, tmp_path, "pred"))
        procs.append(_start("planner_node", agent, tmp_path, "plan"))
        bridge = _start(  # waits for the relay's subscription and the planner
            "sim_bridge_node",
            {
                "mode": "realtime",
                "episodes": 1,
                "stream_qos": "sensor_data",
                "wait_for_subscribers": 1,  # the relay
                "start_timeout_s": 120.0,
                "overrides": "'{\"duration\": 3.2}'",  # a YAML string
            },
            tmp_path,
            "bridge",
            remap=f"{STATES}:={RAW_STATES}",
        )
        procs.append(bridge)
        assert wait_for(
            lambda: (
                "predictor: contracts" in probe.diag
                and "planner: contracts" in probe.diag
                and relay.pub.get_subscription_count() >= 3  # predictor, planner, recorder
                and probe.reports
            ),
            90.0,
        ), (
            "predictor, planner or recorder did not start: "
            f"{sorted(probe.diag)} {relay.pub.get_subscription_count()} {len(probe.reports)} "
            f"{[p.poll() for p in procs]} {recorder.poll()} {_logs(tmp_path)}"
        )
        relay.connect()  # the bridge starts its run
        assert bridge.wait(timeout=60) == 0
        ends = [e for e in events if e["event"] == "end" and e["episode"] == 0]
        assert ends, events[-3:]
        steps = {e["stamp_ns"]: e["action"] for e in events if e["event"] == "step"}
        log = relay.log
        assert len(log.received) == ends[0]["steps"] + 1  # the relay got every state
        lost = set(log.dropped) | set(log.stale)
        answerable = set(log.published) - set(log.stale)
        assert wait_for(lambda: answerable <= {s for s, _ in maneuvers}, 5.0)
        assert wait_for(  # the nodes' last /diagnostics (on each drop, else once a second)
            lambda: (
                probe.value("planner: contracts", "dropped/stamp_backwards") == len(log.stale)
                and probe.value("predictor: contracts", "dropped/stamp_backwards") == len(log.stale)
            ),
            3.0,
        )
        planner = probe.diag["planner: contracts"]
        predictor = probe.diag["predictor: contracts"]
    finally:
        relay.stop()
        recorder.send_signal(signal.SIGINT)  # Ctrl-C: drain, last report, close
        rec_out, _ = recorder.communicate(timeout=30)
        stop_processes(list(reversed(procs)))
        probe.close()
    n_states, misses = len(log.received), ends[0]["deadline_misses"]
    assert log.dropped and log.stale and set(log.delayed) - set(log.stale)  # all kinds met

    # the planner: never a decision on a dropped or stale state, the others in order
    answered = [s for s, _ in maneuvers]
    assert set(answered) == answerable and not set(answered) & lost
    assert answered == sorted(answered) and len(set(answered)) == len(answered)
    assert int(planner["dropped/stamp_backwards"]) == len(log.stale), planner
    assert int(predictor["dropped/stamp_backwards"]) == len(log.stale), predictor
    assert planner["superseded"] == "0" and planner["fallbacks_without_intentions"] == "0"
    came = dict(maneuvers)
    age = {s: came[s] - log.received[s] for s in answered}  # since the bridge sent it
    latency = {s: came[s] - log.published[s] for s in answered}  # since the planner got it
    assert max(latency.values()) < 1.0, max(latency.values())  # < intention_timeout_s

    # the bridge: every awaited state without an answer in time is a deadline miss
    awaited = set(steps)
    unanswered = awaited & lost
    surely_late = {s for s in awaited - lost if age[s] > 0.25}
    maybe_late = {s for s in awaited - lost if age[s] > 0.15}
    assert len(unanswered) + len(surely_late) <= misses <= len(unanswered) + len(maybe_late)
    assert all(steps[s] == IDLE for s in unanswered)  # IDLE applied instead

    # the recorder of the relay's output: missing = what the relay dropped, exactly; the
    # maneuvers (reliable, not through the link): every one the planner sent is in the bag
    # or counted missing (those sent before the recorder had matched the planner, as for
    # /clock, events and /diagnostics, more of them the slower the start)
    got = bags.read_bag(bag)
    missing, recorded = got.recorder["missing"], got.recorder["recorded"]
    assert missing[STATES] == len(log.dropped), got.recorder
    man = c.TOPIC_MANEUVER
    assert recorded[man] + missing[man] == len(answered), (got.recorder, len(answered))
    assert f"missing from the bag: {STATES}={len(log.dropped)}" in rec_out, rec_out
    assert sum(r.topic == STATES for r in got.records) == len(log.published)
    assert got.recorder["recorded"][STATES] == len(log.published) == n_states - len(log.dropped)
    print(
        f"lossy link: {n_states} states, {len(log.dropped)} dropped, {len(log.delayed)} "
        f"delayed ({len(log.stale)} past newer ones), {len(answered)} answered, "
        f"{misses} deadline misses; state age at its maneuver max "
        f"{max(age.values()) * 1e3:.0f} ms, planner latency max "
        f"{max(latency.values()) * 1e3:.0f} ms"
    )
