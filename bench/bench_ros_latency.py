"""State publish -> maneuver received latency over DDS (predictor + planner, 8 SVs).

Runs the real predictor and planner nodes (one process, multi-threaded executor) and a
probe that publishes a vehicle table with ego + 8 SVs and waits for the maneuver answering
it, 1000 times. Prints median and p99 [ms]. Target: p99 <= 5 ms.

    ROS_DOMAIN_ID=71 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python bench/bench_ros_latency.py
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--checkpoint", default=None)
    args = ap.parse_args()
    os.environ.setdefault("ROS_DOMAIN_ID", "71")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Joy, PointCloud2

    from intent_decision.features.vehicle_table import empty_table
    from intent_decision.ros import contracts as c
    from intent_decision.ros.planner_node import PlannerNode
    from intent_decision.ros.predictor_node import PredictorNode
    from intent_decision.ros.stack import make_untrained_checkpoint

    ckpt = args.checkpoint or str(
        make_untrained_checkpoint(tempfile.mkdtemp() + "/a.pt", "straight_road")
    )
    rclpy.init()
    params = [Parameter("checkpoint", value=ckpt), Parameter("scenario", value="straight_road")]
    pred, plan = PredictorNode(parameter_overrides=params), PlannerNode(parameter_overrides=params)
    probe = rclpy.create_node("latency_probe")
    got: dict[int, float] = {}
    cv = threading.Condition()

    def on_man(msg):
        stamp, _ = c.msg_to_maneuver(msg)
        with cv:
            got[stamp] = time.perf_counter()
            cv.notify_all()

    pub = probe.create_publisher(PointCloud2, c.TOPIC_STATES, c.QOS_RELIABLE)
    probe.create_subscription(Joy, c.TOPIC_MANEUVER, on_man, c.QOS_COMMAND)
    ex = MultiThreadedExecutor(num_threads=4)
    for n in (pred, plan, probe):
        ex.add_node(n)
    threading.Thread(target=ex.spin, daemon=True).start()
    for n in (pred, plan):
        n.trigger_configure()
        n.trigger_activate()
    while pub.get_subscription_count() < 2:
        time.sleep(0.05)
    time.sleep(0.5)
    lat = []
    stamp = 1_000_000_000
    for k in range(args.steps + 20):
        t = empty_table(8)
        t[:, 0] = 1.0
        t[:, 1] = np.arange(9)
        t[:, 2] = 10.0 * np.arange(9) + 5.0 * k
        t[:, 3] = 4.0 * (np.arange(9) % 3)
        t[:, 4] = 25.0
        stamp += 200_000_000
        msg = c.table_to_states(t, stamp, 0, k)
        t0 = time.perf_counter()
        pub.publish(msg)
        with cv:
            cv.wait_for(lambda s=stamp: s in got, timeout=5.0)
        if k >= 20:  # warm-up
            lat.append((got[stamp] - t0) * 1e3)
    lat = np.array(lat)
    print(
        f"state -> maneuver over DDS, 8 SVs, {len(lat)} steps: median {np.median(lat):.2f} ms, "
        f"p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms "
        f"(fallbacks {plan.fallbacks})"
    )
    ex.shutdown(timeout_sec=1.0)
    for n in (pred, plan, probe):
        n.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
