"""Pieces shared by the four nodes: drop counting + /diagnostics, parameters, main()."""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Callable

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.node import Node

from intent_decision.ros import contracts


class DropCounter:
    """Counts dropped messages per reason, logs them throttled, publishes /diagnostics."""

    def __init__(self, node: Node, period_s: float = 1.0) -> None:
        self.node = node
        self.counts: Counter[str] = Counter()
        self.extra: dict[str, object] = {}
        self._pub = node.create_publisher(
            contracts.DiagnosticArray, contracts.TOPIC_DIAGNOSTICS, contracts.QOS_DIAGNOSTICS
        )
        self._last_log: dict[str, float] = {}
        self._dirty = True
        self._timer = node.create_timer(
            period_s, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )

    def drop(self, reason: str, message: str) -> None:
        self.counts[reason] += 1
        self._dirty = True
        now = time.monotonic()
        if now - self._last_log.get(reason, -1e9) >= 2.0:
            self._last_log[reason] = now
            self.node.get_logger().warning(
                f"dropped message ({reason}, {self.counts[reason]} so far): {message}"
            )
        self.publish()

    def publish(self) -> None:
        stamp = self.node.get_clock().now().nanoseconds
        self._pub.publish(
            contracts.diagnostics_msg(self.node.get_name(), stamp, dict(self.counts), self.extra)
        )
        self._dirty = False


class Throttle:
    """True at most once per ``period_s`` (wall clock)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._last = -1e18

    def __call__(self) -> bool:
        now = time.monotonic()
        if now - self._last >= self.period_s:
            self._last = now
            return True
        return False


def declare(
    node: Node,
    name: str,
    default,
    description: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    read_only: bool = False,
):
    """Declare a parameter with a descriptor (and a range for numbers); returns its value."""
    kwargs: dict = {"description": description, "read_only": read_only}
    if lo is not None and hi is not None:
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            kwargs["integer_range"] = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        elif isinstance(default, float):
            kwargs["floating_point_range"] = [
                FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)
            ]
    node.declare_parameter(name, default, ParameterDescriptor(**kwargs))
    return node.get_parameter(name).value


def resolve_checkpoint(checkpoint: str, scenario: str) -> str:
    """The ``checkpoint`` parameter, or the shipped default of ``scenario`` when it is ''.

    :raises ValueError: when both are empty.
    """
    if checkpoint:
        return checkpoint
    if not scenario:
        raise ValueError("set the 'checkpoint' parameter (or 'scenario' for its shipped weights)")
    from intent_decision.resources import default_checkpoint

    return str(default_checkpoint(scenario))


def weights_checksum(model) -> str:
    """CRC32 (8 hex digits) over a model's ``state_dict`` tensors, in key order.

    Published by predictor/planner on /diagnostics (``weights_crc32``) and in the reload
    answer, so a client can tell which weights a node is running.
    """
    import zlib

    crc = 0
    for key, value in model.state_dict().items():
        crc = zlib.crc32(key.encode(), crc)
        crc = zlib.crc32(value.detach().cpu().contiguous().numpy().tobytes(), crc)
    return f"{crc:08x}"


def reload_agent(agent, path: str, lock) -> str:
    """Swap ``path``'s weights into ``agent``; returns the new weights checksum.

    The checkpoint is read and checked *outside* ``lock`` (disk + unpickling is the slow
    part); only the in-place ``load_state_dict`` holds it, so a reload blocks a running
    prediction/decision for well under a millisecond and vice versa.
    """
    from intent_decision.models.checkpoint import CheckpointMismatchError, load_checkpoint

    ckpt = load_checkpoint(path, agent.scenario)
    if ckpt.model_config != agent.model.config:  # checked before the lock, too
        raise CheckpointMismatchError(
            f"{path}: model config differs from the loaded agent's; load it instead"
        )
    with lock:
        agent.apply_checkpoint(ckpt, path)
        return weights_checksum(agent.model)


def accept_states(msg, monotonic, drops):
    """Decode a ``vehicle_states`` message, or drop and count it (``None``).

    Checks the contract (:func:`contracts.states_to_table`) and that stamps increase
    (``monotonic``); episode 0 step 0 starts a new run, so the stamp order restarts there.
    """
    try:
        states = contracts.states_to_table(msg)
        if states.episode == 0 and states.step == 0:
            monotonic.reset()
        monotonic.check(states.stamp_ns)
    except contracts.ContractError as exc:
        drops.drop(exc.reason, str(exc))
        return None
    return states


def finish_agent_configure(node, description: str, graphs: tuple[str, ...] = ()) -> None:
    """End of ``on_configure`` of the predictor and the planner (model just loaded).

    Prepares the inference ``graphs`` the node runs (traces them with the ``torch``
    backend, so the first message does not wait for it), serves ``~/reload`` in its own
    callback group (answered while a decision runs), names the running weights on
    /diagnostics, logs ``configured: <description>`` and freezes the objects allocated
    so far out of the garbage collector's reach.
    """
    if graphs:
        node.agent.prepare(*graphs)
    from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
    from std_srvs.srv import Trigger

    node._srv = node.create_service(
        Trigger,
        "~/reload",
        lambda request, response: answer_reload(node, response),
        callback_group=MutuallyExclusiveCallbackGroup(),
    )
    node.drops.extra["checkpoint"] = node.checkpoint
    node.drops.extra["weights_crc32"] = weights_checksum(node.agent.model)
    node.get_logger().info(f"configured: {description}")
    freeze_gc()


def answer_reload(node, response):
    """The ``~/reload`` service (std_srvs/Trigger) of the predictor and the planner.

    Re-reads the node's ``checkpoint`` parameter (the trainer sets it before calling),
    swaps the weights in place, publishes the new checksum on /diagnostics and answers
    with success and a one-line message; a bad checkpoint leaves the old weights running.
    """
    path = resolve_checkpoint(node.get_parameter("checkpoint").value, node.scenario)
    try:
        crc = reload_agent(node.agent, path, node._lock)
        response.success, response.message = True, f"reloaded {path} (weights crc32 {crc})"
        node.drops.extra.update(checkpoint=path, weights_crc32=crc)
        node.drops.publish()
    except (ValueError, OSError, AttributeError) as exc:
        response.success, response.message = False, str(exc).splitlines()[0]
    node.get_logger().info(f"reload: {response.message}")
    return response


def freeze_gc() -> None:
    """Move everything allocated so far (torch, the model) out of the cyclic GC's reach.

    Called at the end of ``on_configure``: a full (generation 2) collection then only
    scans objects made while running, instead of the ~250k objects of torch + rclpy + the
    model, which takes 0.2 s on a loaded 2-core box (a rare but huge latency spike).
    """
    import gc

    gc.collect()
    gc.freeze()


def make_executor(kind: str, threads: int = 2):
    """``single`` -> SingleThreadedExecutor, ``multi`` -> MultiThreadedExecutor(threads)."""
    if kind == "single":
        return SingleThreadedExecutor()
    if kind == "multi":
        return MultiThreadedExecutor(num_threads=threads)
    raise ValueError(f"executor must be 'single' or 'multi', got {kind!r}")


def executor_kind() -> str:
    """The executor a node process uses: env ``INTENT_DECISION_EXECUTOR`` (default single).

    Measured with bench/bench_ros_latency.py: on 2 cores one thread per process is faster
    (no GIL hand-over between executor threads); the reload services stay responsive
    because a decision/prediction takes ~1 ms and the reload swaps weights under a lock
    held only for the ``load_state_dict``.
    """
    import os

    return os.environ.get("INTENT_DECISION_EXECUTOR", "single")


def run_node(factory: Callable[[], Node], args: list[str] | None = None, threads: int = 2) -> int:
    """The demo_nodes_py main: init, spin, clean shutdown on Ctrl-C or external shutdown."""
    rclpy.init(args=args if args is not None else sys.argv)
    node = None
    rc = 0
    try:
        node = factory()
        executor = make_executor(executor_kind(), threads)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:  # bad parameters / checkpoint: one line, exit 2
        print(f"{exc}".splitlines()[0] if str(exc) else type(exc).__name__, file=sys.stderr)
        rc = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return rc
