"""predictor_node (lifecycle): vehicle states -> SV intentions (spectrum attention net).

* ``on_configure`` loads the checkpoint; ``on_activate`` starts processing.
* One :class:`TrajectoryBuffer` keyed by vehicle id, reset when a states message starts a
  new episode (its ``episode`` field changes or ``step`` is 0).
* One batched forward pass per message (all N SV rows, as in-process), intentions of the
  present SVs published stamped with the state's stamp.
* Decoded trajectories on ``predicted_trajectories`` only while someone subscribes.
* ``~/reload`` (std_srvs/Trigger) re-reads the ``checkpoint`` parameter and swaps the
  weights in place (the trainer sets that parameter to its new checkpoint, then calls the
  service). The file is read outside the prediction lock, which is held only for the
  weight copy; the service has its own callback group, so with a multi-threaded executor
  it is answered while a prediction runs, and with the (default, faster) single-threaded
  one it waits for at most one ~1 ms prediction. The answer and /diagnostics
  (``checkpoint``, ``weights_crc32``) name the weights now running.
"""

from __future__ import annotations

import threading

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from intent_decision.features.trajectory_buffer import TrajectoryBuffer
from intent_decision.ros import contracts
from intent_decision.ros.common import (
    DropCounter,
    accept_states,
    declare,
    finish_agent_configure,
    resolve_checkpoint,
    run_node,
)


class PredictorNode(LifecycleNode):
    def __init__(self, **kwargs) -> None:
        super().__init__("predictor", **kwargs)
        self.checkpoint = declare(self, "checkpoint", "", "agent checkpoint (.pt)")
        self.scenario = declare(self, "scenario", "", "expected scenario ('' = any)")
        self.stream_qos = declare(self, "stream_qos", "reliable", "reliable | sensor_data")
        self.backend = declare(
            self, "backend", "", "inference backend: numpy | torch ('' = the checkpoint's: numpy)"
        )
        self.agent = None
        self.buffer: TrajectoryBuffer | None = None
        self._lock = threading.Lock()
        self._active = False
        self._episode: int | None = None
        self._last_step = -1
        self._mono = contracts.StampMonotonicity()
        self.processed = 0
        self._subs = []
        self.drops: DropCounter | None = None

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        from intent_decision.models.agent import IntentAgent

        self.backend = self.get_parameter("backend").value  # may change between configures
        try:
            self.checkpoint = resolve_checkpoint(self.checkpoint, self.scenario)
            self.agent = IntentAgent.load(
                self.checkpoint, self.scenario or None, self.backend or None
            )
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"cannot load checkpoint {self.checkpoint!r}: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.buffer = TrajectoryBuffer(self.agent.horizon)
        qos = contracts.stream_qos(self.stream_qos)
        self.pub_int = self.create_lifecycle_publisher(PointCloud2, contracts.TOPIC_INTENTIONS, qos)
        self.pub_markers = self.create_lifecycle_publisher(
            MarkerArray, contracts.TOPIC_TRAJECTORIES, contracts.QOS_RELIABLE
        )
        if self.drops is None:
            self.drops = DropCounter(self)
        self._subs.append(
            self.create_subscription(
                PointCloud2,
                contracts.TOPIC_STATES,
                self._on_states,
                qos,
                callback_group=MutuallyExclusiveCallbackGroup(),
            )
        )
        finish_agent_configure(
            self,
            f"{self.checkpoint} (H={self.agent.horizon}, D={self.agent.intention_dim})",
            graphs=("predictor",),
        )
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        self._active = True
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self._active = False
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        self._active = False
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs.clear()
        self.destroy_service(self._srv)
        self.destroy_publisher(self.pub_int)
        self.destroy_publisher(self.pub_markers)
        self.agent = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        self._active = False
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------------ callbacks
    def _on_states(self, msg: PointCloud2) -> None:
        if not self._active:
            return
        sm = accept_states(msg, self._mono, self.drops)
        if sm is None:
            return
        if sm.episode != self._episode or sm.step <= self._last_step:
            self.buffer.reset()
            self._episode = sm.episode
        self._last_step = sm.step
        with self._lock:
            agent = self.agent
            table = sm.padded(agent.n_svs)
            self.buffer.push(table)
            hist, mask = agent.sv_histories(self.buffer, table)
            intentions = agent.predict_intentions(hist, mask)
            k = min(len(sm.table), 1 + agent.n_svs) - 1
            ids = sm.table[1 : 1 + k, 1].astype("int64")
            self.pub_int.publish(contracts.intentions_to_msg(ids, intentions[:k], sm.stamp_ns))
            if self.pub_markers.get_subscription_count() > 0:
                traj = agent.decode_trajectories(hist[:k], mask[:k])
                self.pub_markers.publish(contracts.trajectories_to_markers(ids, traj, sm.stamp_ns))
        self.processed += 1


def main(args: list[str] | None = None) -> int:
    return run_node(PredictorNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
