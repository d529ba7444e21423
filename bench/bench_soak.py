"""Soak: the stack in real time at 5 Hz for a long run, per node memory, CPU and latency.

Starts the bridge in real-time mode (``mode:=realtime``, the scenario's policy frequency,
as many episodes as the run needs) and the deciding nodes (``--layout split``:
predictor_node + planner_node; ``fused``: decision_node) on the shipped runtime weights, as
separate processes, and listens here to ``vehicle_states``, ``maneuver`` and
``/diagnostics``. Every ``--sample-s`` it reads each node's resident memory and CPU time
from ``/proc``; per ``--window-s`` window it reports the latency from a state's arrival
here to its maneuver's (median / p99), the states without a maneuver, and at the end each
node's memory growth (after a warm-up of a minute), CPU share, and its ``dropped/*`` and
``superseded`` counters.
Targets (a quiet machine): memory growth <= 5 MB per node, the last window's p99 within
20 % of the first's, nothing dropped or superseded.

Usage: ``python bench/bench_soak.py [--minutes 30] [--layout split|fused]
[--scenario straight_road] [--out results/bench/soak.txt]``
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LAYOUTS = {"split": ("predictor_node", "planner_node"), "fused": ("decision_node",)}
TICK = os.sysconf("SC_CLK_TCK")


def _proc(pid: int) -> tuple[float, float]:
    """(VmRSS [MB], utime + stime [s]) of ``pid``."""
    rss = 0.0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss = float(line.split()[1]) / 1024.0
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return rss, (int(fields[11]) + int(fields[12])) / TICK


def _start(module: str, params: dict[str, object], env: dict) -> subprocess.Popen:
    cmd = [sys.executable, "-m", f"intent_decision.ros.{module}", "--ros-args"]
    for key, value in params.items():
        cmd += ["-p", f"{key}:={value}"]
    return subprocess.Popen(
        cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="length of the run")
    parser.add_argument("--layout", choices=sorted(LAYOUTS), default="split")
    parser.add_argument("--scenario", default="straight_road")
    parser.add_argument("--window-s", type=float, default=300.0, help="latency window [s]")
    parser.add_argument("--sample-s", type=float, default=10.0, help="memory/CPU period [s]")
    parser.add_argument("--domain", type=int, default=91, help="ROS_DOMAIN_ID of the run")
    parser.add_argument("--out", default=None, help="also write the report here")
    args = parser.parse_args(argv)
    if args.minutes <= 0 or args.window_s <= 0 or args.sample_s <= 0:
        parser.error("--minutes, --window-s and --sample-s must be > 0")
    report = _report(args, *_soak(args))
    print(report)
    if args.out:
        Path(args.out).write_text(report + "\n")
    return 0


def _soak(args: argparse.Namespace) -> tuple:
    """Run the stack for ``--minutes``: ``(checkpoint, t0, arrived, answered, diag,
    samples)``, what :func:`_report` reports."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Joy, PointCloud2

    from intent_decision.ros import contracts as c
    from intent_decision.ros.checkpoints import resolve_checkpoint
    from intent_decision.ros.stack_run import stop_processes

    env = dict(
        os.environ, ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"
    )
    os.environ.update(ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    ckpt = resolve_checkpoint("", args.scenario)
    agent = {"checkpoint": ckpt, "scenario": args.scenario, "autostart": "true"}
    nodes = {m: _start(m, agent, env) for m in LAYOUTS[args.layout]}
    rclpy.init()
    probe = rclpy.create_node("soak_probe")
    arrived: dict[int, float] = {}  # stamp -> when its state arrived here
    answered: list[tuple[float, float]] = []  # (time, latency [s])
    diag: dict[str, dict[str, str]] = {}
    probe.create_subscription(
        PointCloud2,
        c.TOPIC_STATES,
        lambda m: arrived.setdefault(c.stamp_to_ns(m.header.stamp), time.monotonic()),
        c.QOS_RELIABLE,
    )

    def on_maneuver(msg) -> None:
        stamp, _ = c.msg_to_maneuver(msg)
        t = arrived.pop(stamp, None)
        if t is not None:
            answered.append((time.monotonic(), time.monotonic() - t))

    probe.create_subscription(Joy, c.TOPIC_MANEUVER, on_maneuver, c.QOS_COMMAND)
    probe.create_subscription(
        DiagnosticArray,
        c.TOPIC_DIAGNOSTICS,
        lambda m: diag.update(c.diagnostics_counts(m)),
        c.QOS_DIAGNOSTICS,
    )
    executor = SingleThreadedExecutor()
    executor.add_node(probe)
    time.sleep(3.0)  # the deciding nodes come up before the bridge starts its run
    bridge = {
        "scenario": args.scenario,
        "mode": "realtime",
        "episodes": 100000,
        "wait_for_subscribers": len(nodes) + 1,
    }
    nodes["sim_bridge_node"] = _start("sim_bridge_node", bridge, env)
    samples: dict[str, list[tuple[float, float, float]]] = {n: [] for n in nodes}
    t0 = time.monotonic()
    end, next_sample = t0 + 60.0 * args.minutes, t0
    try:
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() >= next_sample:
                for name, proc in nodes.items():
                    if proc.poll() is None:
                        samples[name].append((time.monotonic() - t0, *_proc(proc.pid)))
                next_sample += args.sample_s
        for _ in range(40):  # the last diagnostics
            executor.spin_once(timeout_sec=0.05)
    finally:
        stop_processes(list(nodes.values()), sig=signal.SIGTERM)
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown()
    return ckpt, t0, arrived, answered, diag, samples


def _report(args, ckpt, t0, arrived, answered, diag, samples) -> str:
    """The report's lines: the run, the latency per window, each node's memory and CPU,
    the nodes' counters."""
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3])
    lines = [
        f"soak: {args.layout} layout, {args.scenario}, {args.minutes:g} min real time at 5 Hz, "
        f"{ckpt}, {os.cpu_count()} cores, load {load}"
    ]
    lat = np.array(answered) if answered else np.zeros((0, 2))
    windows = max(1, int(np.ceil(60.0 * args.minutes / args.window_s)))
    for w in range(windows):
        sel = (lat[:, 0] - t0 >= w * args.window_s) & (lat[:, 0] - t0 < (w + 1) * args.window_s)
        ms = lat[sel, 1] * 1e3
        if ms.size:
            lines.append(
                f"window {w}: {ms.size} maneuvers, latency median {np.median(ms):.2f} ms, "
                f"p99 {np.percentile(ms, 99):.2f} ms"
            )
    lines.append(f"states without a maneuver seen here: {len(arrived)}")
    warm = min(60.0, 15.0 * args.minutes)  # [s] memory growth counted after this warm-up
    for name, rows in samples.items():
        rows = [r for r in rows if r[0] >= warm] or rows
        if len(rows) >= 2:
            (ta, ra, ca), (tb, rb, cb) = rows[0], rows[-1]
            lines.append(
                f"{name}: RSS {ra:.1f} -> {rb:.1f} MB ({rb - ra:+.1f} MB), CPU "
                f"{100 * (cb - ca) / max(tb - ta, 1e-9):.1f} % of a core"
            )
    for status, values in sorted(diag.items()):
        counters = {
            k: v for k, v in values.items() if k.startswith("dropped/") or k == "superseded"
        }
        lines.append(f"{status}: {counters}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
