"""Node parameters from the command line: one-line errors (exit 2) and ``--help`` (exit 0).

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
NODES = ("sim_bridge_node", "predictor_node", "planner_node", "trainer_node")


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


EXPECTED = {
    "sim_bridge_node": ("episodes", "integer", "[1, 100000]"),
    "predictor_node": ("checkpoint", "string", "''"),
    "planner_node": ("intention_timeout_s", "double", "[0.0, 60.0]"),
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
