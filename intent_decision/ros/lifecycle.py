"""The lifecycle of every node: ``autostart`` (configure + activate at start), the
shutdown transition at exit, the release of what a configure made
(:func:`destroy_entities`) and :class:`LifecycleShell`, whose ``on_cleanup`` and
``on_shutdown`` both release it."""

from __future__ import annotations

import contextlib


def autostart(node) -> None:
    """Configure, then activate ``node`` when its ``autostart`` parameter is true."""
    from lifecycle_msgs.msg import State

    if not node.has_parameter("autostart") or not node.get_parameter("autostart").value:
        return
    node.trigger_configure()
    if node._state_machine.current_state[0] != State.PRIMARY_STATE_INACTIVE:
        node.get_logger().error("autostart: configure failed; the node stays unconfigured")
        return
    node.trigger_activate()
    node.get_logger().info("autostart: configured and active")


def shutdown_lifecycle(node) -> None:
    """Take a lifecycle node through its shutdown transition at exit (its
    ``on_shutdown`` releases what configure made), unless it is finalized already."""
    from rclpy.lifecycle import LifecycleNode

    if not isinstance(node, LifecycleNode):
        return
    if node._state_machine.current_state[1] == "finalized":
        return
    try:
        node.trigger_shutdown()
    except Exception:  # the context is gone (Ctrl-C): release without the state machine
        with contextlib.suppress(Exception):
            node.on_shutdown(None)


def destroy_entities(node, entities: list) -> None:
    """Destroy what a node made (lifecycle and plain publishers, subscriptions, services,
    clients, timers), newest first, and empty ``entities``."""
    from rclpy.client import Client
    from rclpy.lifecycle.publisher import LifecyclePublisher
    from rclpy.publisher import Publisher
    from rclpy.service import Service
    from rclpy.subscription import Subscription
    from rclpy.timer import Timer

    destroyers = (  # a LifecyclePublisher is a Publisher: it comes first
        (LifecyclePublisher, node.destroy_lifecycle_publisher),
        (Publisher, node.destroy_publisher),
        (Subscription, node.destroy_subscription),
        (Service, node.destroy_service),
        (Client, node.destroy_client),
        (Timer, node.destroy_timer),
    )
    while entities:
        entity = entities.pop()
        destroy = next((d for kind, d in destroyers if isinstance(entity, kind)), None)
        if destroy is None:
            raise TypeError(f"cannot destroy {entity!r}")
        destroy(entity)


class LifecycleShell:
    """``on_cleanup`` and ``on_shutdown`` of every node (a mixin before ``LifecycleNode``):
    both release what ``on_configure`` made, through the node's ``_release()``."""

    def _release(self) -> None:
        raise NotImplementedError

    def on_cleanup(self, state):
        from rclpy.lifecycle import TransitionCallbackReturn

        self._release()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state):
        from rclpy.lifecycle import TransitionCallbackReturn

        self._release()
        return TransitionCallbackReturn.SUCCESS
