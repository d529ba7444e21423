"""planner_node (lifecycle): vehicle states (+ intentions) -> maneuver (PPO policy).

Event-driven: states and intentions are paired by ``header.stamp`` and the maneuver is
decided *in the subscription callback* that completes a pair (whichever of the two
arrives second; intentions may arrive first). Nothing polls. If the intentions for a
state do not arrive within ``intention_timeout_s`` of wall time (the predictor is slow or
silent) a one-shot steady-clock timer (re-armed per waiting state, cancelled when the
pair completes) decides from the states alone (intentions ``None``) with a throttled
warning, so the planner never hangs. A newer state supersedes an older one of the *same
episode* still waiting (a stale answer is useless); the terminal state of an episode
(published right before the next episode's first state) is not superseded, so every
state the bridge publishes, terminal ones included, gets its maneuver (bags, trainer).
With two states waiting, the time-out is re-armed for the second, so the first may wait
up to twice ``intention_timeout_s``.
The maneuver is stamped with the state's stamp so the bridge can pair it in lockstep.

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
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from sensor_msgs.msg import Joy, PointCloud2

from intent_decision.ros import contracts
from intent_decision.ros.common import (
    DropCounter,
    Throttle,
    accept_states,
    declare,
    finish_agent_configure,
    resolve_checkpoint,
    run_node,
)


class PlannerNode(LifecycleNode):
    def __init__(self, **kwargs) -> None:
        super().__init__("planner", **kwargs)
        self.checkpoint = declare(self, "checkpoint", "", "agent checkpoint (.pt)")
        self.scenario = declare(self, "scenario", "", "expected scenario ('' = any)")
        self.stream_qos = declare(self, "stream_qos", "reliable", "reliable | sensor_data")
        self.backend = declare(
            self, "backend", "", "inference backend: numpy | torch ('' = the checkpoint's: numpy)"
        )
        self.intention_timeout_s = declare(
            self, "intention_timeout_s", 1.0, "wait for intentions [s]", lo=0.0, hi=60.0
        )
        declare(
            self,
            "shield",
            False,
            "prediction-based safety check (ours_shield): veto maneuvers whose ~2 s "
            "kinematic rollout collides with the SVs' decoded futures",
        )
        declare(self, "shield_horizon_s", 2.0, "shield rollout length [s]", lo=0.2, hi=3.2)
        declare(self, "shield_margin_m", 0.5, "shield collision clearance [m]", lo=0.0, hi=5.0)
        declare(self, "shield_predictions", "both", "shield SV futures: decoded | cv | both")
        self.agent = None
        self.shield = None  # PredictionShield while configured with shield:=true
        self._buffer = None  # the shield's SV histories (its own, one per episode)
        self._episode = None
        self._lock = threading.RLock()
        self._active = False
        self._pending: dict[int, tuple[float, object]] = {}  # stamp -> (arrival, StateMessage)
        self._intentions: dict[int, object] = {}  # stamp -> IntentionMessage
        self._decided: set[int] = set()
        self._mono = contracts.StampMonotonicity()
        self._warn = Throttle(2.0)
        self.fallbacks = 0
        self.decisions = 0
        self.drops: DropCounter | None = None
        self._handles = []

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
        try:
            self._configure_shield()
        except ValueError as exc:
            self.get_logger().error(f"cannot configure the shield: {exc}")
            self.agent = None
            return TransitionCallbackReturn.FAILURE
        qos = contracts.stream_qos(self.stream_qos)
        if self.drops is None:
            self.drops = DropCounter(self)
        self.pub = self.create_lifecycle_publisher(
            Joy, contracts.TOPIC_MANEUVER, contracts.QOS_COMMAND
        )
        group = MutuallyExclusiveCallbackGroup()
        self._handles = [
            self.create_subscription(
                PointCloud2, contracts.TOPIC_STATES, self._on_states, qos, callback_group=group
            ),
            self.create_subscription(
                PointCloud2,
                contracts.TOPIC_INTENTIONS,
                self._on_intentions,
                qos,
                callback_group=group,
            ),
        ]
        # one-shot intention time-out: armed (reset) when a state starts waiting,
        # cancelled when its intentions complete the pair; never fires otherwise
        self._timer = self.create_timer(
            max(self.intention_timeout_s, 1e-3),
            self._on_timeout,
            callback_group=group,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
            autostart=False,
        )
        finish_agent_configure(self, self.checkpoint, graphs=("actor",))
        return TransitionCallbackReturn.SUCCESS

    def _configure_shield(self) -> None:
        """Build the shield from the ``shield*`` parameters (read here, so a cleanup ->
        configure picks up new values); None with ``shield:=false``."""
        self.shield = self._buffer = None
        if not self.get_parameter("shield").value:
            return
        from intent_decision.features.trajectory_buffer import TrajectoryBuffer
        from intent_decision.planning.shield import PredictionShield, ShieldConfig

        config = ShieldConfig(
            horizon_s=float(self.get_parameter("shield_horizon_s").value),
            margin=float(self.get_parameter("shield_margin_m").value),
            predictions=str(self.get_parameter("shield_predictions").value),
        )
        agent = self.agent
        if config.predictions != "cv" and not agent.use_intentions:
            raise ValueError("the checkpoint has no predictor: use shield_predictions:=cv")
        dt = float(agent.model.config.spectral.dt)
        self.shield = PredictionShield(agent.scenario, config, dt=dt)
        if self.shield.steps > agent.horizon:
            raise ValueError(f"shield_horizon_s exceeds the predictor's {agent.horizon * dt} s")
        self._buffer = TrajectoryBuffer(agent.horizon)
        self._episode = None

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        self._active = True
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self._active = False
        with self._lock:
            self._timer.cancel()
            self._pending.clear()
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        self._active = False
        for h in self._handles:
            self.destroy_subscription(h)
        self._handles = []
        self.destroy_timer(self._timer)
        self.destroy_service(self._srv)
        self.destroy_publisher(self.pub)
        self.agent = self.shield = self._buffer = None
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
        with self._lock:
            for stamp in [k for k, (_, old) in self._pending.items() if old.episode == sm.episode]:
                del self._pending[stamp]  # superseded by a newer state of the same episode
            while len(self._pending) > 8:
                del self._pending[min(self._pending)]
            if not self.agent.use_intentions or sm.stamp_ns in self._intentions:
                if not self._pending:
                    self._timer.cancel()
                self._decide(sm, self._intentions.pop(sm.stamp_ns, None))
            elif self.intention_timeout_s <= 0.0:
                self._fallback(sm)
            else:
                self._pending[sm.stamp_ns] = (time.monotonic(), sm)
                self._timer.reset()  # (re)arm the one-shot time-out for this state
            for s in [s for s in self._intentions if s < sm.stamp_ns]:
                del self._intentions[s]

    def _on_intentions(self, msg: PointCloud2) -> None:
        if not self._active:
            return
        try:
            im = contracts.msg_to_intentions(msg, self.agent.intention_dim)
        except contracts.ContractError as exc:
            self.drops.drop(exc.reason, str(exc))
            return
        with self._lock:
            entry = self._pending.pop(im.stamp_ns, None)
            if entry is not None:
                if not self._pending:
                    self._timer.cancel()
                self._decide(entry[1], im)
            elif im.stamp_ns not in self._decided:
                self._intentions[im.stamp_ns] = im
                while len(self._intentions) > 50:
                    del self._intentions[min(self._intentions)]

    def _on_timeout(self) -> None:
        with self._lock:
            self._timer.cancel()  # one-shot
            if not self._active:
                self._pending.clear()
                return
            now = time.monotonic()
            for stamp, (arrival, sm) in list(self._pending.items()):
                if now - arrival >= self.intention_timeout_s - 1e-3:
                    del self._pending[stamp]
                    self._fallback(sm)
            if self._pending:  # not due yet (re-armed late): wait for the rest
                self._timer.reset()

    def _fallback(self, sm) -> None:
        self.fallbacks += 1
        self.drops.extra["fallbacks_without_intentions"] = self.fallbacks
        if self._warn():
            self.get_logger().warning(
                f"no intentions for stamp {sm.stamp_ns} within "
                f"{self.intention_timeout_s} s: deciding from states alone "
                f"({self.fallbacks} so far)"
            )
        self._decide(sm, None)

    def _decide(self, sm, im) -> None:
        agent = self.agent
        table = sm.padded(agent.n_svs)
        intentions = None if im is None else im.for_table(table)
        action = agent.act(table, intentions, deterministic=True)
        if self.shield is not None:
            action = self._shielded(sm, table, action)
        self.pub.publish(contracts.maneuver_to_msg(action, sm.stamp_ns))
        self.decisions += 1
        self._decided.add(sm.stamp_ns)
        if len(self._decided) > 200:
            self._decided = set(sorted(self._decided)[-100:])

    def _shielded(self, sm, table, proposal: int) -> int:
        """The shield's maneuver for ``proposal``: the SVs' futures decoded from the
        planner's own histories (the same numbers as ``evaluate --policy shield:CKPT``)."""
        if sm.episode != self._episode:  # a new episode: new histories, new tracking
            self._episode = sm.episode
            self._buffer.reset()
            self.shield.reset()
        self._buffer.push(table)
        futures = None
        if self.shield.config.predictions != "cv":
            hist, mask = self.agent.sv_histories(self._buffer, table)
            futures = self.agent.decode_trajectories(hist, mask)
        vetoes = self.shield.stats.vetoes
        action = self.shield.choose(table, futures, proposal)
        self.drops.extra["shield_vetoes"] = self.shield.stats.vetoes
        if self.shield.stats.vetoes > vetoes and self._warn():
            last = self.shield.stats.last
            self.get_logger().info(
                f"shield: {last['proposal']} vetoed for {last['action']} "
                f"({self.shield.stats.vetoes} of {self.shield.stats.decisions} so far)"
            )
        return action


def main(args: list[str] | None = None) -> int:
    return run_node(PlannerNode, args)


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
