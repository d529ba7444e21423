"""Bring-up of the nodes (no ros2 launch): processes by default, or one executor.

Layouts: ``split`` (default) runs predictor_node and planner_node, ``fused`` runs
decision_node (both in one process and one callback) instead; sim_bridge and trainer in
both. The supervisor (this process) drives the lifecycle nodes through configure ->
activate (``lifecycle_msgs/srv/ChangeState``; they run with ``autostart:=false``), records
the contract topics into a bag (:class:`bags.Recorder`, a node and executor thread of its
own), starts the bridge last, prints each episode's outcome and the summary, and shuts
down in an order that loses nothing: the bridge exits once its reliable messages are
acknowledged, the recorder drains its queues and waits for every recorded state's
answers, then the other nodes stop, the recorder drains again and the bag is closed.
What the bag still misses is counted per topic (sequence holes, and the messages the end
events say were published) and reported in the summary and on /diagnostics.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from intent_decision.ros import contracts

NODES = ("predictor", "planner", "trainer")
LAYOUTS = {"split": NODES, "fused": ("decision", "trainer")}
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


def make_untrained_checkpoint(path: str | Path, scenario: str, seed: int = 0) -> Path:
    """A freshly initialised agent checkpoint (stand-in until trained weights ship)."""
    import torch

    from intent_decision.learning.config import JointPPOConfig
    from intent_decision.learning.joint_ppo import _scenario_info
    from intent_decision.models.checkpoint import save_checkpoint
    from intent_decision.models.networks import IntentModel

    torch.manual_seed(seed)
    n_svs, dt, state_matrix = _scenario_info(scenario)
    # the model a default training run builds for the scenario
    model = IntentModel(JointPPOConfig(scenario=scenario).model_config(n_svs, dt))
    return save_checkpoint(
        path,
        model,
        scenario=scenario,
        method="ours",
        state_matrix=state_matrix,
        training={"note": "untrained (random init) stand-in"},
    )


def stop_processes(procs: list[subprocess.Popen], timeout: float = 10.0) -> None:
    """Ctrl-C each still-running process (in the given order), then wait; kill stragglers."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()


def load_stack_config(path: str | None) -> dict:
    """The ``stack:`` section plus per-node ``ros__parameters`` of a demo-style YAML."""
    if not path:
        return {}
    data = yaml.safe_load(Path(path).read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping")
    return data


def _params_file(
    config: dict, overrides: dict[str, dict], out: Path, nodes: tuple[str, ...] = NODES
) -> Path:
    """Write a ROS params YAML (node: ros__parameters) merging config and overrides.

    decision_node takes the predictor's, then the planner's, then its own section (the
    fused node runs with the settings of the pair it replaces)."""
    sections = {"decision": ("predictor", "planner", "decision")}
    params: dict[str, dict] = {}
    for node in ("sim_bridge", *nodes):
        p: dict = {}
        for section in sections.get(node, (node,)):
            p.update((config.get(section) or {}).get("ros__parameters", {}))
        p.update(overrides.get(node, {}))
        params[node] = {"ros__parameters": p}
    out.write_text(yaml.safe_dump(params))
    return out


class Supervisor:
    """Lifecycle client + event listener in its own node; the bag's recorder in another."""

    def __init__(self, node, recorder=None, nodes: tuple[str, ...] = NODES) -> None:
        from lifecycle_msgs.srv import ChangeState
        from std_msgs.msg import String

        self.node = node
        self.results: list[dict] = []
        self.run_complete = threading.Event()
        self.recorder = recorder
        self._recorded: dict[str, set[int]] = {
            t: set()
            for t in (contracts.TOPIC_STATES, contracts.TOPIC_INTENTIONS, contracts.TOPIC_MANEUVER)
        }
        self._clients = {n: node.create_client(ChangeState, f"/{n}/change_state") for n in nodes}
        node.create_subscription(
            String, contracts.TOPIC_EPISODE_EVENTS, self._on_event, contracts.QOS_EVENTS
        )
        if recorder is not None:
            recorder.on_message = self._record

    def _record(self, topic: str, raw: bytes) -> None:
        """Called by the recorder (under its lock) for every message it wrote."""
        if topic in self._recorded:
            stamp = _cdr_header_stamp_ns(raw)
            if stamp is not None:
                self._recorded[topic].add(stamp)

    def unanswered(self) -> int:
        """Recorded states still lacking their recorded intentions or maneuver."""
        if self.recorder is None:
            return 0
        with self.recorder.lock:
            states = self._recorded[contracts.TOPIC_STATES]
            return len(states - self._recorded[contracts.TOPIC_INTENTIONS]) + len(
                states - self._recorded[contracts.TOPIC_MANEUVER]
            )

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until the recorder's queues are drained and every recorded state has its
        intentions and maneuver in the bag.

        The planner also answers each episode's terminal state (the bridge ignores it), and
        those last answers are still in flight when ``run_complete`` arrives; shutting the
        nodes down before they are recorded would cut them from the bag.
        """
        if self.recorder is None:
            return True
        end = time.monotonic() + timeout
        self.recorder.wait_idle(0.3, timeout)
        while self.unanswered() and time.monotonic() < end:
            time.sleep(0.02)
        self.recorder.wait_idle(0.3, max(0.0, end - time.monotonic()))
        return self.unanswered() == 0

    def expected_counts(self) -> dict[str, int]:
        """What the bridge published and the answers it asked for, from the end events:
        per episode ``steps + 1`` states (the terminal one included), one ``/clock`` per
        state + the one before the first, ``steps + 2`` events + ``run_complete``; one
        intentions and one maneuver message per state."""
        states = sum(int(r["steps"]) + 1 for r in self.results)
        return {
            contracts.TOPIC_STATES: states,
            contracts.TOPIC_CLOCK: states + 1,
            contracts.TOPIC_EPISODE_EVENTS: sum(int(r["steps"]) + 2 for r in self.results) + 1,
            contracts.TOPIC_INTENTIONS: states,
            contracts.TOPIC_MANEUVER: states,
        }

    def _on_event(self, msg) -> None:
        try:
            ev = contracts.msg_to_event(msg)
        except contracts.ContractError:
            return
        if ev["event"] != "end":
            return
        if ev.get("outcome") == "run_complete":
            self.run_complete.set()
            return
        if any(r["episode"] == ev["episode"] for r in self.results):
            return
        self.results.append(ev)
        print(
            f"episode {ev['episode']:3d}  seed {ev['seed']:6d}  {ev['outcome']:9s}  "
            f"t={ev['time']:6.1f} s  steps={ev['steps']:4d}  return={ev['return']:8.3f}",
            flush=True,
        )

    def transition(self, node: str, label: str, timeout: float = 60.0) -> bool:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        ids = {
            "configure": Transition.TRANSITION_CONFIGURE,
            "activate": Transition.TRANSITION_ACTIVATE,
            "deactivate": Transition.TRANSITION_DEACTIVATE,
            "cleanup": Transition.TRANSITION_CLEANUP,
        }
        client = self._clients[node]
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f"{node}: lifecycle service not available after {timeout} s")
        req = ChangeState.Request()
        req.transition.id = ids[label]
        future = client.call_async(req)
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            time.sleep(0.01)
        return bool(future.done() and future.result().success)


def _cdr_header_stamp_ns(raw: bytes) -> int | None:
    """``header.stamp`` [ns] of a CDR message whose first field is a std_msgs/Header."""
    import struct

    if len(raw) < 12 or raw[1] not in (0, 1):
        return None
    sec, nsec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
    return sec * 1_000_000_000 + nsec


def summarize_results(results: list[dict], scenario: str) -> dict:
    """The evaluation summary of end events (the same summarize as ``evaluate``)."""
    from intent_decision.ros.replay import episode_results, summary_of

    return summary_of(episode_results(results), scenario)


def _new_run_dir(base: Path) -> Path:
    """``base``, or ``base-1``, ``base-2``, ... when a stack started in the same second."""
    base.parent.mkdir(parents=True, exist_ok=True)
    for k in range(1000):
        path = base if k == 0 else base.with_name(f"{base.name}-{k}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise RuntimeError(f"cannot create a run directory next to {base}")


@dataclass(frozen=True)
class StackSettings:
    """What one closed-loop run uses: the arguments of :func:`run_stack`, else the
    config's ``stack:`` section, else the defaults."""

    scenario: str
    episodes: int
    seed: int
    bag: str | None  # None: ``<run_dir>/bag``; '': no bag
    layout: str
    nodes: tuple[str, ...]
    checkpoint: Path


def stack_settings(
    config: dict,
    *,
    scenario: str | None = None,
    checkpoint: str | None = None,
    episodes: int | None = None,
    seed: int | None = None,
    bag: str | None = None,
    layout: str | None = None,
) -> StackSettings:
    """The run's settings, checked: a known layout and a checkpoint that exists and fits
    the scenario (a one-line error otherwise, before anything starts)."""
    from intent_decision.models.runtime import load_runtime
    from intent_decision.ros.checkpoints import resolve_checkpoint

    stack_cfg = dict(config.get("stack") or {})
    scenario = scenario or stack_cfg.get("scenario", "straight_road")
    episodes = int(episodes if episodes is not None else stack_cfg.get("episodes", 3))
    seed = int(seed if seed is not None else stack_cfg.get("seed", 0))
    bag = bag if bag is not None else stack_cfg.get("bag")
    layout = layout or stack_cfg.get("layout", "split")
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {sorted(LAYOUTS)}, got {layout!r}")
    # default: the shipped runtime weights the nodes load by default (no torch in them)
    ckpt = checkpoint or stack_cfg.get("checkpoint") or resolve_checkpoint("", scenario)
    ckpt_path = Path(ckpt)
    if not ckpt_path.is_file():
        raise FileNotFoundError(
            f"checkpoint not found: {ckpt} (train one with `intent-decision train --scenario "
            f"{scenario} ...` or pass --checkpoint)"
        )
    # fail early with a one-line mismatch error
    if ckpt_path.suffix == ".npz":
        load_runtime(ckpt_path, scenario)
    else:
        from intent_decision.models.checkpoint import load_checkpoint

        load_checkpoint(ckpt_path, scenario)
    return StackSettings(
        scenario=scenario,
        episodes=episodes,
        seed=seed,
        bag=bag,
        layout=layout,
        nodes=LAYOUTS[layout],
        checkpoint=ckpt_path,
    )


def _node_overrides(
    config: dict, s: StackSettings, run_dir: Path, bag: str, bridge_overrides: dict | None
) -> dict[str, dict]:
    """The parameters the supervisor sets on each node over the config's: the run's
    checkpoint, scenario and sim time, ``autostart:=false`` (the supervisor brings the
    nodes up), the bridge's episodes in lockstep and the subscribers it waits for."""
    agent_params = {
        "checkpoint": str(s.checkpoint),
        "scenario": s.scenario,
        "use_sim_time": True,
        "autostart": False,  # the supervisor brings them up
    }
    overrides = {
        "sim_bridge": {
            "scenario": s.scenario,
            "episodes": s.episodes,
            "seed": s.seed,
            "mode": "lockstep",
            "wait_for_subscribers": len(s.nodes) + (1 if bag else 0),
            "overrides": json.dumps(bridge_overrides or {}),
            "autostart": False,  # configured beside the others, activated after them
        },
        "predictor": dict(agent_params),
        "planner": dict(agent_params),
        "decision": dict(agent_params),
        "trainer": {
            **agent_params,
            "checkpoint": str(_trainable(s.checkpoint)),
            "output_dir": str(run_dir / "trainer"),
            "reload_nodes": ",".join(n for n in s.nodes if n != "trainer"),
        },
    }
    if "reload_nodes" in ((config.get("trainer") or {}).get("ros__parameters") or {}):
        del overrides["trainer"]["reload_nodes"]  # the config's own choice
    return overrides


def _trainable(checkpoint: Path) -> Path:
    """The checkpoint the trainer learns from: ``checkpoint``, or for runtime weights
    (``.npz``, what the inference nodes run) the ``.pt`` they were exported from, beside
    them (the trainer's reloads then swap its new weights into the nodes' engines)."""
    pt = checkpoint.with_suffix(".pt")
    return pt if checkpoint.suffix == ".npz" and pt.is_file() else checkpoint


def _stack_env(domain_id: int | None) -> dict[str, str]:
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


class _StackRun:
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


def _print_report(
    config: dict, s: StackSettings, bag: str, bag_report: dict, summary: dict, wall_s: float
) -> None:
    """The summary lines: the metrics, the bag's counts and the in-process command that
    gives the same numbers."""
    from intent_decision.evaluation.metrics import format_summary

    print(f"summary ({wall_s:.1f} s wall): {format_summary(summary)}", flush=True)
    if bag_report:
        counts = ", ".join(f"{t} {n}" for t, n in bag_report["recorded"].items())
        print(f"bag: {bag} ({counts}; missing {sum(bag_report['missing'].values())})", flush=True)
    deciding = (config.get("planner" if s.layout == "split" else "decision") or {}).get(
        "ros__parameters"
    ) or {}
    policy = f"shield:{s.checkpoint}" if deciding.get("shield") else str(s.checkpoint)
    print(
        f"same numbers in process: intent-decision evaluate --scenario {s.scenario} "
        f"--policy {policy} --episodes {s.episodes} --seed {s.seed}",
        flush=True,
    )


def _print_start(s: StackSettings, run_dir: Path) -> None:
    """The first line: what runs, what starts, where the logs go."""
    print(
        f"stack: {s.scenario}, {s.episodes} episodes from seed {s.seed}, checkpoint "
        f"{s.checkpoint}, lockstep, layout {s.layout}; starting "
        f"{', '.join([*s.nodes, 'sim_bridge'])} (logs in {run_dir})",
        flush=True,
    )


def run_stack(
    *,
    config_path: str | None = None,
    scenario: str | None = None,
    checkpoint: str | None = None,
    episodes: int | None = None,
    seed: int | None = None,
    bag: str | None = None,
    processes: bool = True,
    domain_id: int | None = None,
    bridge_overrides: dict | None = None,
    quiet: bool = False,
    timeout_s: float = 3600.0,
    layout: str | None = None,
    run_dir: str | None = None,
) -> dict:
    """Run the closed loop; returns ``{"results": [...], "summary": {...}, "bag": path,
    "bag_report": {"recorded": {topic: n}, "missing": {topic: n}}, "run_dir": ...}``.

    ``layout``: ``split`` (predictor_node + planner_node, the default) or ``fused``
    (decision_node); default: the config's ``stack: layout:``, else ``split``.
    ``run_dir``: where the node logs, the parameters file and (without ``bag``) the bag go
    (created; default: a new ``runs/stack/<date-time>``).
    """
    config = load_stack_config(config_path)
    s = stack_settings(
        config,
        scenario=scenario,
        checkpoint=checkpoint,
        episodes=episodes,
        seed=seed,
        bag=bag,
        layout=layout,
    )
    if run_dir is None:
        run_dir = _new_run_dir(Path("runs") / "stack" / time.strftime("%Y%m%d-%H%M%S"))
    else:
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
    bag = s.bag if s.bag is not None else str(run_dir / "bag")
    overrides = _node_overrides(config, s, run_dir, bag, bridge_overrides)
    params = _params_file(config, overrides, run_dir / "params.yaml", s.nodes)
    stream_qos = str(
        ((config.get("sim_bridge") or {}).get("ros__parameters") or {}).get(
            "stream_qos", "reliable"
        )
    )
    if not quiet:
        _print_start(s, run_dir)
    stack = _StackRun(params, run_dir, s.nodes, bag, stream_qos, processes, _stack_env(domain_id))
    t_start = time.monotonic()
    try:
        stack.run(s, quiet, timeout_s)
    finally:
        bag_report = stack.close()
    results = sorted(stack.sup.results, key=lambda r: r["episode"])
    summary = summarize_results(results, s.scenario)
    missing = {t: n for t, n in bag_report.get("missing", {}).items() if n}
    if missing:
        print(
            "warning: messages missing from the bag: "
            + ", ".join(f"{t} {n}" for t, n in missing.items())
            + f" (recorded: {bag_report['recorded']})",
            file=sys.stderr,
            flush=True,
        )
    if not quiet:
        _print_report(config, s, bag, bag_report, summary, time.monotonic() - t_start)
    return {
        "results": results,
        "summary": summary,
        "bag": bag,
        "bag_report": bag_report,
        "layout": s.layout,
        "run_dir": str(run_dir),
    }
