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

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

from intent_decision.resources import default_checkpoint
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
) -> dict:
    """Run the closed loop; returns ``{"results": [...], "summary": {...}, "bag": path,
    "bag_report": {"recorded": {topic: n}, "missing": {topic: n}}, "run_dir": ...}``.

    ``layout``: ``split`` (predictor_node + planner_node, the default) or ``fused``
    (decision_node); default: the config's ``stack: layout:``, else ``split``.
    """
    import rclpy
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    from intent_decision.ros import bags

    config = load_stack_config(config_path)
    stack_cfg = dict(config.get("stack") or {})
    scenario = scenario or stack_cfg.get("scenario", "straight_road")
    episodes = int(episodes if episodes is not None else stack_cfg.get("episodes", 3))
    seed = int(seed if seed is not None else stack_cfg.get("seed", 0))
    bag = bag if bag is not None else stack_cfg.get("bag")
    layout = layout or stack_cfg.get("layout", "split")
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {sorted(LAYOUTS)}, got {layout!r}")
    nodes = LAYOUTS[layout]
    ckpt = checkpoint or stack_cfg.get("checkpoint") or str(default_checkpoint(scenario))
    ckpt_path = Path(ckpt)
    if not ckpt_path.is_file():
        raise FileNotFoundError(
            f"checkpoint not found: {ckpt} (train one with `intent-decision train --scenario "
            f"{scenario} ...` or pass --checkpoint)"
        )
    from intent_decision.models.checkpoint import load_checkpoint

    load_checkpoint(ckpt_path, scenario)  # fail early with a one-line mismatch error
    run_dir = _new_run_dir(Path("runs") / "stack" / time.strftime("%Y%m%d-%H%M%S"))
    if bag is None:
        bag = str(run_dir / "bag")
    agent_params = {
        "checkpoint": str(ckpt_path),
        "scenario": scenario,
        "use_sim_time": True,
        "autostart": False,  # the supervisor brings them up
    }
    overrides = {
        "sim_bridge": {
            "scenario": scenario,
            "episodes": episodes,
            "seed": seed,
            "mode": "lockstep",
            "wait_for_subscribers": len(nodes) + (1 if bag else 0),
            "overrides": json.dumps(bridge_overrides or {}),
        },
        "predictor": dict(agent_params),
        "planner": dict(agent_params),
        "decision": dict(agent_params),
        "trainer": {
            **agent_params,
            "output_dir": str(run_dir / "trainer"),
            "reload_nodes": ",".join(n for n in nodes if n != "trainer"),
        },
    }
    if "reload_nodes" in ((config.get("trainer") or {}).get("ros__parameters") or {}):
        del overrides["trainer"]["reload_nodes"]  # the config's own choice
    params = _params_file(config, overrides, run_dir / "params.yaml", nodes)
    stream_qos = str(
        ((config.get("sim_bridge") or {}).get("ros__parameters") or {}).get(
            "stream_qos", "reliable"
        )
    )
    env = dict(os.environ)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.update(
        {k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE") if k in env}
    )
    bag_writer = bags.BagWriter(bag) if bag else None
    procs: dict[str, subprocess.Popen] = {}
    rclpy.init(args=["--ros-args", "--params-file", str(params)])
    sup_node = rclpy.create_node("stack_supervisor")
    recorder = rec_node = rec_executor = None
    if bag_writer is not None:
        rec_node = rclpy.create_node("stack_recorder")
        recorder = bags.Recorder(rec_node, bag_writer, stream_qos)
        rec_executor = SingleThreadedExecutor()
        rec_executor.add_node(rec_node)
    sup = Supervisor(sup_node, recorder, nodes)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(sup_node)
    in_proc = []
    spin = threading.Thread(target=executor.spin, daemon=True)
    rec_spin = threading.Thread(
        target=rec_executor.spin if rec_executor is not None else (lambda: None), daemon=True
    )

    def start(name: str) -> None:
        if processes:
            cmd = [sys.executable, "-m", CONSOLE[name], "--ros-args", "--params-file", str(params)]
            log = open(run_dir / f"{name}.log", "w")  # noqa: SIM115
            procs[name] = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        else:
            import importlib

            from intent_decision.ros.common import autostart

            node = getattr(importlib.import_module(CONSOLE[name]), CLASSES[name])()
            in_proc.append(node)
            executor.add_node(node)
            autostart(node)  # the bridge (autostart true); the others wait for configure

    t_start = time.monotonic()
    bag_report: dict = {}
    try:
        spin.start()
        rec_spin.start()
        for name in nodes:
            start(name)
        for name in nodes:
            for label in ("configure", "activate"):
                if not sup.transition(name, label):
                    raise RuntimeError(f"{name}: lifecycle {label} failed (see {run_dir})")
        if not quiet:
            print(
                f"stack: {scenario}, {episodes} episodes from seed {seed}, "
                f"checkpoint {ckpt_path}, lockstep, layout {layout}",
                flush=True,
            )
        start("sim_bridge")
        end = time.monotonic() + timeout_s
        while not sup.run_complete.is_set() and time.monotonic() < end:
            bridge = procs.get("sim_bridge")
            if bridge is not None and bridge.poll() is not None and not sup.run_complete.wait(2.0):
                raise RuntimeError(f"sim_bridge exited early (see {run_dir}/sim_bridge.log)")
            time.sleep(0.05)
        if not sup.run_complete.is_set():
            raise RuntimeError(f"stack timed out after {timeout_s} s")
        if "sim_bridge" in procs:  # it exits once its reliable messages are acknowledged
            with contextlib.suppress(subprocess.TimeoutExpired):
                procs["sim_bridge"].wait(timeout=15.0)
        sup.flush(timeout=15.0)
    finally:
        stop_processes(list(reversed(list(procs.values()))))
        if recorder is not None:
            recorder.wait_idle(0.3, 5.0)  # what the nodes sent while stopping
            recorder.expected = sup.expected_counts() if sup.run_complete.is_set() else {}
            bag_report = recorder.close()
        executor.shutdown(timeout_sec=1.0)
        if rec_executor is not None:
            rec_executor.shutdown(timeout_sec=1.0)
        from intent_decision.ros.common import shutdown_lifecycle

        for node in in_proc:
            shutdown_lifecycle(node)  # on_shutdown releases what configure made
            node.destroy_node()
        if rec_node is not None:
            rec_node.destroy_node()
        sup_node.destroy_node()
        rclpy.try_shutdown()
    results = sorted(sup.results, key=lambda r: r["episode"])
    summary = summarize_results(results, scenario)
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
        from intent_decision.evaluation.metrics import format_summary

        print(
            f"summary ({time.monotonic() - t_start:.1f} s wall): {format_summary(summary)}",
            flush=True,
        )
        if bag_report:
            counts = ", ".join(f"{t} {n}" for t, n in bag_report["recorded"].items())
            print(
                f"bag: {bag} ({counts}; missing {sum(bag_report['missing'].values())})",
                flush=True,
            )
        deciding = (config.get("planner" if layout == "split" else "decision") or {}).get(
            "ros__parameters"
        ) or {}
        policy = f"shield:{ckpt_path}" if deciding.get("shield") else str(ckpt_path)
        print(
            f"same numbers in process: intent-decision evaluate --scenario {scenario} "
            f"--policy {policy} --episodes {episodes} --seed {seed}",
            flush=True,
        )
    return {
        "results": results,
        "summary": summary,
        "bag": bag,
        "bag_report": bag_report,
        "layout": layout,
        "run_dir": str(run_dir),
    }
