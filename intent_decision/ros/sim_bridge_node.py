"""sim_bridge_node: runs a scenario, publishes vehicle states + /clock, applies maneuvers.

Modes:

* ``lockstep`` (deterministic): publish state k, wait for the maneuver stamped with state
  k's stamp, step. A maneuver not arriving within ``deadline_s`` -> IDLE, counted.
* ``realtime``: one step per ``1 / policy_frequency`` s of wall time; the maneuver
  answering the current state is used if it arrives within ``min(deadline_s, period)``,
  else IDLE (counted).

Sim time: ``/clock`` is published once one period before the first state (1 s − 1 /
``policy_frequency``, when the subscribers are matched), then with each state's stamp:
1 s for the first, advancing by exactly ``1 / policy_frequency`` per published state over
the whole run (never reset between episodes), so stamps are unique and increasing and
every node can pair messages by stamp.

Lifecycle (as ros2/demos' lifecycle_py talker): ``on_configure`` reads every parameter and
makes the publishers, the maneuver subscription and the /diagnostics counter;
``on_activate`` starts the run's thread (the episodes, from the first seed again on every
activation); ``on_deactivate`` stops it; ``on_cleanup`` / ``on_shutdown`` stop it and
release what configure made. ``autostart`` is true by default: the program configures and
activates the node at start and exits when the run is over (``done``); with
``autostart:=false`` it waits for a lifecycle manager.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Joy, PointCloud2
from std_msgs.msg import String

from intent_decision.maneuvers import IDLE
from intent_decision.ros import contracts, markers
from intent_decision.ros.diagnostics import DropCounter
from intent_decision.ros.intake import decoded
from intent_decision.ros.lifecycle import LifecycleShell, destroy_entities
from intent_decision.ros.parameters import (
    DEFAULT_SCENARIO,
    declare,
    declare_autostart,
    declare_frame_id,
    frame_id,
)
from intent_decision.ros.runner import run_node

START_NS = 1_000_000_000
MODES = ("lockstep", "realtime")


class SimBridgeNode(LifecycleShell, LifecycleNode):
    CONFIG_NAME = "sim_bridge"  # defaults: config/sim_bridge.yaml

    def __init__(self, **kwargs) -> None:
        super().__init__("sim_bridge", **kwargs)
        declare(self, "scenario", DEFAULT_SCENARIO, "scenario name (make_env)")
        declare(self, "episodes", 3, "episodes to run", lo=1, hi=100000)
        declare(self, "seed", 0, "first evaluation seed", lo=0, hi=999999)
        declare(self, "mode", "lockstep", "lockstep | realtime")
        declare(self, "deadline_s", 5.0, "wait for a maneuver before IDLE [s]", lo=0.001, hi=3600.0)
        declare(self, "publish_frames", False, "publish rendered frames")
        declare(self, "stream_qos", "reliable", "reliable | sensor_data")
        # 3: predictor, planner and trainer (``intent-decision stack`` sets its own count)
        declare(self, "wait_for_subscribers", 3, "states subscribers to wait for", lo=0, hi=100)
        declare(self, "start_timeout_s", 30.0, "max wait for subscribers [s]", lo=0.0, hi=3600.0)
        declare(self, "overrides", "{}", "JSON ScenarioConfig overrides")
        declare_frame_id(
            self,
            "header.frame_id of the vehicle_states published (the scenario's road frame by "
            "that name; the nodes taking them must have the same frame_id)",
        )
        declare_autostart(
            self,
            True,  # sim_bridge.yaml repeats it
            "configure and activate at start, run the episodes and exit; false: wait for "
            "lifecycle_msgs/srv/ChangeState on ~/change_state",
        )
        self._cv = threading.Condition()
        self._answers: dict[int, int] = {}
        self._awaited: int | None = None
        self.deadline_misses = 0
        self.unmatched = 0
        self.results: list[dict] = []
        self.done = threading.Event()  # the run is over (or asked to stop)
        self.error = ""  # why the last configure failed
        self.drops: DropCounter | None = None
        self.pub_frames = None
        self._entities: list = []
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def read_parameters(self) -> None:
        """Every parameter into its attribute (at each configure).

        :raises ValueError: a ``mode``, ``seed`` + ``episodes``, ``stream_qos`` or
            ``frame_id`` that cannot run (one line).
        """
        from intent_decision.seeding import check_eval_seeds

        get = lambda name: self.get_parameter(name).value  # noqa: E731
        self.scenario = str(get("scenario"))
        self.episodes, self.seed = int(get("episodes")), int(get("seed"))
        self.mode = str(get("mode"))
        self.deadline_s = float(get("deadline_s"))
        self.publish_frames = bool(get("publish_frames"))
        self.stream_qos = str(get("stream_qos"))
        self.wait_subscribers = int(get("wait_for_subscribers"))
        self.start_timeout_s = float(get("start_timeout_s"))
        self.overrides = str(get("overrides"))
        self.frame_id = frame_id(self)
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        self.seeds = check_eval_seeds(self.seed, self.episodes)
        contracts.stream_qos(self.stream_qos)

    def on_configure(self, state: State) -> TransitionCallbackReturn:
        try:
            self.read_parameters()
        except ValueError as exc:
            self.error = str(exc).splitlines()[0]
            self.get_logger().error(f"cannot configure: {self.error}")
            return TransitionCallbackReturn.FAILURE
        qos = contracts.stream_qos(self.stream_qos)
        self.error = ""
        own = self._entities.append
        self.pub_states = self.create_lifecycle_publisher(PointCloud2, contracts.TOPIC_STATES, qos)
        self.pub_clock = self.create_lifecycle_publisher(
            Clock, contracts.TOPIC_CLOCK, contracts.QOS_CLOCK
        )
        self.pub_events = self.create_lifecycle_publisher(
            String, contracts.TOPIC_EPISODE_EVENTS, contracts.QOS_EVENTS
        )
        for pub in (self.pub_states, self.pub_clock, self.pub_events):
            own(pub)
        if self.publish_frames:
            self.pub_frames = self.create_lifecycle_publisher(
                Image, contracts.TOPIC_FRAMES, contracts.QOS_SENSOR
            )
            own(self.pub_frames)
        self.drops = DropCounter.reopen(self, self.drops, deadline_misses=self.deadline_misses)
        own(
            self.create_subscription(
                Joy,
                contracts.TOPIC_MANEUVER,
                self._on_maneuver,
                contracts.QOS_COMMAND,
                callback_group=MutuallyExclusiveCallbackGroup(),
            )
        )
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        ret = super().on_activate(state)  # the lifecycle publishers first
        self.done.clear()
        self.results, self.deadline_misses, self.unmatched = [], 0, 0
        self.drops.extra["deadline_misses"] = 0
        self._thread = threading.Thread(target=self._run_safe, daemon=True)
        self._thread.start()
        return ret

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self._stop()
        return super().on_deactivate(state)

    def _stop(self, timeout_s: float = 10.0) -> None:
        """End the run's thread (at its next wait) and wait for it."""
        with self._cv:
            self.done.set()
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def _release(self) -> None:
        self._stop()
        destroy_entities(self, self._entities)
        self.pub_frames = None
        if self.drops is not None:
            self.drops.close()

    # ------------------------------------------------------------------ maneuvers
    def _on_maneuver(self, msg: Joy) -> None:
        answer = decoded(self.drops, contracts.msg_to_maneuver, msg)
        if answer is None:
            return
        stamp, action = answer
        with self._cv:
            if stamp == self._awaited:
                self._answers[stamp] = action
                self._cv.notify_all()
            else:
                self.unmatched += 1

    def _wait_answer(self, stamp: int, timeout: float) -> int | None:
        end = time.monotonic() + timeout
        with self._cv:
            while stamp not in self._answers:
                left = end - time.monotonic()
                if left <= 0 or self.done.is_set():
                    return None
                self._cv.wait(left)
            return self._answers.pop(stamp)

    # ------------------------------------------------------------------ episode loop
    def _run_safe(self) -> None:
        try:
            self._run()
        except Exception as exc:
            self.get_logger().error(f"bridge failed: {type(exc).__name__}: {exc}")
        finally:
            self.done.set()

    def _wait_for_subscribers(self) -> None:
        end = time.monotonic() + self.start_timeout_s
        while time.monotonic() < end and not self.done.is_set():
            if self.pub_states.get_subscription_count() >= self.wait_subscribers and (
                self.wait_subscribers == 0 or self.count_publishers(contracts.TOPIC_MANEUVER)
            ):
                time.sleep(0.3)  # let discovery settle on both sides
                return
            time.sleep(0.05)
        self.get_logger().warning("starting without all expected subscribers")

    def _publish_state(self, table: np.ndarray, stamp: int, episode: int, step: int) -> None:
        self.pub_clock.publish(Clock(clock=contracts.ns_to_stamp(stamp)))
        self.pub_states.publish(
            contracts.table_to_states(table, stamp, episode, step, self.frame_id)
        )

    def _event(self, **event) -> None:
        self.pub_events.publish(contracts.event_to_msg(event))

    def _run(self) -> None:
        """The run (the thread started at activate): every episode of ``seeds``, then
        the ``run_complete`` event and :meth:`_drain`; ends early when asked to stop."""
        import json

        from intent_decision.scenarios import get_scenario, make_env

        overrides = json.loads(self.overrides or "{}")
        cfg = get_scenario(self.scenario).with_overrides(**overrides)
        period_ns = round(1e9 / cfg.policy_frequency)
        env = make_env(
            self.scenario, render_mode="rgb_array" if self.publish_frames else None, **overrides
        )
        self._wait_for_subscribers()
        # sim time one period before the first state, once the subscribers are matched
        # (published before, it would reach nobody and be missing from every bag)
        stamp = START_NS - period_ns
        self.pub_clock.publish(Clock(clock=contracts.ns_to_stamp(stamp)))
        try:
            for episode, seed in enumerate(self.seeds):
                stamp = self._episode(env, episode, seed, stamp, period_ns)
                if stamp is None:  # asked to stop
                    return
            self._event(event="end", episode=-1, outcome="run_complete", episodes=len(self.seeds))
        finally:
            env.close()
        self._drain()

    def _episode(self, env, episode: int, seed: int, stamp: int, period_ns: int) -> int | None:
        """Episode ``episode`` from ``seed``, its states stamped every ``period_ns`` after
        ``stamp``: the stamp of its terminal state, or None when the run was asked to stop
        meanwhile."""
        period_s = period_ns / 1e9
        obs, info = env.reset(seed=seed)
        self._event(
            event="start",
            episode=episode,
            seed=seed,
            scenario=self.scenario,
            stamp_ns=stamp + period_ns,
        )
        step, ret, misses_before = 0, 0.0, self.deadline_misses
        terminated = truncated = False
        while not (terminated or truncated):
            stamp += period_ns
            t0 = time.monotonic()
            action = self._maneuver_for(env, obs, stamp, episode, step, period_s)
            if action is None:  # asked to stop
                return None
            obs, reward, terminated, truncated, info = env.step(action)
            ret += float(reward)
            self._event(
                event="step",
                episode=episode,
                step=step,
                stamp_ns=stamp,
                action=int(action),
                reward=float(reward),
                terminated=bool(terminated),
                truncated=bool(truncated),
            )
            step += 1
            if self.mode == "realtime":
                time.sleep(max(0.0, period_s - (time.monotonic() - t0)))
        # the terminal state (future of the last step; nobody needs to answer it)
        stamp += period_ns
        with self._cv:
            self._awaited = None
        self._publish_state(obs, stamp, episode, step)
        outcome = info.get("outcome") or ("timeout" if truncated else "collision")
        self._end_episode(
            {
                "event": "end",
                "episode": episode,
                "seed": seed,
                "outcome": outcome,
                "time": float(info.get("time", step * period_s)),
                "return": ret,
                "steps": step,
                "stamp_ns": stamp,
                "deadline_misses": self.deadline_misses - misses_before,
            }
        )
        return stamp

    def _maneuver_for(
        self, env, obs, stamp: int, episode: int, step: int, period_s: float
    ) -> int | None:
        """Publish state ``stamp`` (and its frame) and wait for the maneuver answering it
        (lockstep: ``deadline_s``; realtime: at most one period): IDLE, counted, when none
        comes in time; None when the run was asked to stop meanwhile."""
        with self._cv:
            self._awaited = stamp
        self._publish_state(obs, stamp, episode, step)
        if self.pub_frames is not None:
            self.pub_frames.publish(markers.frame_to_image(env.render(), stamp))
        timeout = self.deadline_s if self.mode == "lockstep" else min(self.deadline_s, period_s)
        action = self._wait_answer(stamp, timeout)
        if self.done.is_set():
            return None
        if action is None:
            action = IDLE
            self.deadline_misses += 1
            self.drops.extra["deadline_misses"] = self.deadline_misses
            self.get_logger().warning(f"no maneuver for stamp {stamp} within {timeout:.3f} s: IDLE")
        return action

    def _end_episode(self, result: dict) -> None:
        """An episode's ``end`` event ``result``: kept in :attr:`results`, published and
        logged."""
        self.results.append(result)
        self.pub_events.publish(contracts.event_to_msg(result))
        self.get_logger().info(
            f"episode {result['episode']} (seed {result['seed']}): {result['outcome']} after "
            f"{result['steps']} steps, t={result['time']:.1f} s, return {result['return']:.3f}"
        )

    def _drain(self, timeout_s: float = 5.0) -> None:
        """Wait until every reliable subscriber (a recorder too) has acknowledged what was
        published, so exiting right after loses nothing in flight."""
        from rclpy.duration import Duration

        end = time.monotonic() + timeout_s
        for pub in (self.pub_states, self.pub_clock, self.pub_events):
            left = max(0.0, end - time.monotonic())
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))


def main(args: list[str] | None = None) -> int:
    """The node program (:func:`~intent_decision.ros.runner.run_node`, as every node's):
    its parameters checked at start (a bad one: one line on stderr, exit 2), autostart,
    then it exits once the run is over (``done``)."""
    return run_node(SimBridgeNode, args, check=SimBridgeNode.read_parameters, until=_run_over)


def _run_over(node: SimBridgeNode) -> bool:
    return node.done.is_set()


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv))
