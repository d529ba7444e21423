"""decision_node (lifecycle): vehicle states -> intentions + maneuver in one callback.

predictor_node and planner_node fused: one process, one subscription callback per state
(:meth:`DecisionPipeline.step <intent_decision.planning.pipeline.DecisionPipeline.step>`:
SV histories, then predictor and planner in one pass of the model, what ``evaluate``
computes in-process), one DDS hop fewer than the split pair. It still
publishes ``intentions`` (stamped with the state's stamp) for other consumers, after the
maneuver, and while someone subscribes (RViz) ``predicted_trajectories`` with a cube per
vehicle of the state and ``maneuver_marker`` (the maneuver's name above the ego). The
intentions are never missing, so there is no ``intention_timeout_s`` and no fallback.

* Parameters: those of the predictor and the planner it replaces (``checkpoint``,
  ``scenario``, ``stream_qos``, ``backend``, ``frame_id``, the ``shield*`` parameters,
  which act as in planner_node: the pipeline's safety layer), ``autostart``. The shipped
  defaults are ``config/predictor.yaml`` then ``config/planner.yaml``.
* Capacity: the checkpoint's ``n_svs`` SVs; beyond it the nearest to ego are kept, the
  rest counted (``svs_beyond_capacity``).
* Bursts: every state taken from the subscription (reliable depth 50) is answered; states
  overwritten in that queue before they were taken are counted (``superseded``).
* ``~/reload`` as the predictor's and the planner's; the lifecycle shell (parameters read
  at configure, everything made there released at cleanup and shutdown) is theirs:
  :class:`~intent_decision.ros.agent_node.AgentNode`.
"""

from __future__ import annotations

import threading

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode

from intent_decision.ros import cdr, contracts
from intent_decision.ros.agent_node import DecidingNode, PredictingNode
from intent_decision.ros.runner import run_node


class DecisionNode(PredictingNode, DecidingNode, LifecycleNode):
    CONFIG_NAME = "decision"
    CONFIG_SECTIONS = ("predictor", "planner")  # defaults: the split pair's files
    AUTOSTART = True  # as the planner's (planner.yaml, the later section, sets it)

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ lifecycle
    def _configure(self) -> None:
        self._configure_maneuver()
        qos = contracts.stream_qos(self.stream_qos)
        self._configure_prediction(qos)
        self._subscribe_cdr(
            contracts.TOPIC_STATES, self._on_states, qos, MutuallyExclusiveCallbackGroup()
        )

    def _description(self) -> str:
        agent = self.agent
        return f"{self.checkpoint} (H={agent.horizon}, D={agent.intention_dim}, fused)"

    def _graphs(self) -> tuple[str, ...]:
        if not self.agent.use_intentions:
            return ("actor",)
        return ("predictor", "decoder", "actor") if self.agent.plan_features else ("decide",)

    # ------------------------------------------------------------------ the callback
    def _on_state(self, sm) -> None:
        agent, vetoes = self.agent, self.pipeline.vetoes
        d = self.pipeline.step(sm.padded(agent.n_svs), sm.episode, sm.step)
        self._answer(sm, d.action, vetoes)
        ids = None
        if d.intentions is not None:
            ids = sm.kept(agent.n_svs)[1:, contracts.ID].astype("int64")
            raw = cdr.intentions_cdr(ids, d.intentions[: len(ids)], sm.stamp_ns, self.frame_id)
            self.pub_int.publish(raw)
        # display only, after the answer and only while someone subscribes
        self._show_trajectories(sm, ids, d.observation.hist, d.observation.mask)
        self._show_maneuver(sm, d.action)


def main(args: list[str] | None = None) -> int:
    return run_node(DecisionNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
