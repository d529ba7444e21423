"""``intent-decision stack | record | replay``: the ROS 2 sub-commands."""

from __future__ import annotations

import argparse
import json

from intent_decision.cli_args import Command, add_commands, forwarded


def register(subparsers) -> None:
    """Add ``stack``, ``record`` and ``replay`` to the CLI."""
    add_commands(subparsers, STACK, RECORD, REPLAY)


def _stack_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="stack YAML (e.g. config/demo.yaml)")
    p.add_argument(
        "--scenario", default=None, help="scenario (default: the config's, else straight_road)"
    )
    p.add_argument(
        "--checkpoint",
        default=None,
        help=(
            "agent checkpoint, .pt or .npz runtime weights (default: the shipped runtime "
            "weights checkpoints/<scenario>/<method>_seed1.npz: ours on the roundabout, "
            "ours_plan elsewhere)"
        ),
    )
    p.add_argument("--episodes", type=int, default=None, help="episodes (default: the config's)")
    p.add_argument("--seed", type=int, default=None, help="first evaluation seed")
    p.add_argument(
        "--bag",
        default=None,
        help="bag directory to record ('' = none; default: RUN_DIR/bag)",
    )
    p.add_argument(
        "--run-dir",
        default=None,
        help="where the node logs, their parameters file and the bag go (default: a new "
        "runs/stack/<date-time>)",
    )
    p.add_argument(
        "--layout",
        choices=("split", "fused"),
        default=None,
        help="split: predictor_node + planner_node (default); fused: decision_node "
        "(both in one process and callback); default: the config's stack: layout:",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--processes",
        dest="processes",
        action="store_true",
        default=True,
        help="one process per node (default)",
    )
    g.add_argument(
        "--single-process",
        dest="processes",
        action="store_false",
        help="all nodes in one process / executor",
    )


def _record_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", help="bag directory to create")
    p.add_argument(
        "--storage", choices=("mcap", "sqlite3"), default="mcap", help="rosbag2 storage format"
    )
    p.add_argument("--duration", type=float, default=0.0, help="seconds (0 = until Ctrl-C)")
    p.add_argument(
        "--stream-qos",
        choices=("reliable", "sensor_data"),
        default="reliable",
        help="the publishers' stream_qos of states/intentions (sensor_data: best effort)",
    )


def _replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="the bag: a directory (rosbag2) or an .mcap / .db3 file")
    p.add_argument(
        "--checkpoint",
        default=None,
        help="a .pt checkpoint (or .npz runtime weights) whose predictor is scored, and "
        "whose planner is unless --policy names another",
    )
    p.add_argument(
        "--policy",
        default=None,
        help="the planner to score against the recorded maneuvers, as evaluate --policy "
        "takes a checkpoint: CKPT.pt, CKPT.npz or shield:CKPT[,options] (e.g. what "
        "planner_node ran with shield:=true)",
    )
    p.add_argument(
        "--scenario",
        default=None,
        help="the bag's scenario (default: the one its first episode start names, else "
        "straight_road); checkpoints of another scenario are refused",
    )
    p.add_argument("--republish", action="store_true", help="republish with recorded timing")
    p.add_argument("--rate", type=float, default=1.0, help="republish speed factor")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def _stack(args: argparse.Namespace) -> int:
    from intent_decision.ros.stack import run_stack

    names = ("scenario", "checkpoint", "episodes", "seed", "bag", "processes", "layout", "run_dir")
    run_stack(**forwarded(args, *names, config_path="config"))
    return 0


def record(
    out: str, storage: str = "mcap", duration: float = 0.0, stop=None, stream_qos="reliable"
) -> dict:
    """Subscribe to every contract topic and write a bag (:class:`bags.Recorder`: keep-all
    queues, misses counted per topic); returns ``{"recorded": ..., "missing": ...}``."""
    import signal
    import threading
    import time

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from intent_decision.ros import bags

    writer = bags.BagWriter(out, storage)
    # Ctrl-C / SIGTERM end the loop, not the ROS context: what is queued is written first
    interrupted = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: interrupted.set())
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("bag_recorder")
    recorder = bags.Recorder(node, writer, stream_qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + duration if duration > 0 else float("inf")
    try:
        while (
            rclpy.ok()
            and time.monotonic() < end
            and not interrupted.is_set()
            and not (stop and stop.is_set())
        ):
            executor.spin_once(timeout_sec=0.05)
        # Ctrl-C / the end: write what is still queued before closing
        drain_end = time.monotonic() + 2.0
        while rclpy.ok() and time.monotonic() < drain_end:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - recorder.last_message > 0.2:
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        report = recorder.close()
        node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return report


def _record(args: argparse.Namespace) -> int:
    import sys

    report = record(args.out, args.storage, args.duration, stream_qos=args.stream_qos)
    print(f"wrote {args.out}: " + ", ".join(f"{t}={n}" for t, n in report["recorded"].items()))
    missing = {t: n for t, n in report["missing"].items() if n}
    if missing:
        print(
            "warning: missing from the bag: " + ", ".join(f"{t}={n}" for t, n in missing.items()),
            file=sys.stderr,
        )
    return 0


def _replay(args: argparse.Namespace) -> int:
    from intent_decision.ros.replay import analyse_bag, republish

    rep = analyse_bag(args.bag, args.scenario, args.checkpoint, args.policy or args.checkpoint)
    if not rep["counts"]:
        why = "; ".join(rep["problems"]) or "no messages"
        raise ValueError(f"nothing readable in {args.bag}: {why}")
    if args.json:
        print(json.dumps(rep, indent=2, default=str))
    else:
        for p in rep["problems"]:
            print(f"problem: {p}")
        for t in rep["unknown_topics"]:
            print(f"unknown topic (ignored): {t}")
        for ep in rep["episodes"]:
            print(
                f"episode seed {ep['seed']}: {ep['outcome']} t={ep['time']:.1f} s "
                f"steps={ep['steps']}"
            )
        print("summary: " + json.dumps(rep["summary"], default=str))
        if "prediction" in rep:
            print("prediction: " + json.dumps(rep["prediction"]))
        if "agreement" in rep:
            print("planner agreement: " + json.dumps(rep["agreement"]))
    if args.republish:
        n = republish(args.bag, args.rate)
        print(f"republished {n} messages")
    return 0


STACK = Command(
    "stack",
    help="run the ROS 2 stack in lockstep",
    description=(
        "Run sim_bridge_node, predictor_node and planner_node (or decision_node) as "
        "separate processes over DDS on localhost, in lockstep, for EPISODES episodes; "
        "print each episode's outcome and the summary (the metrics of evaluate on the "
        "same seeds) and record a bag. Each node's log is written beside the bag, in "
        "the run directory (--run-dir; default a new runs/stack/<date-time>)."
    ),
    arguments=_stack_arguments,
    run=_stack,
)
RECORD = Command(
    "record",
    help="record the contract topics into a bag",
    description=(
        "Record the contract topics (vehicle_states, intentions, maneuver, "
        "episode_events, /clock, /diagnostics) of a running stack into a rosbag2 bag, "
        "with keep-all subscriptions; Ctrl-C writes what is still queued and closes the "
        "bag; what was missed is reported per topic."
    ),
    arguments=_record_arguments,
    run=_record,
)
REPLAY = Command(
    "replay",
    help="evaluate (and republish) a recorded bag",
    description=(
        "Evaluate a rosbag2 bag offline (mcap or sqlite3; a bag directory with its "
        "metadata.yaml, or a single .mcap / .db3 file; split bags, compressed chunks or "
        "files, bags written by other tools): the episodes' outcomes and Table II "
        "metrics from episode_events, and with --checkpoint the predictor's ADE/FDE "
        "[m] on vehicle_states beside constant velocity and the planner's agreement "
        "with the recorded maneuvers. A damaged bag is read as far as it goes (the "
        "report lists the problems); a missing path, or a bag with nothing readable, "
        "exits with status 2."
    ),
    arguments=_replay_arguments,
    run=_replay,
    show_defaults=True,
)
