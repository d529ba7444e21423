"""predictor_node (lifecycle): vehicle states -> SV intentions (spectrum attention net).

* ``on_configure`` reads the parameters, loads the checkpoint and makes the publishers,
  the subscription and ``~/reload``; ``on_activate`` starts processing; ``on_cleanup`` /
  ``on_shutdown`` release them and the model (:class:`~intent_decision.ros.agent_node.AgentNode`).
* The SV histories of the decision pipeline
  (:class:`~intent_decision.planning.pipeline.DecisionPipeline`, predicting only), reset
  when a states message starts a new episode (its ``episode`` field changes or ``step``
  does not increase).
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
from rclpy.lifecycle import LifecycleNode

from intent_decision.ros import cdr, contracts
from intent_decision.ros.agent_node import PredictingNode
from intent_decision.ros.runner import run_node


class PredictorNode(PredictingNode, LifecycleNode):
    CONFIG_NAME = "predictor"  # defaults: config/predictor.yaml
    AUTOSTART = False  # predictor.yaml repeats it

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._lock = threading.Lock()
        self.processed = 0

    # ------------------------------------------------------------------ lifecycle
    def _configure(self) -> None:
        qos = contracts.stream_qos(self.stream_qos)
        self._configure_prediction(qos)
        self._subscribe_cdr(
            contracts.TOPIC_STATES, self._on_states, qos, MutuallyExclusiveCallbackGroup()
        )

    def _description(self) -> str:
        return f"{self.checkpoint} (H={self.agent.horizon}, D={self.agent.intention_dim})"

    def _graphs(self) -> tuple[str, ...]:
        return ("predictor",)

    # ------------------------------------------------------------------ callbacks
    def _on_state(self, sm) -> None:
        obs = self.pipeline.observe(sm.padded(self.agent.n_svs), sm.episode, sm.step)
        ids = sm.kept(self.agent.n_svs)[1:, contracts.ID].astype("int64")
        intentions = self.pipeline.intentions(obs)[: len(ids)]
        self.pub_int.publish(cdr.intentions_cdr(ids, intentions, sm.stamp_ns, self.frame_id))
        self._show_trajectories(sm, ids, obs.hist, obs.mask)
        self.processed += 1


def main(args: list[str] | None = None) -> int:
    return run_node(PredictorNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
