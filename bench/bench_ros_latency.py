"""State publish -> maneuver received latency over DDS (8 SVs), against the bare round trip.

Layouts (``--layout``, a comma-separated list; default ``bare,separate,fused``, all in one
run so that the ratios compare like with like):

* ``bare``: an rclpy echo node in its own process returns the 9-record PointCloud2 it
  receives (the same message type and QoS as vehicle_states): the 2-hop round trip of
  rclpy + DDS with no work, the floor every layout pays.
* ``separate``: predictor_node and planner_node, one process each, as
  ``intent-decision stack`` runs them (states -> predictor -> intentions -> planner ->
  maneuver: 3 hops).
* ``fused``: decision_node (predictor and planner in one process and one callback, 2 hops).
* ``one``: predictor_node and planner_node in one process and executor (still 3 hops).
* ``noop``: decision_node with the model evaluation left out (every state is received,
  decoded, checked and answered with maneuver 0): what the node costs over the bare trip
  apart from the model (rclpy, the CDR decoding, the answer).

``--stages`` also times the fused layout's callback in its process, stage by stage
(decoding and checking the state, the SV histories, the model, the answer) and prints
the medians [ms]: the stages as they run between two states, not in a tight loop.

Every layout's servers run at once, each on its own topics (remapped under
``/bench/<layout>/``); the probe in this process sends one state to each layout in turn,
step by step (so a load change hits all layouts alike), spinning its own single-threaded
executor until the answer arrives, ``--steps`` times after 20 warm-up steps, ``--repeats``
times. Prints median / p99 / max [ms] per layout and repeat, the medians over repeats, and
the ratios to the bare round trip of the same run against the targets: fused median
<= 1.3x and p99 <= 1.5x bare, separate median <= 2x bare.

    source .venv/bin/activate
    ROS_DOMAIN_ID=71 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \\
        python bench/bench_ros_latency.py --steps 1000 --repeats 3 \\
        [--layout bare,separate,fused] [--executor single] [--rt-priority 10] \\
        [--note "measured with two other processes busy"]

``--executor multi`` hosts the nodes in a MultiThreadedExecutor(2) instead (compare).

Measured before the fused layout and the bare reference (2-core VM shared with a running
training job and other benches, load average 7-8; medians of 3 repeats x 1000 steps).
Before: planner polling at 2 ms, probe and both nodes in one MultiThreadedExecutor(4):
median 9.4 ms, p99 94 ms. Then:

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
(``INTENT_DECISION_EXECUTOR=multi`` to compare). Newer runs, with the bare reference and
the fused layout: results/bench/ros_latency.txt.
"""

from __future__ import annotations

import argparse
import json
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


LAYOUTS = ("bare", "separate", "fused", "one", "noop")
#: the processes of each layout (comma: nodes sharing one process)
GROUPS = {
    "bare": ["echo"],
    "separate": ["predictor", "planner"],
    "fused": ["decision"],
    "one": ["predictor,planner"],
    "noop": ["noop"],
}
#: states subscribers each layout must have matched before the probe starts
SUBSCRIBERS = {"bare": 1, "separate": 2, "fused": 1, "one": 2, "noop": 1}
#: the fused callback's stages timed by ``--stages``
STAGES = ("decode", "histories", "model", "answer", "to answer")


def _topics(layout: str) -> tuple[str, str]:
    """(request, answer) topics of a layout."""
    prefix = f"/bench/{layout}"
    if layout == "bare":
        return f"{prefix}/ping", f"{prefix}/pong"
    return f"{prefix}/vehicle_states", f"{prefix}/maneuver"


def _remaps(layout: str) -> list[str]:
    from intent_decision.ros import contracts as c

    prefix = f"/bench/{layout}"
    args = []
    for topic in (
        c.TOPIC_STATES,
        c.TOPIC_INTENTIONS,
        c.TOPIC_MANEUVER,
        c.TOPIC_TRAJECTORIES,
        c.TOPIC_MANEUVER_MARKER,
    ):
        args += ["-r", f"{topic}:={prefix}/{topic.rsplit('/', 1)[1]}"]
    return args


def _serve(
    names: list[str],
    ckpt: str,
    executor_kind: str,
    priority: int = 0,
    backend: str = "",
    layout: str = "separate",
    stages: str = "",
) -> None:
    """Host the given nodes (configured + active) until SIGINT; with ``stages`` (a path),
    time the decision node's callback stages and write them there as JSON at exit."""
    _realtime(priority)
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter

    from intent_decision.ros.runner import make_executor

    rclpy.init(args=["--ros-args", *_remaps(layout)])
    times = None
    if names == ["echo"]:
        nodes = [_echo_node(layout)]
    else:
        from intent_decision.ros.decision_node import DecisionNode
        from intent_decision.ros.planner_node import PlannerNode
        from intent_decision.ros.predictor_node import PredictorNode

        params = [
            Parameter("checkpoint", value=ckpt),
            Parameter("scenario", value=SCENARIO),
            Parameter("backend", value=backend),
        ]

        class NoModelNode(DecisionNode):
            """decision_node answering every accepted state with maneuver 0, no model."""

            def _on_state(self, sm) -> None:
                self._answer(sm, 0, 0)

        cls = {
            "predictor": PredictorNode,
            "planner": PlannerNode,
            "decision": DecisionNode,
            "noop": NoModelNode,
        }
        nodes = [cls[n](parameter_overrides=params) for n in names]
        for n in nodes:
            n.trigger_configure()
            n.trigger_activate()
        times = _time_stages(nodes[0]) if stages else None
    ex = make_executor(executor_kind, 2)
    for n in nodes:
        ex.add_node(n)
    try:
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if times is not None:
            with open(stages, "w") as f:
                json.dump(times, f)
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()


def _time_stages(node) -> dict[str, list[float]]:
    """Wrap decision_node ``node``'s callback stages with timers: ``{stage: [ms]}``.

    decode: the state's CDR decoded and checked (``accept_states``); histories: the SV
    histories (the decision pipeline's ``observe``); model: from the histories to the
    answer (predictor, policy, held maneuver, safety layer); answer: the maneuver
    published; to answer: the callback from its start to the maneuver published.
    """
    from intent_decision.ros import agent_node

    times: dict[str, list[float]] = {s: [] for s in STAGES}
    marks: dict[str, float] = {}
    clock = time.perf_counter

    def timed(fn, stage, before=None, after=None):
        def run(*args, **kwargs):
            t0 = clock()
            if before:
                marks[before] = t0
            out = fn(*args, **kwargs)
            t1 = clock()
            if after:
                marks[after] = t1
            times[stage].append((t1 - t0) * 1e3)
            return out

        return run

    # _intake looks accept_states up in agent_node's namespace; the pipeline (made at
    # configure) calls its own observe
    agent_node.accept_states = timed(agent_node.accept_states, "decode", before="start")
    pipeline = node.pipeline
    pipeline.observe = timed(pipeline.observe, "histories", after="histories")
    answer = timed(node._answer, "answer", before="answer", after="answered")

    def answer_and_mark(*args, **kwargs):
        out = answer(*args, **kwargs)
        times["model"].append((marks["answer"] - marks["histories"]) * 1e3)
        times["to answer"].append((marks["answered"] - marks["start"]) * 1e3)
        return out

    node._answer = answer_and_mark
    return times


def _echo_node(layout: str):
    """The bare reference: a node that publishes back every PointCloud2 it receives."""
    import gc

    import rclpy
    from sensor_msgs.msg import PointCloud2

    from intent_decision.ros import contracts as c

    node = rclpy.create_node("bench_echo")
    ping, pong = _topics(layout)
    pub = node.create_publisher(PointCloud2, pong, c.QOS_RELIABLE)
    node.create_subscription(PointCloud2, ping, pub.publish, c.QOS_RELIABLE)
    gc.collect()
    gc.freeze()  # as the nodes do after configure
    return node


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


def _probe_node(layouts: list[str]) -> tuple:
    """The probe's node, its publisher of states per layout and ``{(layout, stamp): when
    the answer arrived}``, filled by its subscriptions to the answers."""
    import rclpy
    from sensor_msgs.msg import Joy, PointCloud2

    from intent_decision.ros import contracts as c

    probe = rclpy.create_node("latency_probe")
    got: dict[tuple[str, int], float] = {}
    pubs = {}
    for layout in layouts:
        request, answer = _topics(layout)
        pubs[layout] = probe.create_publisher(PointCloud2, request, c.QOS_RELIABLE)
        if layout == "bare":
            probe.create_subscription(
                PointCloud2,
                answer,
                lambda m, lay=layout: got.__setitem__(
                    (lay, c.stamp_to_ns(m.header.stamp)), time.perf_counter()
                ),
                c.QOS_RELIABLE,
            )
        else:
            probe.create_subscription(
                Joy,
                answer,
                lambda m, lay=layout: got.__setitem__(
                    (lay, c.msg_to_maneuver(m)[0]), time.perf_counter()
                ),
                c.QOS_COMMAND,
            )
    return probe, pubs, got


def _probe(
    layouts: list[str], steps: int, repeats: int, priority: int = 0
) -> dict[str, list[np.ndarray]]:
    """``{layout: [latencies [ms] of each repeat]}``, the layouts interleaved step by step."""
    _realtime(priority)
    import gc

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from intent_decision.ros import contracts as c

    rclpy.init()
    probe, pubs, got = _probe_node(layouts)
    ex = SingleThreadedExecutor()
    ex.add_node(probe)
    end = time.monotonic() + 180.0

    def ready() -> bool:
        return all(
            pubs[lay].get_subscription_count() >= SUBSCRIBERS[lay]
            and probe.count_publishers(_topics(lay)[1]) >= 1
            for lay in layouts
        )

    while not ready() and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    if not ready():
        raise RuntimeError("the servers did not come up within 180 s")
    gc.collect()
    gc.freeze()  # as the nodes do after configure: no 0.1 s full collections mid-run
    t_settle = time.monotonic() + 1.0
    while time.monotonic() < t_settle:
        ex.spin_once(timeout_sec=0.05)
    out: dict[str, list[np.ndarray]] = {lay: [] for lay in layouts}
    stamp, k = 1_000_000_000, 0
    for _ in range(repeats):
        lat: dict[str, list[float]] = {lay: [] for lay in layouts}
        for i in range(steps + 20):
            stamp += 200_000_000
            for layout in layouts:
                msg = c.table_to_states(_table(k), stamp, 0, k)
                t0 = time.perf_counter()
                pubs[layout].publish(msg)
                deadline = t0 + 5.0
                key = (layout, stamp)
                while key not in got and time.perf_counter() < deadline:
                    ex.spin_once(timeout_sec=0.1)
                if key not in got:
                    raise RuntimeError(f"{layout}: no answer for stamp {stamp} within 5 s")
                if i >= 20:  # warm-up
                    lat[layout].append((got.pop(key) - t0) * 1e3)
                else:
                    got.pop(key)
            k += 1
        for layout in layouts:
            out[layout].append(np.array(lat[layout]))
    probe.destroy_node()
    rclpy.try_shutdown()
    return out


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument(
        "--layout",
        default="bare,separate,fused",
        help=f"comma-separated, of {', '.join(LAYOUTS)} (default: bare,separate,fused)",
    )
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
    ap.add_argument(
        "--stages",
        action="store_true",
        help="time the fused layout's callback stage by stage in its process",
    )
    ap.add_argument("--note", default="", help="appended to the header line (e.g. the load)")
    ap.add_argument("--serve", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--serve-layout", default="separate", help=argparse.SUPPRESS)
    ap.add_argument("--serve-stages", default="", help=argparse.SUPPRESS)
    return ap


def main() -> None:
    ap = _parser()
    args = ap.parse_args()
    os.environ.setdefault("ROS_DOMAIN_ID", "71")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if args.serve:
        _serve(
            args.serve.split(","),
            args.checkpoint,
            args.executor,
            args.rt_priority,
            args.backend,
            args.serve_layout,
            args.serve_stages,
        )
        return
    layouts = [lay for lay in args.layout.split(",") if lay]
    bad = [lay for lay in layouts if lay not in LAYOUTS]
    if bad or not layouts:
        ap.error(f"--layout: unknown {bad}; choose from {', '.join(LAYOUTS)}")
    from intent_decision.ros.stack import make_untrained_checkpoint
    from intent_decision.ros.stack_run import stop_processes

    ckpt = args.checkpoint or str(make_untrained_checkpoint(tempfile.mkdtemp() + "/a.pt", SCENARIO))
    serve = [sys.executable, __file__, "--checkpoint", ckpt, "--executor", args.executor]
    serve += ["--rt-priority", str(args.rt_priority), "--backend", args.backend]
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(
        f"# {time.strftime('%Y-%m-%dT%H:%M:%S%z')} load: {load}"
        + (f" ({args.note})" if args.note else ""),
        flush=True,
    )
    stages = os.path.join(tempfile.mkdtemp(), "stages.json") if args.stages else ""
    procs = [
        subprocess.Popen(
            [*serve, "--serve", group, "--serve-layout", layout]
            + (["--serve-stages", stages] if stages and layout == "fused" else [])
        )
        for layout in layouts
        for group in GROUPS[layout]
    ]
    try:
        runs = _probe(layouts, args.steps, args.repeats, args.rt_priority)
    finally:
        stop_processes(procs)
    _report(args, layouts, runs, stages)


def _report(args: argparse.Namespace, layouts: list[str], runs: dict, stages: str) -> None:
    """Per layout each repeat's and the summary's latencies, the fused callback's stages
    (``--stages``), and the ratios to the bare round trip with their targets."""
    summary: dict[str, tuple[float, float]] = {}
    for layout in layouts:
        med, p99 = [], []
        for r, lat in enumerate(runs[layout]):
            med.append(float(np.median(lat)))
            p99.append(float(np.percentile(lat, 99)))
            print(
                f"{layout} repeat {r}: median {med[-1]:.2f} ms, p99 {p99[-1]:.2f} ms, "
                f"max {lat.max():.2f} ms"
            )
        summary[layout] = (float(np.median(med)), float(np.median(p99)))
        print(
            f"state -> maneuver over DDS, 8 SVs, {args.steps} steps x {args.repeats}, layout "
            f"{layout}, executor {args.executor}, rt priority {args.rt_priority}, "
            f"backend {args.backend}: median {summary[layout][0]:.2f} ms, "
            f"p99 {summary[layout][1]:.2f} ms (medians over repeats)"
        )
    if stages and os.path.exists(stages):
        with open(stages) as f:
            times = json.load(f)
        warm = 20 * (args.repeats + 1)  # leave out the first steps, as the probe does
        print(
            "fused callback stages in its process, medians: "
            + ", ".join(f"{s} {np.median(times[s][warm:]):.3f} ms" for s in STAGES)
        )
    if "bare" in summary:
        bm, bp = summary["bare"]
        targets = {
            "fused": (("median", 0, 1.3), ("p99", 1, 1.5)),
            "separate": (("median", 0, 2.0),),
            "one": (("median", 0, 2.0),),
        }
        for layout in layouts:
            if layout == "bare":
                continue
            m, p = summary[layout]
            checks = []
            for what, i, limit in targets.get(layout, ()):
                ratio = summary[layout][i] / (bm, bp)[i]
                checks.append(
                    f"{what} {ratio:.2f}x <= {limit}x: {'met' if ratio <= limit else 'missed'}"
                )
            print(
                f"ratio to bare ({bm:.2f} / {bp:.2f} ms): {layout} median {m / bm:.2f}x, "
                f"p99 {p / bp:.2f}x; " + "; ".join(checks)
            )


if __name__ == "__main__":
    main()
