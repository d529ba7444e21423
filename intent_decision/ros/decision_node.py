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
* ``~/reload`` as the predictor's and the planner's; the lifecycle shell (parameters read
  at configure, everything made there released at cleanup and shutdown) is theirs:
  :class:`~intent_decision.ros.common.AgentNode`.
"""

from __future__ import annotations

import threading

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode
from sensor_msgs.msg import Joy, PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from intent_decision.ros import contracts
from intent_decision.ros.common import (
    AgentNode,
    PlanStage,
    PredictionStage,
    ShieldStage,
    declare_agent_parameters,
    declare_autostart,
    declare_shield,
    run_node,
)


class DecisionNode(AgentNode, LifecycleNode):
    CONFIG_NAME = "decision"
    CONFIG_SECTIONS = ("predictor", "planner")  # defaults: the split pair's files

    def __init__(self, **kwargs) -> None:
        super().__init__("decision", **kwargs)
        declare_agent_parameters(self)
        declare_shield(self)
        declare_autostart(self)
        self._init_shell()
        self.stage: PredictionStage | None = None
        self.shield: ShieldStage | None = None
        self.plan: PlanStage | None = None  # with a plan_features checkpoint
        self._lock = threading.Lock()
        self.decisions = 0

    # ------------------------------------------------------------------ lifecycle
    def _configure(self) -> None:
        try:
            self.shield = ShieldStage.from_parameters(self, self.agent)
        except ValueError as exc:
            raise ValueError(f"the shield: {exc}") from None
        self.stage = PredictionStage(self.agent)
        self.plan = PlanStage.for_agent(self.agent)
        qos = contracts.stream_qos(self.stream_qos)
        if self.shield is not None:
            self.drops.extra["shield_vetoes"] = self.shield.vetoes
        else:
            self.drops.extra.pop("shield_vetoes", None)
        self.pub = self._own(
            self.create_lifecycle_publisher(Joy, contracts.TOPIC_MANEUVER, contracts.QOS_COMMAND)
        )
        self.pub_int = self._own(
            self.create_lifecycle_publisher(PointCloud2, contracts.TOPIC_INTENTIONS, qos)
        )
        self.pub_markers = self._own(
            self.create_lifecycle_publisher(
                MarkerArray, contracts.TOPIC_TRAJECTORIES, contracts.QOS_RELIABLE
            )
        )
        self.pub_maneuver_marker = self._own(
            self.create_lifecycle_publisher(
                Marker, contracts.TOPIC_MANEUVER_MARKER, contracts.QOS_RELIABLE
            )
        )
        self._own(
            self.create_subscription(
                PointCloud2,
                contracts.TOPIC_STATES,
                self._on_states,
                qos,
                callback_group=MutuallyExclusiveCallbackGroup(),
                raw=True,  # decoded by contracts.states_from_cdr
            )
        )

    def _forget(self) -> None:
        self.stage = self.shield = self.plan = None

    def _description(self) -> str:
        agent = self.agent
        return f"{self.checkpoint} (H={agent.horizon}, D={agent.intention_dim}, fused)"

    def _graphs(self) -> tuple[str, ...]:
        if self.agent.plan_features:
            return ("decide_and_decode",)
        return ("decide",) if self.agent.use_intentions else ("actor",)

    # ------------------------------------------------------------------ the callback
    def _on_states(self, msg: bytes, info: dict) -> None:
        sm = self._intake(msg, info)
        if sm is None:
            return
        with self._lock:
            agent = self.agent
            if agent is None:  # released meanwhile
                return
            if agent.use_intentions:
                table, ids, hist, mask = self.stage.histories(sm)
                if self.plan is None:
                    intentions, action = agent.decide(table, hist, mask)
                else:  # the candidates' check on the decoded futures, then the policy
                    intentions, _, futures = agent.decide(table, hist, mask, decode=True)
                    plan = self.plan.plan(sm, table, futures)
                    action = agent.act(table, intentions, plan=plan)
            else:
                table = sm.padded(agent.n_svs)
                ids, intentions, hist, mask = None, None, None, None
                action = agent.act(table, None, deterministic=True)
            action = self._held(sm, action)
            if self.shield is not None:
                action = self.shield.choose(sm, table, action)
                self.drops.extra["shield_vetoes"] = self.shield.vetoes
            if self.plan is not None:
                self.plan.applied(action)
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
