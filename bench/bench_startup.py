"""Startup of the inference nodes: seconds from process start to the first answer, and memory.

For each node (predictor_node, planner_node, decision_node) a fresh process is started
with autostart (configure + activate at start) on the shipped weights of ``--scenario``
(the runtime ``.npz`` by default, ``--checkpoint`` for another file), and this process
publishes a vehicle state every 20 ms until the node answers (intentions for the
predictor, a maneuver for the others; the planner with ``intention_timeout_s`` 0, so it
answers from the states alone at once). Reported per node and repeat: the seconds from
``Popen`` to the first answer received here, and the node's resident memory (VmRSS, VmHWM)
read from ``/proc`` right after it; also whether the process imported torch or
highway-env (from its ``/proc/<pid>/maps``). Targets: <= 1.5 s and <= 120 MB per node.

The planner and decision nodes plan on the scenario's shipped Lanelet2 map by default
(``--map ''``: on the road highway-env builds, which imports it).

Usage: ``python bench/bench_startup.py [--scenario roundabout] [--repeats 3]
[--checkpoint W.npz] [--map shipped|''|PATH]``
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NODES = ("predictor_node", "planner_node", "decision_node")


def _rss_mb(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of process ``pid`` [MB]."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            fields[key] = float(value.split()[0]) / 1024.0
    return fields.get("VmRSS", float("nan")), fields.get("VmHWM", float("nan"))


def _mapped(pid: int, name: str) -> bool:
    """Whether a shared library under a folder ``name`` is mapped in ``pid`` (torch's
    compiled libraries; a pure-Python package maps nothing)."""
    try:
        return f"/{name}/" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def measure(
    node_name: str, checkpoint: str, scenario: str, domain: int, map_path: str = ""
) -> dict:
    """Start ``node_name`` and time its first answer (see the module docstring)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Joy, PointCloud2

    from intent_decision.features.vehicle_table import empty_table
    from intent_decision.ros import contracts as c
    from intent_decision.ros.stack_run import stop_processes

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, "-m", f"intent_decision.ros.{node_name}", "--ros-args"]
    for key, value in (
        ("checkpoint", checkpoint),
        ("scenario", scenario),
        ("autostart", "true"),
        ("use_sim_time", "false"),
    ):
        cmd += ["-p", f"{key}:={value}"]
    if node_name == "planner_node":
        cmd += ["-p", "intention_timeout_s:=0.0"]
    if map_path and node_name != "predictor_node":
        cmd += ["-p", f"map:={map_path}"]
    got: list[float] = []
    node = rclpy.create_node(f"startup_probe_{node_name}")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    if node_name == "predictor_node":
        node.create_subscription(
            PointCloud2, c.TOPIC_INTENTIONS, lambda m: got.append(time.perf_counter()), 10
        )
    else:
        node.create_subscription(
            Joy, c.TOPIC_MANEUVER, lambda m: got.append(time.perf_counter()), c.QOS_COMMAND
        )
    pub = node.create_publisher(PointCloud2, c.TOPIC_STATES, c.QOS_RELIABLE)
    table = empty_table(8)
    table[:3, 0], table[:3, 1], table[:3, 2], table[:3, 4], table[:3, 7] = 1, [0, 1, 2], 0, 5, 1
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    active: list[float] = []
    log: list[str] = []

    def read_log() -> None:  # the node's own "configured and active" line, timed here
        for line in proc.stderr:
            log.append(line)
            if "configured and active" in line and not active:
                active.append(time.perf_counter())

    threading.Thread(target=read_log, daemon=True).start()
    try:
        step, stamp = 0, 1_000_000_000
        while not got and time.perf_counter() - t0 < 60.0:
            if proc.poll() is not None:
                raise RuntimeError(f"{node_name} exited: {''.join(log)[-500:]}")
            pub.publish(c.table_to_states(table, stamp, 0, step))
            step, stamp = step + 1, stamp + 200_000_000
            executor.spin_once(timeout_sec=0.02)
        if not got:
            raise RuntimeError(f"{node_name} did not answer within 60 s")
        rss, hwm = _rss_mb(proc.pid)
        return {
            "node": node_name,
            "active_s": (active[0] - t0) if active else float("nan"),
            "first_answer_s": got[0] - t0,
            "rss_mb": rss,
            "peak_rss_mb": hwm,
            "torch": _mapped(proc.pid, "torch"),
        }
    finally:
        stop_processes([proc], sig=signal.SIGTERM)
        executor.shutdown()
        node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="roundabout")
    parser.add_argument("--checkpoint", default="", help="default: the shipped runtime weights")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--map",
        default="shipped",
        help="planner/decision map parameter: 'shipped' (the scenario's shipped Lanelet2 "
        "map, no highway-env), '' (the scenario's road, built with highway-env) or a path",
    )
    parser.add_argument("--nodes", nargs="+", choices=NODES, default=list(NODES))
    parser.add_argument("--domain", type=int, default=90, help="ROS_DOMAIN_ID of the run")
    args = parser.parse_args(argv)
    import rclpy

    from intent_decision.ros.checkpoints import resolve_checkpoint

    checkpoint = resolve_checkpoint(args.checkpoint, args.scenario)
    map_path = args.map
    if map_path == "shipped":
        from intent_decision.maps import shipped_map

        map_path = str(shipped_map(args.scenario))
    os.environ.update(ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    rclpy.init()
    try:
        print(
            f"checkpoint {checkpoint}, scenario {args.scenario}, map {map_path or 'none'}, "
            f"{os.cpu_count()} cores"
        )
        for name in args.nodes:
            runs = [
                measure(name, checkpoint, args.scenario, args.domain, map_path)
                for _ in range(args.repeats)
            ]
            for r in runs:
                print(
                    f"{name}: active {r['active_s']:.2f} s, first answer "
                    f"{r['first_answer_s']:.2f} s, RSS {r['rss_mb']:.0f} MB "
                    f"(peak {r['peak_rss_mb']:.0f} MB), torch {r['torch']}"
                )
            active = sorted(r["active_s"] for r in runs)[len(runs) // 2]
            answer = sorted(r["first_answer_s"] for r in runs)[len(runs) // 2]
            peak = max(r["peak_rss_mb"] for r in runs)
            print(
                f"{name}: median active {active:.2f} s, first answer {answer:.2f} s (target "
                f"1.5 s), peak RSS {peak:.0f} MB (target 120 MB)"
            )
    finally:
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
