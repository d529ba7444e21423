"""predictor_node (lifecycle): vehicle states -> SV intentions (spectrum attention net).

* ``on_configure`` loads the checkpoint; ``on_activate`` starts processing.
* One :class:`TrajectoryBuffer` keyed by vehicle id, reset when a states message starts a
  new episode (its ``episode`` field changes or ``step`` does not increase).
* One batched forward pass per message (all N SV rows, as in-process), intentions of the
  present SVs published stamped with the state's stamp. Capacity: the checkpoint's
  ``n_svs`` SVs (8 shipped); beyond it the ``n_svs`` nearest to ego are kept and the rest
  counted (``svs_beyond_capacity``).
* Bursts: every state taken from the subscription (reliable depth 50) is answered; states
  overwritten in that queue by newer ones before they were taken get no intentions and
  are counted (``superseded``, from the publisher's sequence numbers).
* Decoded trajectories on ``predicted_trajectories``, with a cube per vehicle of the
  state, only while someone subscribes (e.g. RViz with ``config/intent_decision.rviz``).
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

from intent_decision.ros import contracts
from intent_decision.ros.common import (
    AgentNode,
    DropCounter,
    PredictionStage,
    SequenceGaps,
    declare,
    declare_autostart,
    finish_agent_configure,
    run_node,
)


class PredictorNode(AgentNode, LifecycleNode):
    CONFIG_NAME = "predictor"  # defaults: config/predictor.yaml

    def __init__(self, **kwargs) -> None:
        super().__init__("predictor", **kwargs)
        self.checkpoint = declare(self, "checkpoint", "", "agent checkpoint (.pt)")
        self.scenario = declare(self, "scenario", "", "expected scenario ('' = any)")
        self.stream_qos = declare(self, "stream_qos", "reliable", "reliable | sensor_data")
        self.backend = declare(
            self, "backend", "", "inference backend: numpy | torch ('' = the checkpoint's: numpy)"
        )
        declare_autostart(self)
        self.agent = None
        self.stage: PredictionStage | None = None
        self._lock = threading.Lock()
        self._active = False
        self._mono = contracts.StampMonotonicity()
        self._gaps = SequenceGaps()
        self.processed = 0
        self.superseded = 0
        self.svs_beyond = 0
        self._subs = []
        self.drops: DropCounter | None = None

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        if not self._load_agent():
            return TransitionCallbackReturn.FAILURE
        self.stage = PredictionStage(self.agent)
        qos = contracts.stream_qos(self.stream_qos)
        self.pub_int = self.create_lifecycle_publisher(PointCloud2, contracts.TOPIC_INTENTIONS, qos)
        self.pub_markers = self.create_lifecycle_publisher(
            MarkerArray, contracts.TOPIC_TRAJECTORIES, contracts.QOS_RELIABLE
        )
        if self.drops is None:
            self.drops = DropCounter(self)
        self.drops.extra.update(superseded=self.superseded, svs_beyond_capacity=self.svs_beyond)
        self._subs.append(
            self.create_subscription(
                PointCloud2,
                contracts.TOPIC_STATES,
                self._on_states,
                qos,
                callback_group=MutuallyExclusiveCallbackGroup(),
                raw=True,  # decoded by contracts.states_from_cdr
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
        self.agent = self.stage = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        self._active = False
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------------ callbacks
    def _on_states(self, msg: bytes, info: dict) -> None:
        sm = self._intake(msg, info)
        if sm is None:
            return
        with self._lock:
            agent = self.agent
            _, ids, intentions, hist, mask = self.stage(sm)
            self.pub_int.publish(contracts.intentions_cdr(ids, intentions, sm.stamp_ns))
            if self.pub_markers.get_subscription_count() > 0:
                k = len(ids)
                traj = agent.decode_trajectories(hist[:k], mask[:k])
                self.pub_markers.publish(
                    contracts.trajectories_to_markers(ids, traj, sm.stamp_ns, sm.table)
                )
        self.processed += 1


def main(args: list[str] | None = None) -> int:
    return run_node(PredictorNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
