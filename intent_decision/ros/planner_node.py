"""planner_node (lifecycle): vehicle states (+ intentions) -> maneuver (PPO policy).

Event-driven: states and intentions are paired by ``header.stamp`` and the maneuver is
decided *in the subscription callback* that completes a pair (whichever of the two
arrives second; intentions may arrive first). Nothing polls. If the intentions for a
state do not arrive within ``intention_timeout_s`` of wall time (the predictor is slow or
silent) a one-shot steady-clock timer (re-armed per waiting state, cancelled when the
pair completes) decides from the states alone (intentions ``None``) with a throttled
warning, counted (``fallbacks_without_intentions``), so the planner never hangs.

Bursts: the newest state wins. A newer state supersedes an older one of the *same
episode* still waiting for its intentions (a stale answer is useless), and a state that
never reached the planner because newer ones overwrote it in the subscription's queue
(reliable depth 50) is skipped too; both are counted on /diagnostics as ``superseded``
(the holes are found from the publisher's sequence numbers), so answered + superseded =
published. A superseding state takes over the wait of the states it superseded (its
time-out counts from the oldest of them), so without intentions a maneuver still comes at
least every ``intention_timeout_s`` however fast states arrive. The terminal state of an
episode (published right before the next episode's first state) is not superseded, so at
the bridge's pace every state, terminal ones included, gets its maneuver (bags,
trainer). With two states of different episodes waiting, the time-out is re-armed for
the second, so it may wait up to twice ``intention_timeout_s``.

Capacity: the checkpoint's ``n_svs`` SVs (8 for the shipped ones). A state with more SVs
is decided on ego and the ``n_svs`` SVs nearest to ego; the SVs left out are counted
(``svs_beyond_capacity``).
The maneuver is stamped with the state's stamp so the bridge can pair it in lockstep.
Each state goes through the decision pipeline
(:class:`~intent_decision.planning.pipeline.DecisionPipeline`, the one ``evaluate`` runs):
what a decision needs besides the intentions (the padded table, the planner's own SV
histories and decoded futures, for a ``plan_features`` checkpoint the candidates' check)
is observed as soon as the state arrives, while the predictor works on the same state, so
only the policy and the safety layer wait for the intentions (in a burst, where a state
supersedes others, only once it is answered).
While someone subscribes to ``maneuver_marker`` (RViz), the maneuver's name is also
published there as a text marker above the ego, after the maneuver itself.

Lifecycle (:class:`~intent_decision.ros.agent_node.AgentNode`): ``on_configure`` reads every
parameter (a cleanup -> configure picks up a new ``checkpoint``, ``backend``,
``intention_timeout_s`` or ``shield*``), loads the model and makes the publishers,
subscriptions, the time-out timer and ``~/reload``; ``on_cleanup`` / ``on_shutdown``
release them and the model.

``~/reload`` (std_srvs/Trigger) re-reads the ``checkpoint`` parameter and swaps the
weights in place (the trainer sets that parameter to its new checkpoint first, then calls
the service); the answer and /diagnostics (``checkpoint``, ``weights_crc32``) name the
weights now running. The checkpoint is read outside the decision lock, so a reload never
waits for more than one decision and never delays one by more than the weight copy.
"""

from __future__ import annotations

import threading
import time

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode

from intent_decision.ros import cdr, contracts
from intent_decision.ros.agent_node import DecidingNode
from intent_decision.ros.diagnostics import Throttle
from intent_decision.ros.intake import decoded
from intent_decision.ros.parameters import declare
from intent_decision.ros.runner import run_node


class PlannerNode(DecidingNode, LifecycleNode):
    CONFIG_NAME = "planner"  # defaults: config/planner.yaml
    AUTOSTART = True  # the plug-in command gives an active planner (planner.yaml repeats it)

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.intention_timeout_s = 1.0  # read at configure
        self._lock = threading.RLock()
        # stamp -> (arrival, StateMessage, its Observation of the decision pipeline, or
        # None where it is observed when it is answered)
        self._pending: dict[int, tuple[float, object, object]] = {}
        self._intentions: dict[int, object] = {}  # stamp -> IntentionMessage
        self._decided: set[int] = set()
        self._warn = Throttle(2.0)
        self.fallbacks = 0

    def _declare_parameters(self) -> None:
        declare(self, "intention_timeout_s", 1.0, "wait for intentions [s]", lo=0.0, hi=60.0)
        super()._declare_parameters()  # the shield's

    def _configure(self) -> None:
        self.intention_timeout_s = float(self.get_parameter("intention_timeout_s").value)
        self.drops.extra["fallbacks_without_intentions"] = self.fallbacks
        self._configure_maneuver()
        qos = contracts.stream_qos(self.stream_qos)
        group = MutuallyExclusiveCallbackGroup()
        self._subscribe_cdr(contracts.TOPIC_STATES, self._on_states, qos, group)
        self._subscribe_cdr(contracts.TOPIC_INTENTIONS, self._on_intentions, qos, group)
        # one-shot intention time-out: armed (reset) when a state starts waiting,
        # cancelled when its intentions complete the pair; never fires otherwise
        self._timer = self._own(
            self.create_timer(
                max(self.intention_timeout_s, 1e-3),
                self._on_timeout,
                callback_group=group,
                clock=Clock(clock_type=ClockType.STEADY_TIME),
                autostart=False,
            )
        )

    def _forget(self) -> None:
        super()._forget()
        self._pending.clear()
        self._intentions.clear()

    def _graphs(self) -> tuple[str, ...]:
        return ("actor",)

    def on_deactivate(self, state):
        self._active = False
        with self._lock:
            self._timer.cancel()
            self._pending.clear()
        return super().on_deactivate(state)

    # ------------------------------------------------------------------ callbacks
    def _on_state(self, sm) -> None:
        now = time.monotonic()
        since = now  # when the planner began waiting for this episode's answer
        stale = [k for k, (_, old, _) in self._pending.items() if old.episode == sm.episode]
        for stamp in stale:
            since = min(since, self._pending.pop(stamp)[0])  # superseded by this state
        while len(self._pending) > 8:
            del self._pending[min(self._pending)]
            stale.append(None)
        if stale:
            self._supersede(len(stale))
        if not self.agent.use_intentions or sm.stamp_ns in self._intentions:
            if not self._pending:
                self._timer.cancel()
            self._decide(sm, self._intentions.pop(sm.stamp_ns, None))
        elif self.intention_timeout_s <= 0.0:
            self._fallback(sm)
        else:
            # the newest state takes over the wait of the ones it superseded, so
            # without intentions a maneuver still comes every intention_timeout_s
            # checked now while the planner keeps up; in a burst (this state superseded
            # others) only when answered, so no check is made for a state never answered
            prepared = None if stale else self._prepare(sm)
            self._pending[sm.stamp_ns] = (since, sm, prepared)
            if since == now or self._timer.is_canceled():
                self._timer.reset()  # (re)arm the one-shot time-out
        for s in [s for s in self._intentions if s < sm.stamp_ns]:
            del self._intentions[s]

    def _supersede(self, n: int) -> None:
        super()._supersede(n)
        if self._warn():
            self.get_logger().warning(
                f"{n} states superseded by newer ones ({self.superseded} so far): "
                "states come faster than the planner answers"
            )

    def _on_intentions(self, msg: bytes) -> None:
        agent = self.agent
        if not self._active or agent is None:
            return
        im = decoded(self.drops, cdr.intentions_from_cdr, msg, agent.intention_dim, self.frame_id)
        if im is None:
            return
        with self._lock:
            if self.agent is None:  # released meanwhile
                return
            entry = self._pending.pop(im.stamp_ns, None)
            if entry is not None:
                if not self._pending:
                    self._timer.cancel()
                self._decide(entry[1], im, entry[2])
            elif im.stamp_ns not in self._decided:
                self._intentions[im.stamp_ns] = im
                while len(self._intentions) > 50:
                    del self._intentions[min(self._intentions)]

    def _on_timeout(self) -> None:
        with self._lock:
            self._timer.cancel()  # one-shot
            if not self._active or self.agent is None:
                self._pending.clear()
                return
            now = time.monotonic()
            for stamp, (arrival, sm, prepared) in list(self._pending.items()):
                if now - arrival >= self.intention_timeout_s - 1e-3:
                    del self._pending[stamp]
                    self._fallback(sm, prepared)
            if self._pending:  # not due yet (re-armed late): wait for the rest
                self._timer.reset()

    def _fallback(self, sm, prepared=None) -> None:
        self.fallbacks += 1
        self.drops.extra["fallbacks_without_intentions"] = self.fallbacks
        if self._warn():
            self.get_logger().warning(
                f"no intentions for stamp {sm.stamp_ns} within "
                f"{self.intention_timeout_s} s: deciding from states alone "
                f"({self.fallbacks} so far)"
            )
        self._decide(sm, None, prepared)

    def _prepare(self, sm):
        """State ``sm`` observed by the decision pipeline: its padded table, SV histories,
        decoded futures and, for a ``plan_features`` checkpoint, the candidates' check
        (everything its decision needs besides the intentions)."""
        return self.pipeline.observe(sm.padded(self.agent.n_svs), sm.episode, sm.step)

    def _decide(self, sm, im, prepared=None) -> None:
        """Answer state ``sm`` with intentions ``im`` (None: from the states alone);
        ``prepared``: :meth:`_prepare` of ``sm`` made while it waited, else made now."""
        obs = prepared if prepared is not None else self._prepare(sm)
        intentions = None if im is None else im.for_table(obs.table)
        vetoes = self.pipeline.vetoes
        action = self.pipeline.decide(obs, intentions)
        self._answer(sm, action, vetoes)
        self._show_maneuver(sm, action)
        self._decided.add(sm.stamp_ns)
        if len(self._decided) > 200:
            self._decided = set(sorted(self._decided)[-100:])


def main(args: list[str] | None = None) -> int:
    return run_node(PlannerNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
