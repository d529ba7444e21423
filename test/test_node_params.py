"""Node parameters from the command line: one-line errors (exit 2), ``--help`` (exit 0),
the shipped config/<node>.yaml loaded by default and ``autostart``.

Every case runs a node program in a fresh process, the way ``ros2 run`` and the stack
start them (``python -m intent_decision.ros.<node>`` and the console scripts).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
ENV = dict(os.environ, ROS_DOMAIN_ID="68", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
NODES = ("sim_bridge_node", "predictor_node", "planner_node", "decision_node", "trainer_node")


def _run(cmd: list[str], cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout)


def _planner(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return _run([sys.executable, "-m", "intent_decision.ros.planner_node", *args], cwd)


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


def test_out_of_range_in_a_params_file_is_one_line_and_exit_2(tmp_path):
    params = tmp_path / "planner.yaml"
    params.write_text("planner:\n  ros__parameters:\n    intention_timeout_s: 99.0\n")
    ran = _planner("--ros-args", "--params-file", str(params), cwd=tmp_path)
    assert ran.returncode == 2, ran.stderr
    lines = _lines(ran.stderr)
    assert len(lines) == 1, ran.stderr
    assert "intention_timeout_s" in lines[0] and "99.0" in lines[0]
    assert "[0.0, 60.0]" in lines[0] and "Traceback" not in ran.stderr


def test_wrong_type_on_the_command_line_is_one_line_and_exit_2(tmp_path):
    ran = _planner("--ros-args", "-p", "intention_timeout_s:=abc", cwd=tmp_path)
    assert ran.returncode == 2, ran.stderr
    lines = _lines(ran.stderr)
    assert len(lines) == 1, ran.stderr
    assert "intention_timeout_s" in lines[0] and "'abc'" in lines[0]
    assert "double" in lines[0] and "[0.0, 60.0]" in lines[0]


def test_unparsable_ros_args_are_one_line_and_exit_2(tmp_path):
    ran = _planner("--ros-args", "-p", "intention_timeout_s", cwd=tmp_path)
    assert ran.returncode == 2, ran.stderr
    lines = _lines(ran.stderr)
    assert len(lines) == 1 and lines[0].startswith("bad ROS arguments:"), ran.stderr


def test_module_help_lists_parameters_without_starting_ros(tmp_path):
    code = (
        "import rclpy, sys\n"
        "from intent_decision.ros.planner_node import main\n"
        "rc = main(['planner_node', '--help'])\n"
        "print('rclpy initialised:', rclpy.ok())\n"
        "sys.exit(rc)\n"
    )
    ran = _run([sys.executable, "-c", code], tmp_path)
    assert ran.returncode == 0, ran.stderr
    assert "rclpy initialised: False" in ran.stdout
    row = next(line for line in ran.stdout.splitlines() if "intention_timeout_s" in line)
    for cell in ("double", "1.0", "[0.0, 60.0]", "wait for intentions [s]"):
        assert cell in row, row


@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_python_m_help(tmp_path, flag):
    ran = _planner(flag, cwd=tmp_path)
    assert ran.returncode == 0, ran.stderr
    assert "usage: python -m intent_decision.ros.planner_node" in ran.stdout
    assert "intention_timeout_s" in ran.stdout


@pytest.mark.parametrize("name", NODES)
def test_python_m_help_has_no_side_effects(tmp_path, name):
    """Every node's ``--help`` answers from the class's declarations alone: no
    ``rclpy.init`` (no log file in ``ROS_LOG_DIR``), no params file written (``TMPDIR``
    stays empty), the table on stdout, exit 0."""
    logs, tmp = tmp_path / "log", tmp_path / "tmp"
    logs.mkdir()
    tmp.mkdir()
    env = dict(ENV, ROS_LOG_DIR=str(logs), TMPDIR=str(tmp))
    ran = subprocess.run(
        [sys.executable, "-m", f"intent_decision.ros.{name}", "--help"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.startswith(f"usage: python -m intent_decision.ros.{name} "), ran.stdout
    assert "ROS parameters of node" in ran.stdout
    assert any(line.split()[:1] == ["autostart"] for line in ran.stdout.splitlines())
    assert _lines(ran.stderr) == []
    assert sorted(p.name for p in logs.iterdir()) == [], "rclpy was initialised"
    assert sorted(p.name for p in tmp.iterdir()) == []


def test_bridge_errors_are_one_line_on_stderr_and_exit_2(tmp_path):
    """sim_bridge_node runs through the same runner as the other nodes: a bad parameter
    value (its own check at start) is one line on stderr, nothing on stdout, exit 2."""
    cmd = [sys.executable, "-m", "intent_decision.ros.sim_bridge_node"]
    ran = _run([*cmd, "--ros-args", "-p", "mode:=sometimes"], tmp_path)
    assert ran.returncode == 2, ran.stderr
    assert _lines(ran.stdout) == [], ran.stdout
    lines = _lines(ran.stderr)
    assert len(lines) == 1 and "mode must be one of" in lines[0], ran.stderr


EXPECTED = {
    "sim_bridge_node": ("episodes", "integer", "[1, 100000]"),
    "predictor_node": ("checkpoint", "string", "''"),
    "planner_node": ("intention_timeout_s", "double", "[0.0, 60.0]"),
    "decision_node": ("shield_horizon_s", "double", "[0.2, 3.2]"),
    "trainer_node": ("bags", "string_array", "['']"),
}


@pytest.mark.parametrize("name", NODES)
def test_console_script_help(tmp_path, name):
    exe = BIN / name
    if not exe.is_file():
        pytest.skip(f"{exe} not installed (pip install -e .)")
    ran = _run([str(exe), "--help"], tmp_path, timeout=60)
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.startswith(f"usage: {name} ")
    parameter, kind, cell = EXPECTED[name]
    row = next(line for line in ran.stdout.splitlines() if line.split()[:1] == [parameter])
    assert kind in row and cell in row, row


def test_python_m_decision_node_help(tmp_path):
    ran = _run([sys.executable, "-m", "intent_decision.ros.decision_node", "--help"], tmp_path)
    assert ran.returncode == 0, ran.stderr
    assert "usage: python -m intent_decision.ros.decision_node" in ran.stdout
    for name in ("checkpoint", "shield", "shield_predictions", "autostart", "backend"):
        assert any(line.split()[:1] == [name] for line in ran.stdout.splitlines()), name


@pytest.mark.parametrize(
    ("module", "frame"),
    [("planner_node", None), ("decision_node", None), ("decision_node", "map")],
)
def test_plug_in_command_runs_with_sim_time_and_autostart(tmp_path, module, frame):
    """The documented plug-in command, as written (only checkpoint and scenario given,
    and ``frame_id:=map`` for states in map): the node loads the shipped config
    (use_sim_time, autostart), configures and activates itself and answers a state with a
    maneuver; in map, states in world are dropped (no maneuver)."""
    import time

    import rclpy
    from rcl_interfaces.srv import GetParameters
    from ros_helpers import spin_in_background
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Joy, PointCloud2

    from intent_decision.features.vehicle_table import empty_table
    from intent_decision.resources import default_checkpoint
    from intent_decision.ros import contracts as c

    ckpt = default_checkpoint("straight_road")
    cmd = [sys.executable, "-m", f"intent_decision.ros.{module}", "--ros-args"]
    cmd += ["-p", f"checkpoint:={ckpt}", "-p", "scenario:=straight_road"]
    if frame is not None:
        cmd += ["-p", f"frame_id:={frame}"]
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, text=True, stderr=subprocess.STDOUT
    )
    os.environ.update(ROS_DOMAIN_ID="68", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    rclpy.init()
    node = rclpy.create_node("plug_in_probe")
    stop_spinning = spin_in_background(node)
    got: dict[int, int] = {}
    frames: set[str] = set()
    in_world: list[int] = []
    try:
        pub = node.create_publisher(PointCloud2, c.TOPIC_STATES, c.QOS_RELIABLE)
        clock = node.create_publisher(Clock, c.TOPIC_CLOCK, c.QOS_CLOCK)
        node.create_subscription(
            Joy,
            c.TOPIC_MANEUVER,
            lambda m: (got.update([c.msg_to_maneuver(m)]), frames.add(m.header.frame_id)),
            c.QOS_COMMAND,
        )
        end = time.monotonic() + 120
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            time.sleep(0.05)  # the subscription exists once the node has configured itself
        assert pub.get_subscription_count() >= 1, "the node did not configure itself"
        t = empty_table(8)
        t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 4], t[:3, 7] = 1.0, [0, 1, 2], [0, 20, 40], 25, 1
        stamp = 1_000_000_000
        for _ in range(100):  # until the activation has happened too
            stamp += 200_000_000
            step = (stamp - 1_200_000_000) // 100_000_000
            if frame is not None:  # a state in world first: dropped
                in_world.append(stamp)
                pub.publish(c.table_to_states(t, stamp, 0, step))
                stamp += 100_000_000
            clock.publish(Clock(clock=c.ns_to_stamp(stamp)))
            pub.publish(c.table_to_states(t, stamp, 0, step + 1, frame or c.FRAME_ID))
            if got:
                break
            time.sleep(0.5)
        assert got, "no maneuver"
        if frame is not None:  # active now: a state in world, then one in map
            in_world.append(stamp + 100_000_000)
            pub.publish(c.table_to_states(t, in_world[-1], 0, 1000))
            pub.publish(c.table_to_states(t, stamp + 200_000_000, 0, 1001, frame))
            end = time.monotonic() + 30
            while stamp + 200_000_000 not in got and time.monotonic() < end:
                time.sleep(0.05)
            assert stamp + 200_000_000 in got, "no maneuver for a state in map"
        name = "planner" if module == "planner_node" else "decision"
        client = node.create_client(GetParameters, f"/{name}/get_parameters")
        assert client.wait_for_service(timeout_sec=30.0)
        names = ["use_sim_time", "autostart", "frame_id"]
        future = client.call_async(GetParameters.Request(names=names))
        end = time.monotonic() + 30
        while not future.done() and time.monotonic() < end:
            time.sleep(0.05)
        values = future.result().values
        assert [v.bool_value for v in values[:2]] == [True, True]
        assert values[2].string_value == (frame or "world")
        # each world state came before a state in map that got its maneuver: dropped
        assert frames == {frame or "world"}
        assert not set(in_world) & set(got), (in_world, got)
    finally:
        stop_spinning(5.0)
        node.destroy_node()
        rclpy.try_shutdown()
        proc.send_signal(2)
        out, _ = proc.communicate(timeout=30)
    assert "autostart: configured and active" in out, out
