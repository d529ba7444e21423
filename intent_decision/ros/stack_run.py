"""The ROS side of one stack run in this process (:class:`StackRun`): the supervisor's and
the recorder's nodes and executors, and the nodes of the stack, each a process of its own
(:data:`CONSOLE`) or a node in this process (:data:`CLASSES`), stopped in an order that
loses nothing (:func:`stop_processes`).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from intent_decision.ros.stack_config import StackSettings
from intent_decision.ros.supervisor import Supervisor

CONSOLE = {
    "sim_bridge": "intent_decision.ros.sim_bridge_node",
    "predictor": "intent_decision.ros.predictor_node",
    "planner": "intent_decision.ros.planner_node",
    "decision": "intent_decision.ros.decision_node",
    "trainer": "intent_decision.ros.trainer_node",
}
CLASSES = {
    "sim_bridge": "SimBridgeNode",
    "predictor": "PredictorNode",
    "planner": "PlannerNode",
    "decision": "DecisionNode",
    "trainer": "TrainerNode",
}


def stop_processes(
    procs: list[subprocess.Popen], timeout: float = 10.0, sig: int = signal.SIGINT
) -> None:
    """Ctrl-C (or ``sig``) each still-running process (in the given order), then wait
    ``timeout`` [s] for each; kill stragglers."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(sig)
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()


def stack_env(domain_id: int | None) -> dict[str, str]:
    """The node processes' environment (``ROS_DOMAIN_ID``, localhost discovery), also
    set in this process, whose supervisor and recorder must see the same DDS domain."""
    env = dict(os.environ)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.update(
        {k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE") if k in env}
    )
    return env


class StackRun:
    """The ROS side of one run in this process: the supervisor's node and executor, the
    recorder's (with a bag), and the nodes, started as processes or in this process."""

    def __init__(
        self,
        params: Path,
        run_dir: Path,
        nodes: tuple[str, ...],
        bag: str,
        stream_qos: str,
        processes: bool,
        env: dict[str, str],
    ) -> None:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

        from intent_decision.ros import bags

        self.params, self.run_dir, self.nodes = params, run_dir, nodes
        self.processes, self.env = processes, env
        bag_writer = bags.BagWriter(bag) if bag else None
        self.procs: dict[str, subprocess.Popen] = {}
        rclpy.init(args=["--ros-args", "--params-file", str(params)])
        self.sup_node = rclpy.create_node("stack_supervisor")
        self.recorder = self.rec_node = self.rec_executor = None
        if bag_writer is not None:
            self.rec_node = rclpy.create_node("stack_recorder")
            self.recorder = bags.Recorder(self.rec_node, bag_writer, stream_qos)
            self.rec_executor = SingleThreadedExecutor()
            self.rec_executor.add_node(self.rec_node)
        self.sup = Supervisor(self.sup_node, self.recorder, (*nodes, "sim_bridge"))
        self.executor = MultiThreadedExecutor(num_threads=4)
        self.executor.add_node(self.sup_node)
        self.in_proc: list = []
        self._spin = threading.Thread(target=self.executor.spin, daemon=True)
        self._rec_spin = threading.Thread(
            target=self.rec_executor.spin if self.rec_executor is not None else (lambda: None),
            daemon=True,
        )

    def start(self, name: str) -> None:
        """Start node ``name``: a process with its log in the run directory, or a node in
        this process's executor."""
        if self.processes:
            cmd = [sys.executable, "-m", CONSOLE[name], "--ros-args"]
            cmd += ["--params-file", str(self.params)]
            log = open(self.run_dir / f"{name}.log", "w")  # noqa: SIM115
            self.procs[name] = subprocess.Popen(
                cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT
            )
        else:
            import importlib

            from intent_decision.ros.lifecycle import autostart

            node = getattr(importlib.import_module(CONSOLE[name]), CLASSES[name])()
            self.in_proc.append(node)
            self.executor.add_node(node)
            autostart(node)  # none: the supervisor configures and activates each (autostart:=false)

    def run(self, s: StackSettings, quiet: bool, timeout_s: float) -> None:
        """Start the nodes, configure and activate them, start the bridge, wait for the
        run to complete and for its last messages to be recorded."""
        self._spin.start()
        self._rec_spin.start()
        for name in (*self.nodes, "sim_bridge"):
            self.start(name)
        t0 = time.monotonic()

        def bring_up(name: str) -> str | None:  # the failed transition, or None
            labels = ("configure",) if name == "sim_bridge" else ("configure", "activate")
            for label in labels:
                if not self.sup.transition(name, label):
                    return label
            if not quiet:
                state = "configured" if name == "sim_bridge" else "active"
                print(f"stack: {name} {state} ({time.monotonic() - t0:.1f} s)", flush=True)
            return None

        # every node loads its weights, maps and scenario at once, each in its own process;
        # the bridge starts its run (at activate) once the others answer
        names = (*self.nodes, "sim_bridge")
        with concurrent.futures.ThreadPoolExecutor(max_workers=len(names)) as pool:
            failed = dict(zip(names, pool.map(bring_up, names), strict=True))
        failed["sim_bridge"] = failed["sim_bridge"] or (
            None if self.sup.transition("sim_bridge", "activate") else "activate"
        )
        for name, label in failed.items():
            if label is not None:
                raise RuntimeError(f"{name}: lifecycle {label} failed (see {self.run_dir})")
        self._wait_for_run(timeout_s)
        if "sim_bridge" in self.procs:  # it exits once its reliable messages are acknowledged
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.procs["sim_bridge"].wait(timeout=15.0)
        self.sup.flush(timeout=15.0)

    def _wait_for_run(self, timeout_s: float) -> None:
        """Until the bridge's ``run_complete``; raises when the bridge process exits
        without it, or after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        sup = self.sup
        while not sup.run_complete.is_set() and time.monotonic() < end:
            bridge = self.procs.get("sim_bridge")
            if bridge is not None and bridge.poll() is not None and not sup.run_complete.wait(2.0):
                raise RuntimeError(f"sim_bridge exited early (see {self.run_dir}/sim_bridge.log)")
            time.sleep(0.05)
        if not sup.run_complete.is_set():
            raise RuntimeError(f"stack timed out after {timeout_s} s")

    def close(self) -> dict:
        """Stop everything in an order that loses nothing (the processes newest first,
        the recorder drained, then the nodes of this process); the bag's report
        (``{}`` without a bag)."""
        import rclpy

        from intent_decision.ros.lifecycle import shutdown_lifecycle

        bag_report: dict = {}
        stop_processes(list(reversed(list(self.procs.values()))))
        if self.recorder is not None:
            self.recorder.wait_idle(0.3, 5.0)  # what the nodes sent while stopping
            sup = self.sup
            self.recorder.expected = sup.expected_counts() if sup.run_complete.is_set() else {}
            bag_report = self.recorder.close()
        self.executor.shutdown(timeout_sec=1.0)
        if self.rec_executor is not None:
            self.rec_executor.shutdown(timeout_sec=1.0)
        for node in self.in_proc:
            shutdown_lifecycle(node)  # on_shutdown releases what configure made
            node.destroy_node()
        if self.rec_node is not None:
            self.rec_node.destroy_node()
        self.sup_node.destroy_node()
        rclpy.try_shutdown()
        return bag_report
