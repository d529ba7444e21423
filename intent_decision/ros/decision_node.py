"""decision_node (lifecycle): vehicle states -> intentions + maneuver in one callback.

predictor_node and planner_node fused: one process, one subscription callback per state
(SV histories, then predictor and planner in one pass of the model, the same numbers as
``evaluate`` computes in-process), one DDS hop fewer than the split pair. It still
publishes ``intentions`` (stamped with the state's stamp) for other consumers, after the
maneuver, and while someone subscribes (RViz) ``predicted_trajectories`` with a cube per
vehicle of the state and ``maneuver_marker`` (the maneuver's name above the ego). The
intentions are never missing, so there is no ``intention_timeout_s`` and no fallback.

* Parameters: those of the predictor and the planner it replaces (``checkpoint``,
  ``scenario``, ``stream_qos``, ``backend``, the ``shield*`` parameters, which act as in
  planner_node: :class:`~intent_decision.ros.common.ShieldStage`), ``autostart``. The
  shipped defaults are ``config/predictor.yaml`` then ``config/planner.yaml``.
* Capacity: the checkpoint's ``n_svs`` SVs; beyond it the nearest to ego are kept, the
  rest counted (``svs_beyond_capacity``).
* Bursts: every state taken from the subscription (reliable depth 50) is answered; states
  overwritten in that queue before they were taken are counted (``superseded``).
* ``~/reload`` as the predictor's and the planner's.
"""

from __future__ import annotations

import threading

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from sensor_msgs.msg import Joy, PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from intent_decision.ros import contracts
from intent_decision.ros.common import (
    AgentNode,
    DropCounter,
    PredictionStage,
    SequenceGaps,
    ShieldStage,
    declare,
    declare_autostart,
    declare_shield,
    finish_agent_configure,
    run_node,
)


class DecisionNode(AgentNode, LifecycleNode):
    CONFIG_NAME = "decision"
    CONFIG_SECTIONS = ("predictor", "planner")  # defaults: the split pair's files

    def __init__(self, **kwargs) -> None:
        super().__init__("decision", **kwargs)
        self.checkpoint = declare(self, "checkpoint", "", "agent checkpoint (.pt)")
        self.scenario = declare(self, "scenario", "", "expected scenario ('' = any)")
        self.stream_qos = declare(self, "stream_qos", "reliable", "reliable | sensor_data")
        self.backend = declare(
            self, "backend", "", "inference backend: numpy | torch ('' = the checkpoint's: numpy)"
        )
        declare_shield(self)
        declare_autostart(self)
        self.agent = None
        self.stage: PredictionStage | None = None
        self.shield: ShieldStage | None = None
        self._lock = threading.Lock()
        self._active = False
        self._mono = contracts.StampMonotonicity()
        self._gaps = SequenceGaps()
        self.decisions = 0
        self.superseded = 0
        self.svs_beyond = 0
        self.drops: DropCounter | None = None
        self._subs: list = []

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        if not self._load_agent():
            return TransitionCallbackReturn.FAILURE
        try:
            self.shield = ShieldStage.from_parameters(self, self.agent)
        except ValueError as exc:
            self.get_logger().error(f"cannot configure the shield: {exc}")
            self.agent = None
            return TransitionCallbackReturn.FAILURE
        self.stage = PredictionStage(self.agent)
        qos = contracts.stream_qos(self.stream_qos)
        if self.drops is None:
            self.drops = DropCounter(self)
        self.drops.extra.update(superseded=self.superseded, svs_beyond_capacity=self.svs_beyond)
        if self.shield is not None:
            self.drops.extra["shield_vetoes"] = self.shield.vetoes
        else:
            self.drops.extra.pop("shield_vetoes", None)
        self.pub = self.create_lifecycle_publisher(
            Joy, contracts.TOPIC_MANEUVER, contracts.QOS_COMMAND
        )
        self.pub_int = self.create_lifecycle_publisher(PointCloud2, contracts.TOPIC_INTENTIONS, qos)
        self.pub_markers = self.create_lifecycle_publisher(
            MarkerArray, contracts.TOPIC_TRAJECTORIES, contracts.QOS_RELIABLE
        )
        self.pub_maneuver_marker = self.create_lifecycle_publisher(
            Marker, contracts.TOPIC_MANEUVER_MARKER, contracts.QOS_RELIABLE
        )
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
        graphs = ("decide",) if self.agent.use_intentions else ("actor",)
        finish_agent_configure(
            self,
            f"{self.checkpoint} (H={self.agent.horizon}, D={self.agent.intention_dim}, fused)",
            graphs=graphs,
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
        for pub in (self.pub, self.pub_int, self.pub_markers, self.pub_maneuver_marker):
            self.destroy_publisher(pub)
        self.agent = self.stage = self.shield = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        self._active = False
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------------ the callback
    def _on_states(self, msg: bytes, info: dict) -> None:
        sm = self._intake(msg, info)
        if sm is None:
            return
        with self._lock:
            agent = self.agent
            if agent.use_intentions:
                table, ids, hist, mask = self.stage.histories(sm)
                intentions, action = agent.decide(table, hist, mask)
            else:
                table = sm.padded(agent.n_svs)
                ids, intentions, hist, mask = None, None, None, None
                action = agent.act(table, None, deterministic=True)
            action = self._held(sm, action)
            if self.shield is not None:
                action = self.shield.choose(sm, table, action)
                self.drops.extra["shield_vetoes"] = self.shield.vetoes
            self.pub.publish(contracts.maneuver_cdr(action, sm.stamp_ns))
            self.decisions += 1
            if ids is not None:
                k = len(ids)
                self.pub_int.publish(contracts.intentions_cdr(ids, intentions[:k], sm.stamp_ns))
            # display only, after the answer and only while someone subscribes
            if self.pub_markers.get_subscription_count() > 0:
                if ids is None:  # no predictor: the vehicles alone
                    ids, traj = (), ()
                else:
                    traj = agent.decode_trajectories(hist[:k], mask[:k])
                self.pub_markers.publish(
                    contracts.trajectories_to_markers(ids, traj, sm.stamp_ns, sm.table)
                )
            if self.pub_maneuver_marker.get_subscription_count() > 0:
                self.pub_maneuver_marker.publish(
                    contracts.maneuver_marker(action, sm.table, sm.stamp_ns)
                )


def main(args: list[str] | None = None) -> int:
    return run_node(DecisionNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
