"""The lifecycle shell of predictor_node, planner_node and decision_node:
:class:`AgentNode` (parameters, configure, ``~/reload``, release, the ``vehicle_states``
intake) and its two sides, :class:`PredictingNode` (intentions) and
:class:`DecidingNode` (maneuvers, the shield)."""

from __future__ import annotations

from sensor_msgs.msg import Joy, PointCloud2

from intent_decision.ros import cdr, contracts, markers
from intent_decision.ros.checkpoints import reload_agent, resolve_checkpoint
from intent_decision.ros.diagnostics import DropCounter, SequenceGaps, Throttle
from intent_decision.ros.intake import accept_states
from intent_decision.ros.lifecycle import LifecycleShell, destroy_entities
from intent_decision.ros.parameters import (
    declare_agent_parameters,
    declare_autostart,
    declare_shield,
    frame_id,
    shield_config,
)
from intent_decision.ros.runner import freeze_gc


class AgentNode(LifecycleShell):
    """The lifecycle shell of predictor_node, planner_node and decision_node (a mixin
    before ``LifecycleNode``), as ros2/demos' lifecycle_py talker:

    * ``__init__`` names the node ``CONFIG_NAME`` (the section of its shipped defaults,
      see :func:`~intent_decision.ros.parameters.with_default_params`), declares the
      parameters (:func:`declare_agent_parameters`, the node's own of
      :meth:`_declare_parameters`, ``autostart``, default ``AUTOSTART``) and sets the
      state kept over the node's life; nothing is made there.
    * ``on_configure`` reads every parameter, loads the agent (:meth:`_load_agent`), opens
      the /diagnostics counter, calls the node's :meth:`_configure` (its parameters,
      stages, publishers, subscriptions and timers, each made through :meth:`_own`) and
      serves ``~/reload``. A failure is logged and releases what was made (FAILURE; a
      retry may work). So cleanup -> configure re-reads everything, a new ``checkpoint``
      included.
    * ``on_activate`` / ``on_deactivate`` start and stop processing (``_active``; the
      lifecycle publishers follow).
    * ``on_cleanup`` / ``on_shutdown`` release what configure made (:meth:`_release`):
      publishers, subscriptions, the service, timers, the /diagnostics publisher and the
      loaded model.

    A node defines ``CONFIG_NAME``, :meth:`_configure` (which subscribes :meth:`_on_states`
    to ``vehicle_states``) and :meth:`_on_state`, and optionally
    :meth:`_declare_parameters`, :meth:`_forget` (drop its own state at release),
    :meth:`_description` and :meth:`_graphs`; its other callbacks take ``self._lock`` and
    return when ``self.agent`` is None (released meanwhile).
    """

    CONFIG_NAME: str  # the node's name and the section of its defaults (config/<name>.yaml)
    AUTOSTART = False  # the ``autostart`` default (the node's shipped YAML repeats it)
    agent = None
    pipeline = None  # the DecisionPipeline of the loaded agent, while configured
    drops: DropCounter | None = None

    def __init__(self, **kwargs) -> None:
        """The node ``CONFIG_NAME`` (``kwargs``: those of rclpy's ``LifecycleNode``), its
        parameters declared, the state kept over its life (counters, stamp checks) set."""
        super().__init__(self.CONFIG_NAME, **kwargs)
        declare_agent_parameters(self)
        self._declare_parameters()
        declare_autostart(self, self.AUTOSTART)
        self.agent = None
        self.pipeline = None
        self.drops = None
        self.frame_id = contracts.FRAME_ID  # read at configure
        self._active = False
        self._entities: list = []
        self._mono = contracts.StampMonotonicity()
        self._gaps = SequenceGaps()
        self.superseded = 0
        self.svs_beyond = 0

    # ------------------------------------------------------------------ to define
    def _declare_parameters(self) -> None:
        """Declare the node's own parameters (after the agent's, before ``autostart``)."""

    def _configure(self) -> None:
        """The node's part of ``on_configure`` (the agent is loaded); raise ValueError."""
        raise NotImplementedError

    def _on_state(self, sm) -> None:
        """The node's answer to the checked state ``sm`` (under ``self._lock``, with the
        agent loaded)."""
        raise NotImplementedError

    def _forget(self) -> None:
        """Drop the node's own configured state (stages, queues) at release."""

    def _description(self) -> str:
        return str(self.checkpoint)

    def _pipeline(self):
        """The :class:`~intent_decision.planning.pipeline.DecisionPipeline` of the loaded
        agent (a node that decides overrides it); raise ValueError."""
        from intent_decision.planning.pipeline import DecisionPipeline

        return DecisionPipeline(self.agent, decides=False)

    def _graphs(self) -> tuple[str, ...]:
        """Inference graphs to prepare at configure (traced with the torch backend, so the
        first message does not wait for it)."""
        return ()

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state):
        from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
        from rclpy.lifecycle import TransitionCallbackReturn
        from std_srvs.srv import Trigger

        self.checkpoint = str(self.get_parameter("checkpoint").value)
        self.scenario = str(self.get_parameter("scenario").value)
        self.stream_qos = str(self.get_parameter("stream_qos").value)
        if not self._load_agent():  # also re-reads backend
            return TransitionCallbackReturn.FAILURE
        self.drops = DropCounter.reopen(
            self, self.drops, superseded=self.superseded, svs_beyond_capacity=self.svs_beyond
        )
        try:
            self.frame_id = frame_id(self)
            self.pipeline = self._pipeline()
            self._configure()
            graphs = self._graphs()
            if graphs:
                self.agent.prepare(*graphs)
        except ValueError as exc:
            self.get_logger().error(f"cannot configure: {exc}")
            self._release()
            return TransitionCallbackReturn.FAILURE
        # its own callback group: answered while a decision runs
        self._own(
            self.create_service(
                Trigger,
                "~/reload",
                self._answer_reload,
                callback_group=MutuallyExclusiveCallbackGroup(),
            )
        )
        self.drops.extra["checkpoint"] = self.checkpoint
        self.drops.extra["weights_crc32"] = self.agent.weights_crc32()
        self.get_logger().info(f"configured: {self._description()}")
        freeze_gc()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state):
        self._active = True
        return super().on_activate(state)

    def on_deactivate(self, state):
        self._active = False
        return super().on_deactivate(state)

    def _own(self, entity):
        """Keep ``entity`` (a publisher, subscription, service or timer made at configure)
        for :meth:`_release`; returns it."""
        self._entities.append(entity)
        return entity

    def _publisher(self, msg_type, topic: str, qos):
        """A lifecycle publisher made at configure (kept by :meth:`_own`)."""
        return self._own(self.create_lifecycle_publisher(msg_type, topic, qos))

    def _subscribe_cdr(self, topic: str, callback, qos, group) -> None:
        """Subscribe ``callback`` to the PointCloud2 stream ``topic`` in callback group
        ``group``, serialized (a raw subscription: the callback decodes the CDR with
        :func:`cdr.states_from_cdr` / :func:`cdr.intentions_from_cdr`)."""
        self._own(
            self.create_subscription(
                PointCloud2, topic, callback, qos, callback_group=group, raw=True
            )
        )

    def _release(self) -> None:
        """Stop processing and destroy what configure made (after a running callback)."""
        self._active = False
        with self._lock:
            destroy_entities(self, self._entities)
            if self.drops is not None:
                self.drops.close()
            self.agent = self.pipeline = None
            self._forget()

    # ------------------------------------------------------------------ the agent
    def _load_agent(self) -> bool:
        """Re-read ``backend``, resolve and load the checkpoint into ``self.agent``;
        False (logged) when it cannot, so ``on_configure`` fails and a retry may work."""
        from intent_decision.models.agent import IntentAgent

        self.backend = self.get_parameter("backend").value  # may change between configures
        try:
            self.checkpoint = resolve_checkpoint(self.checkpoint, self.scenario)
            self.agent = IntentAgent.load(
                self.checkpoint, self.scenario or None, self.backend or None
            )
        except (ValueError, OSError) as exc:
            self.get_logger().error(f"cannot load checkpoint {self.checkpoint!r}: {exc}")
            return False
        return True

    def _answer_reload(self, request, response):
        """``~/reload`` (std_srvs/Trigger): re-read the ``checkpoint`` parameter (the
        trainer sets it before calling) and swap the weights in place; the new checksum
        goes to /diagnostics, the answer is success and one line. A bad checkpoint leaves
        the old weights running."""
        path = resolve_checkpoint(self.get_parameter("checkpoint").value, self.scenario)
        try:
            crc = reload_agent(self.agent, path, self._lock)
            response.success, response.message = True, f"reloaded {path} (weights crc32 {crc})"
            self.checkpoint = path
            self.drops.extra.update(checkpoint=path, weights_crc32=crc)
            self.drops.publish()
        except (ValueError, OSError, AttributeError) as exc:
            response.success, response.message = False, str(exc).splitlines()[0]
        self.get_logger().info(f"reload: {response.message}")
        return response

    def _supersede(self, n: int) -> None:
        """Count ``n`` states that get no answer because a newer one came."""
        self.superseded += n
        self.drops.extra["superseded"] = self.superseded

    def _intake(self, msg: bytes, info: dict):
        """The state message ``msg`` (serialized), checked, or None when inactive or
        dropped; states DDS overwrote in the queue are counted as superseded, SVs beyond
        the agent's capacity as ``svs_beyond_capacity``."""
        skipped = self._gaps.see(info)  # also while inactive: those were taken, not lost
        if not self._active:
            return None
        if skipped:
            self._supersede(skipped)  # overwritten in the queue before they were taken
        sm = accept_states(msg, self._mono, self.drops, self.frame_id)
        agent = self.agent
        if sm is None or agent is None:  # dropped, or released meanwhile
            return None
        beyond = sm.beyond(agent.n_svs)
        if beyond:
            self.svs_beyond += beyond
            self.drops.extra["svs_beyond_capacity"] = self.svs_beyond
        return sm

    def _on_states(self, msg: bytes, info: dict) -> None:
        """The callback of the ``vehicle_states`` subscription (raw, with its message
        info): the state checked (:meth:`_intake`), then :meth:`_on_state` under
        ``self._lock`` unless the agent was released meanwhile."""
        sm = self._intake(msg, info)
        if sm is None:
            return
        with self._lock:
            if self.agent is not None:  # else released meanwhile
                self._on_state(sm)


class PredictingNode(AgentNode):
    """The :class:`AgentNode` of the nodes that publish the SVs' intentions
    (predictor_node, decision_node): the ``intentions`` publisher and, for display,
    ``predicted_trajectories``."""

    def _configure_prediction(self, qos) -> None:
        """The publishers of ``intentions`` (the stream QoS ``qos``) and
        ``predicted_trajectories``."""
        from visualization_msgs.msg import MarkerArray

        self.pub_int = self._publisher(PointCloud2, contracts.TOPIC_INTENTIONS, qos)
        self.pub_markers = self._publisher(
            MarkerArray, contracts.TOPIC_TRAJECTORIES, contracts.QOS_RELIABLE
        )

    def _show_trajectories(self, sm, ids, hist, mask) -> None:
        """The decoded futures of the present SVs ``ids`` (their ``hist``/``mask`` rows
        first) with a cube per vehicle of state ``sm`` on ``predicted_trajectories``, only
        while someone subscribes (display only, after the answer); ``ids`` None: the
        vehicles alone."""
        if self.pub_markers.get_subscription_count() == 0:
            return
        if ids is None:  # no predictor: the vehicles alone
            ids, traj = (), ()
        else:
            k = len(ids)
            traj = self.agent.decode_trajectories(hist[:k], mask[:k])
        self.pub_markers.publish(
            markers.trajectories_to_markers(ids, traj, sm.stamp_ns, sm.table, self.frame_id)
        )


class DecidingNode(AgentNode):
    """The :class:`AgentNode` of the nodes that answer states with maneuvers
    (planner_node, decision_node): the ``shield*`` parameters (:func:`declare_shield`),
    which give the decision pipeline its safety layer, the ``maneuver`` and, for display,
    ``maneuver_marker`` publishers and the answer (:meth:`_answer`), counted in
    ``decisions``."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.decisions = 0
        self._veto_log = Throttle(2.0)

    def _declare_parameters(self) -> None:
        super()._declare_parameters()
        declare_shield(self)

    def _pipeline(self):
        """The decision pipeline with the safety layer of the ``shield*`` parameters or of
        ``interactive`` (read now).

        :raises ValueError: ``shield*`` parameters that do not fit the checkpoint, or both.
        """
        from intent_decision.planning.pipeline import DecisionPipeline
        from intent_decision.planning.route import use_map

        try:
            use_map(self.agent.scenario, str(self.get_parameter("map").value) or None)
        except (ValueError, OSError, RuntimeError) as exc:
            raise ValueError(f"the map: {str(exc).splitlines()[0]}") from None
        planner = None
        if self.get_parameter("interactive").value:
            from intent_decision.planning.interactive import InteractiveConfig

            planner = InteractiveConfig.for_scenario(self.agent.scenario)
        try:
            return DecisionPipeline(self.agent, shield_config(self), planner=planner)
        except ValueError as exc:
            raise ValueError(f"the safety layer: {exc}") from None

    def _configure_maneuver(self) -> None:
        """The shield's vetoes on /diagnostics (``shield_vetoes``, while it runs) and the
        publishers of ``maneuver`` and ``maneuver_marker``."""
        from visualization_msgs.msg import Marker

        if self.pipeline.safety is not None:
            self.drops.extra["shield_vetoes"] = self.pipeline.vetoes
        else:
            self.drops.extra.pop("shield_vetoes", None)
        self.pub = self._publisher(Joy, contracts.TOPIC_MANEUVER, contracts.QOS_COMMAND)
        self.pub_maneuver_marker = self._publisher(
            Marker, contracts.TOPIC_MANEUVER_MARKER, contracts.QOS_RELIABLE
        )

    def _answer(self, sm, action: int, vetoes: int) -> None:
        """Publish ``action``, the pipeline's maneuver for state ``sm`` (``vetoes``: the
        safety layer's count before it decided), and count it."""
        if self.pipeline.safety is not None:
            now = self.pipeline.vetoes
            self.drops.extra["shield_vetoes"] = now
            shield = self.pipeline.shield
            if now > vetoes and self._veto_log():
                if shield is not None:
                    last = shield.stats.last
                    self.get_logger().info(
                        f"shield: {last['proposal']} vetoed for {last['action']} "
                        f"({now} of {shield.stats.decisions} so far)"
                    )
                else:
                    self.get_logger().info(f"interactive planner: {now} proposals replaced")
        self.pub.publish(cdr.maneuver_cdr(action, sm.stamp_ns, self.frame_id))
        self.decisions += 1

    def _show_maneuver(self, sm, action: int) -> None:
        """The name of ``action`` above the ego of state ``sm`` on ``maneuver_marker``,
        only while someone subscribes (display only, after the answer)."""
        if self.pub_maneuver_marker.get_subscription_count() > 0:
            self.pub_maneuver_marker.publish(
                markers.maneuver_marker(action, sm.table, sm.stamp_ns, self.frame_id)
            )
