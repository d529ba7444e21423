"""trainer_node (lifecycle): transitions -> joint PPO update -> new checkpoint -> reloads.

Transitions come from the live topics (vehicle states + maneuvers + episode ``step``
events carrying the reward) or from bag files (parameter ``bags``). When ``batch_steps``
transitions are collected, the update of :mod:`intent_decision.learning.joint_ppo` runs
(this node holds no learning logic), a checkpoint is written to ``output_dir`` and the
predictor's and planner's ``~/reload`` services are called.
"""

from __future__ import annotations

import threading

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from sensor_msgs.msg import Joy, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger

from intent_decision.ros import contracts
from intent_decision.ros.common import DropCounter, declare, run_node


class TrainerNode(LifecycleNode):
    def __init__(self, **kwargs) -> None:
        super().__init__("trainer", **kwargs)
        self.checkpoint = declare(self, "checkpoint", "", "initial agent checkpoint (.pt)")
        self.scenario = declare(self, "scenario", "", "scenario ('' = the checkpoint's)")
        self.stream_qos = declare(self, "stream_qos", "reliable", "reliable | sensor_data")
        self.batch_steps = declare(
            self, "batch_steps", 1024, "transitions per update", lo=1, hi=10_000_000
        )
        self.output_dir = declare(self, "output_dir", "runs/trainer", "where checkpoints go")
        self.bags = self._declare_bags()
        self.reload_nodes = declare(self, "reload_nodes", "predictor,planner", "nodes to reload")
        self._lock = threading.Lock()
        self._active = False
        self.transitions: list[dict] = []
        self._states: dict[int, object] = {}
        self._actions: dict[int, int] = {}
        self.updates = 0
        self.drops: DropCounter | None = None
        self._handles: list = []

    def _declare_bags(self) -> list[str]:
        from rcl_interfaces.msg import ParameterDescriptor

        self.declare_parameter(
            "bags",
            [""],
            ParameterDescriptor(description="bag directories to train from ([''] = live)"),
        )
        return [b for b in self.get_parameter("bags").value if b]

    def on_configure(self, state: State) -> TransitionCallbackReturn:
        from intent_decision.models.checkpoint import load_checkpoint

        try:
            self.ckpt = load_checkpoint(self.checkpoint, self.scenario or None)
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"cannot load checkpoint {self.checkpoint!r}: {exc}")
            return TransitionCallbackReturn.FAILURE
        if self.drops is None:
            self.drops = DropCounter(self)
        qos = contracts.stream_qos(self.stream_qos)
        group = MutuallyExclusiveCallbackGroup()
        self._handles = [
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
        self._reload_clients = {
            n: self.create_client(Trigger, f"/{n}/reload", callback_group=ReentrantCallbackGroup())
            for n in self.reload_nodes.split(",")
            if n
        }
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        self._active = True
        for path in self.bags:
            self.ingest_bag(path)
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self._active = False
        return super().on_deactivate(state)

    # ------------------------------------------------------------------ transitions
    def _on_states(self, msg) -> None:
        if not self._active:
            return
        try:
            sm = contracts.states_to_table(msg)
        except contracts.ContractError as exc:
            self.drops.drop(exc.reason, str(exc))
            return
        self._states[sm.stamp_ns] = sm

    def _on_maneuver(self, msg) -> None:
        if not self._active:
            return
        try:
            stamp, action = contracts.msg_to_maneuver(msg)
        except contracts.ContractError as exc:
            self.drops.drop(exc.reason, str(exc))
            return
        self._actions[stamp] = action

    def _on_event(self, msg) -> None:
        if not self._active:
            return
        try:
            ev = contracts.msg_to_event(msg)
        except contracts.ContractError as exc:
            self.drops.drop(exc.reason, str(exc))
            return
        self.add_event(ev)

    def add_event(self, ev: dict) -> None:
        """A ``step`` event closes one transition (state, action, reward, done)."""
        if ev["event"] != "step":
            return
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
            threading.Thread(target=self._update, args=(batch,), daemon=True).start()

    def ingest_bag(self, path: str) -> None:
        from intent_decision.ros import bags

        contents = bags.read_bag(path)
        for p in contents.problems:
            self.get_logger().warning(f"{path}: {p}")
        for rec in contents.records:
            try:
                msg = bags.deserialize(rec)
                if rec.topic == contracts.TOPIC_STATES:
                    sm = contracts.states_to_table(msg)
                    self._states[sm.stamp_ns] = sm
                elif rec.topic == contracts.TOPIC_EPISODE_EVENTS:
                    self.add_event(contracts.msg_to_event(msg))
            except contracts.ContractError as exc:
                self.drops.drop(exc.reason, str(exc))

    def _update(self, batch: list[dict]) -> None:
        """Hand the batch to the learner, save, ask the other nodes to reload."""
        with self._lock:
            try:
                from intent_decision.learning import joint_ppo
            except ImportError as exc:
                self.get_logger().error(f"learner unavailable: {exc}")
                return
            path = joint_ppo.update_from_transitions(  # the learner's entry point
                self.ckpt, batch, output_dir=self.output_dir, update_index=self.updates
            )
            self.updates += 1
            self.get_logger().info(f"update {self.updates}: wrote {path}")
            for name, client in self._reload_clients.items():
                if client.service_is_ready():
                    client.call_async(Trigger.Request())
                else:
                    self.get_logger().warning(f"{name}/reload not available")


def main(args: list[str] | None = None) -> int:
    return run_node(TrainerNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
