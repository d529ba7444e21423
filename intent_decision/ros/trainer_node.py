"""trainer_node (lifecycle): transitions -> joint PPO update -> new checkpoint -> reloads.

Transitions come from the live topics (vehicle states + maneuvers + episode ``step``
events carrying the reward) or from bag files (parameter ``bags``). When ``batch_steps``
transitions are collected, the update of :mod:`intent_decision.learning.transitions` runs
(this node holds no learning logic) in a worker thread, and a checkpoint is written to
``<output_dir>/update_<k>.pt``.

Reload path (the one way new weights reach the other nodes): for each node of
``reload_nodes`` the trainer first sets that node's ``checkpoint`` parameter to the new
file (``/<node>/set_parameters``), then calls ``/<node>/reload`` (std_srvs/Trigger), which
re-reads the ``checkpoint`` parameter. So after an update a node's ``checkpoint``
parameter always names the weights it runs (a restarted node starts again from its launch
parameters, not from the trainer's latest file). The reload answers (``reloaded <path>
(weights crc32 <crc>)``) are logged and published on /diagnostics (``reload/<node>``),
next to ``updates`` and ``last_checkpoint``; predictor and planner publish
``weights_crc32`` of the weights they run.

Lifecycle (as ros2/demos' lifecycle_py talker): ``on_configure`` reads every parameter,
loads the checkpoint and makes the subscriptions and the reload clients;
``on_activate`` starts processing and reads the ``bags`` in a thread of their own (the
activate callback returns at once; :attr:`bags_read` is set when they are all read);
``on_deactivate`` stops that reading at the next record; ``on_cleanup`` /
``on_shutdown`` stop it, wait for a running update and release the subscriptions,
clients, the /diagnostics publisher and the checkpoint.
"""

from __future__ import annotations

import threading
import time

from rcl_interfaces.srv import SetParameters
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import Joy, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from intent_decision.ros import contracts
from intent_decision.ros.checkpoints import resolve_checkpoint
from intent_decision.ros.diagnostics import DropCounter
from intent_decision.ros.intake import decoded
from intent_decision.ros.lifecycle import LifecycleShell, destroy_entities
from intent_decision.ros.parameters import DEFAULT_SCENARIO, declare, declare_autostart
from intent_decision.ros.runner import run_node


class TrainerNode(LifecycleShell, LifecycleNode):
    CONFIG_NAME = "trainer"  # defaults: config/trainer.yaml

    def __init__(self, **kwargs) -> None:
        super().__init__("trainer", **kwargs)
        declare(self, "checkpoint", "", "initial agent checkpoint (.pt)")
        declare(self, "scenario", DEFAULT_SCENARIO, "scenario ('' = the checkpoint's)")
        declare(self, "stream_qos", "reliable", "reliable | sensor_data")
        declare(self, "batch_steps", 1024, "transitions per update", lo=1, hi=10_000_000)
        declare(self, "output_dir", "runs/trainer", "where checkpoints go")
        declare(self, "bags", [""], "bag directories to train from ([''] = live)")
        declare(self, "reload_nodes", "predictor,planner", "nodes to reload")
        declare_autostart(self, False)  # trainer.yaml repeats it
        self._lock = threading.Lock()  # one update at a time
        self._data = threading.Lock()  # transitions, states: callbacks and the bag reader
        self._active = False
        self.ckpt = None
        self.transitions: list[dict] = []
        self._states: dict[int, object] = {}
        self._actions: dict[int, int] = {}
        self.updates = 0
        self.last_checkpoint = ""
        self.drops: DropCounter | None = None
        self._entities: list = []
        self._reload_clients: dict[str, tuple] = {}
        self._reader: threading.Thread | None = None
        self._updater: threading.Thread | None = None
        self._stop_reading = threading.Event()
        self.bags_read = threading.Event()

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        from intent_decision.models.checkpoint import load_checkpoint

        self.checkpoint = str(self.get_parameter("checkpoint").value)
        self.scenario = str(self.get_parameter("scenario").value)
        self.stream_qos = str(self.get_parameter("stream_qos").value)
        self.batch_steps = int(self.get_parameter("batch_steps").value)
        self.output_dir = str(self.get_parameter("output_dir").value)
        self.bags = [b for b in self.get_parameter("bags").value if b]
        self.reload_nodes = str(self.get_parameter("reload_nodes").value)
        try:
            qos = contracts.stream_qos(self.stream_qos)
            self.checkpoint = resolve_checkpoint(self.checkpoint, self.scenario, runtime=False)
            self.ckpt = load_checkpoint(self.checkpoint, self.scenario or None)
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"cannot load checkpoint {self.checkpoint!r}: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.drops = DropCounter.reopen(
            self, self.drops, updates=self.updates, last_checkpoint=self.last_checkpoint
        )
        group = MutuallyExclusiveCallbackGroup()
        self._entities = [
            self.create_subscription(
                PointCloud2, contracts.TOPIC_STATES, self._on_states, qos, callback_group=group
            ),
            self.create_subscription(
                Joy,
                contracts.TOPIC_MANEUVER,
                self._on_maneuver,
                contracts.QOS_COMMAND,
                callback_group=group,
            ),
            self.create_subscription(
                String,
                contracts.TOPIC_EPISODE_EVENTS,
                self._on_event,
                contracts.QOS_EVENTS,
                callback_group=group,
            ),
        ]
        group = ReentrantCallbackGroup()
        self._reload_clients = {
            n: (
                self.create_client(SetParameters, f"/{n}/set_parameters", callback_group=group),
                self.create_client(Trigger, f"/{n}/reload", callback_group=group),
            )
            for n in self.reload_nodes.split(",")
            if n
        }
        for clients in self._reload_clients.values():
            self._entities.extend(clients)
        for name in self._reload_clients:  # '' until that node's first reload answer
            self.drops.extra.setdefault(f"reload/{name}", "")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        self._active = True
        if self.bags:  # read off this callback: the transition returns at once
            self.bags_read.clear()
            self._stop_reading.clear()
            self._reader = threading.Thread(
                target=self._read_bags, args=(list(self.bags),), daemon=True
            )
            self._reader.start()
        else:
            self.bags_read.set()
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self._active = False
        self._stop_reader()
        return super().on_deactivate(state)

    def _stop_reader(self) -> None:
        self._stop_reading.set()
        if self._reader is not None:
            self._reader.join()
            self._reader = None

    def _release(self, update_timeout_s: float = 300.0) -> None:
        """Stop the bag reader, wait for a running update (it calls the reload clients),
        destroy the subscriptions and clients, close /diagnostics, drop the checkpoint."""
        self._active = False
        self._stop_reader()
        if self._updater is not None:
            self._updater.join(update_timeout_s)
            if self._updater.is_alive():
                self.get_logger().warning("an update is still running; releasing anyway")
            self._updater = None
        destroy_entities(self, self._entities)
        self._reload_clients = {}
        if self.drops is not None:
            self.drops.close()
        with self._data:
            self._states.clear()
            self._actions.clear()
        self.ckpt = None

    # ------------------------------------------------------------------ transitions
    def _taken(self, decode, msg):
        """``decode(msg)`` (a :mod:`contracts` decoder), or None while inactive or after
        counting the drop."""
        if not self._active:
            return None
        return decoded(self.drops, decode, msg)

    def _on_states(self, msg) -> None:
        sm = self._taken(contracts.states_to_table, msg)
        if sm is not None:
            with self._data:
                self._states[sm.stamp_ns] = sm

    def _on_maneuver(self, msg) -> None:
        answer = self._taken(contracts.msg_to_maneuver, msg)
        if answer is not None:
            stamp, action = answer
            with self._data:
                self._actions[stamp] = action

    def _on_event(self, msg) -> None:
        ev = self._taken(contracts.msg_to_event, msg)
        if ev is not None:
            self.add_event(ev)

    def add_event(self, ev: dict) -> None:
        """A ``step`` event closes one transition (state, action, reward, done)."""
        if ev["event"] != "step":
            return
        with self._data:
            self._add_step(ev)

    def _add_step(self, ev: dict) -> None:
        sm = self._states.pop(ev["stamp_ns"], None)
        if sm is None:
            return
        self.transitions.append(
            {
                "episode": ev["episode"],
                "step": ev["step"],
                "table": sm.table,
                "action": int(ev["action"]),
                "reward": float(ev["reward"]),
                "terminated": bool(ev["terminated"]),
                "truncated": bool(ev["truncated"]),
            }
        )
        for s in [s for s in self._states if s < ev["stamp_ns"]]:
            del self._states[s]
        if len(self.transitions) >= self.batch_steps:
            batch, self.transitions = self.transitions, []
            previous = self._updater
            self._updater = threading.Thread(
                target=self._update, args=(batch, previous), daemon=True
            )
            self._updater.start()

    def _read_bags(self, paths: list[str]) -> None:
        """The bag reader thread (started by ``on_activate``)."""
        try:
            for path in paths:
                if self._stop_reading.is_set():
                    return
                self.ingest_bag(path)
        except Exception as exc:
            self.get_logger().error(f"reading bags failed: {type(exc).__name__}: {exc}")
        finally:
            self.bags_read.set()

    def ingest_bag(self, path: str) -> None:
        """Take the states and step events of the bag at ``path`` as transitions (until
        the node is deactivated)."""
        from intent_decision.ros import bags

        contents = bags.read_bag(path)
        for p in contents.problems:
            self.get_logger().warning(f"{path}: {p}")
        for rec in contents.records:
            if self._stop_reading.is_set():
                return
            try:
                msg = bags.deserialize(rec)
                if rec.topic == contracts.TOPIC_STATES:
                    sm = contracts.states_to_table(msg)
                    with self._data:
                        self._states[sm.stamp_ns] = sm
                elif rec.topic == contracts.TOPIC_EPISODE_EVENTS:
                    self.add_event(contracts.msg_to_event(msg))
            except contracts.ContractError as exc:
                self.drops.drop(exc.reason, str(exc))

    def _update(self, batch: list[dict], previous: threading.Thread | None = None) -> None:
        """Hand the batch to the learner, save, point the other nodes at it, reload them
        (after the ``previous`` update)."""
        if previous is not None:
            previous.join()
        with self._lock:
            try:
                from intent_decision.learning import transitions

                path = transitions.update_from_transitions(  # the learner's entry point
                    self.ckpt, batch, output_dir=self.output_dir, update_index=self.updates
                )
            except Exception as exc:
                self.get_logger().error(f"update failed: {type(exc).__name__}: {exc}")
                return
            self.updates += 1
            self.last_checkpoint = str(path)
            self.drops.extra.update(updates=self.updates, last_checkpoint=str(path))
            self.get_logger().info(f"update {self.updates}: wrote {path}")
            for name in self._reload_clients:
                msg = self.reload_node(name, str(path))
                self.drops.extra[f"reload/{name}"] = msg
                self.get_logger().info(f"{name}: {msg}")
            self.drops.publish()

    def reload_node(self, name: str, path: str, timeout: float = 10.0) -> str:
        """Set ``/<name>``'s ``checkpoint`` parameter to ``path``, then call its reload."""
        set_client, reload_client = self._reload_clients[name]
        if not (
            set_client.wait_for_service(timeout_sec=timeout)
            and reload_client.wait_for_service(timeout_sec=timeout)
        ):
            return f"not reloaded: /{name} services not available"
        req = SetParameters.Request()
        req.parameters = [Parameter("checkpoint", value=path).to_parameter_msg()]
        res = _wait(set_client.call_async(req), timeout)
        if res is None or not all(r.successful for r in res.results):
            reason = "timeout" if res is None else "; ".join(r.reason for r in res.results)
            return f"not reloaded: setting checkpoint failed ({reason})"
        res = _wait(reload_client.call_async(Trigger.Request()), timeout)
        if res is None:
            return "not reloaded: reload timed out"
        return res.message if res.success else f"reload failed: {res.message}"


def _wait(future, timeout: float):
    """The result of a future completed by the executor (called from a worker thread)."""
    end = time.monotonic() + timeout
    while not future.done() and time.monotonic() < end:
        time.sleep(0.005)
    return future.result() if future.done() else None


def main(args: list[str] | None = None) -> int:
    return run_node(TrainerNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
