"""State publish -> maneuver received latency over DDS (predictor + planner, 8 SVs).

The real predictor and planner nodes run in their own process(es) (``--layout one``: both
in one process and executor; ``separate``: one process each, as ``intent-decision stack``
runs them), the probe in this process: it publishes a vehicle table with ego + 8 SVs and
spins its own single-threaded executor until the maneuver answering it arrives, ``--steps``
times after 20 warm-up steps, ``--repeats`` times. Prints median / p99 / max [ms] per
repeat and the medians over repeats. Target: p99 <= 5 ms on loopback.

    source .venv/bin/activate
    ROS_DOMAIN_ID=71 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \\
        python bench/bench_ros_latency.py --steps 1000 --repeats 3 --layout separate \\
        --executor single [--rt-priority 10]

``--executor multi`` hosts the nodes in a MultiThreadedExecutor(2) instead (compare).

Measured (2-core VM shared with a running training job and other benches, load average
7-8; medians of 3 repeats x 1000 steps). Before: planner polling at 2 ms, probe and both
nodes in one MultiThreadedExecutor(4): median 9.4 ms, p99 94 ms. Now:

=========  ========  ===========  ===========  ========
layout     executor  rt-priority  median [ms]  p99 [ms]
=========  ========  ===========  ===========  ========
separate   single    0            4.51         11.4
one        single    0            3.15         8.3
separate   multi     0            7.08         53.4
one        multi     0            8.64         20.0 (500 steps, 1 repeat)
separate   single    10           3.29         4.48 (max 8.7)
one        single    10           3.25         5.08
=========  ========  ===========  ===========  ========

Compute alone (in-process, same load): predictor ~1.0 ms, planner ~0.5 ms per state.
Without a real-time priority the tail is CPU contention (3-4 processes of ours next to
the trainer's on 2 cores); with ``--rt-priority 10`` (SCHED_FIFO, as a robot would run
the decision nodes) p99 <= 5 ms holds on loopback. The 0.1 s outliers seen before were
full GC collections of torch's ~250k objects: nodes and probe ``gc.freeze()`` after
setup. The single-threaded executor is the default of every node process
(``INTENT_DECISION_EXECUTOR=multi`` to compare).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

SCENARIO = "straight_road"


def _realtime(priority: int) -> None:
    """SCHED_FIFO for this process's threads created from now on (needs CAP_SYS_NICE)."""
    if priority > 0:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


def _serve(
    names: list[str], ckpt: str, executor_kind: str, priority: int = 0, backend: str = ""
) -> None:
    """Host the given nodes (configured + active) until SIGINT."""
    _realtime(priority)
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter

    from intent_decision.ros.common import make_executor
    from intent_decision.ros.planner_node import PlannerNode
    from intent_decision.ros.predictor_node import PredictorNode

    rclpy.init()
    params = [
        Parameter("checkpoint", value=ckpt),
        Parameter("scenario", value=SCENARIO),
        Parameter("backend", value=backend),
    ]
    cls = {"predictor": PredictorNode, "planner": PlannerNode}
    nodes = [cls[n](parameter_overrides=params) for n in names]
    ex = make_executor(executor_kind, 2)
    for n in nodes:
        n.trigger_configure()
        n.trigger_activate()
        ex.add_node(n)
    try:
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()


def _table(k: int) -> np.ndarray:
    from intent_decision.features.vehicle_table import empty_table

    t = empty_table(8)
    t[:, 0] = 1.0
    t[:, 1] = np.arange(9)
    t[:, 2] = 10.0 * np.arange(9) + 5.0 * k
    t[:, 3] = 4.0 * (np.arange(9) % 3)
    t[:, 4] = 25.0
    t[:, 7] = 1.0
    return t


def _probe(steps: int, repeats: int, priority: int = 0) -> list[np.ndarray]:
    _realtime(priority)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Joy, PointCloud2

    from intent_decision.ros import contracts as c

    rclpy.init()
    probe = rclpy.create_node("latency_probe")
    got: dict[int, float] = {}

    def on_man(msg):
        got[c.msg_to_maneuver(msg)[0]] = time.perf_counter()

    pub = probe.create_publisher(PointCloud2, c.TOPIC_STATES, c.QOS_RELIABLE)
    probe.create_subscription(Joy, c.TOPIC_MANEUVER, on_man, c.QOS_COMMAND)
    ex = SingleThreadedExecutor()
    ex.add_node(probe)
    end = time.monotonic() + 120.0
    while (
        pub.get_subscription_count() < 2 or probe.count_publishers(c.TOPIC_MANEUVER) < 1
    ) and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    import gc

    gc.collect()
    gc.freeze()  # as the nodes do after configure: no 0.1 s full collections mid-run
    t_settle = time.monotonic() + 1.0
    while time.monotonic() < t_settle:
        ex.spin_once(timeout_sec=0.05)
    out = []
    stamp, k = 1_000_000_000, 0
    for _ in range(repeats):
        lat = []
        for i in range(steps + 20):
            stamp += 200_000_000
            msg = c.table_to_states(_table(k), stamp, 0, k)
            k += 1
            t0 = time.perf_counter()
            pub.publish(msg)
            deadline = t0 + 5.0
            while stamp not in got and time.perf_counter() < deadline:
                ex.spin_once(timeout_sec=0.1)
            if stamp not in got:
                raise RuntimeError(f"no maneuver for stamp {stamp} within 5 s")
            if i >= 20:  # warm-up
                lat.append((got.pop(stamp) - t0) * 1e3)
        out.append(np.array(lat))
    probe.destroy_node()
    rclpy.try_shutdown()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--layout", choices=("one", "separate"), default="separate")
    ap.add_argument("--executor", choices=("single", "multi"), default="single")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority for probe and nodes (0 = normal scheduling)",
    )
    ap.add_argument(
        "--backend",
        choices=("numpy", "torch"),
        default="numpy",
        help="the nodes' inference backend (parameter backend)",
    )
    ap.add_argument("--serve", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    os.environ.setdefault("ROS_DOMAIN_ID", "71")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if args.serve:
        _serve(
            args.serve.split(","), args.checkpoint, args.executor, args.rt_priority, args.backend
        )
        return
    from intent_decision.ros.stack import make_untrained_checkpoint

    ckpt = args.checkpoint or str(make_untrained_checkpoint(tempfile.mkdtemp() + "/a.pt", SCENARIO))
    groups = ["predictor,planner"] if args.layout == "one" else ["predictor", "planner"]
    serve = [sys.executable, __file__, "--checkpoint", ckpt, "--executor", args.executor]
    serve += ["--rt-priority", str(args.rt_priority), "--backend", args.backend]
    from intent_decision.ros.stack import stop_processes

    procs = [subprocess.Popen([*serve, "--serve", g]) for g in groups]
    try:
        runs = _probe(args.steps, args.repeats, args.rt_priority)
    finally:
        stop_processes(procs)
    med, p99 = [], []
    for r, lat in enumerate(runs):
        med.append(float(np.median(lat)))
        p99.append(float(np.percentile(lat, 99)))
        print(f"repeat {r}: median {med[-1]:.2f} ms, p99 {p99[-1]:.2f} ms, max {lat.max():.2f} ms")
    print(
        f"state -> maneuver over DDS, 8 SVs, {args.steps} steps x {args.repeats}, layout "
        f"{args.layout}, executor {args.executor}, rt priority {args.rt_priority}, "
        f"backend {args.backend}: "
        f"median {np.median(med):.2f} ms, "
        f"p99 {np.median(p99):.2f} ms (medians over repeats)"
    )


if __name__ == "__main__":
    main()
