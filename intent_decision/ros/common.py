"""Pieces shared by the nodes: drop counting + /diagnostics, publisher sequence gaps,
parameters (the shipped config/<node>.yaml as defaults, ``autostart``), main() with the
shutdown transition at exit, the prediction and shield stages, and :class:`AgentNode`,
the lifecycle shell of predictor_node, planner_node and decision_node, with its two
sides :class:`PredictingNode` (intentions) and :class:`DecidingNode` (maneuvers)."""

from __future__ import annotations

import contextlib
import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import TypeVar

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.node import Node
from sensor_msgs.msg import Joy, PointCloud2

from intent_decision.ros import contracts

T = TypeVar("T")


class DropCounter:
    """Counts dropped messages per reason, logs them throttled, publishes /diagnostics.

    Every reason of :data:`contracts.DROP_REASONS` and every key of ``extra`` (the node's
    own counters) is in the first report already, at 0.
    """

    def __init__(
        self,
        node: Node,
        period_s: float = 1.0,
        extra: dict[str, object] | None = None,
        counts: Counter[str] | None = None,
    ) -> None:
        self.node = node
        self.counts: Counter[str] = Counter({reason: 0 for reason in contracts.DROP_REASONS})
        self.counts.update(counts or {})  # those of an earlier configure of the node
        self.extra: dict[str, object] = dict(extra or {})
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

    @classmethod
    def reopen(cls, node: Node, old: DropCounter | None, **extra) -> DropCounter:
        """A counter for a node's (re)configure: ``old``'s counts and extra values kept
        (updated with ``extra``), so /diagnostics counts over the node's whole life."""
        if old is None:
            return cls(node, extra=extra)
        old.close()
        return cls(node, extra={**old.extra, **extra}, counts=old.counts)

    def close(self) -> None:
        """Destroy the publisher and the timer (the counts stay readable)."""
        if self._pub is None:
            return
        self.node.destroy_timer(self._timer)
        self.node.destroy_publisher(self._pub)
        self._pub = self._timer = None

    def publish(self) -> None:
        if self._pub is None:  # closed: the node was cleaned up or shut down
            return
        if self._pub.get_subscription_count() == 0:
            # nobody would get it; publishing before a subscriber (a recorder) is matched
            # would only show as a hole in this publisher's sequence numbers there
            return
        stamp = self.node.get_clock().now().nanoseconds
        self._pub.publish(
            contracts.diagnostics_msg(self.node.get_name(), stamp, dict(self.counts), self.extra)
        )
        self._dirty = False


class SequenceGaps:
    """Messages a subscription never got, from the publishers' sequence numbers.

    DDS numbers the samples of each publisher 1, 2, 3, ... (rclpy's ``MessageInfo``
    ``publication_sequence_number``). A hole between two numbers taken from one
    subscription is a message that was lost or overwritten in a queue before it was
    taken. Several publishers on a topic are followed as separate runs of numbers (a
    restarted publisher starts a new run at 1). ``missing`` counts the holes;
    ``before_first`` counts what a publisher had sent before this subscription first
    heard of it (a run first seen at number n > 1).
    """

    MAX_RUNS = 64

    def __init__(self) -> None:
        self.runs: list[int] = []
        self.missing = 0
        self.before_first = 0

    def see(self, info) -> int:
        """Account for one taken message (its ``MessageInfo`` dict or the number itself);
        returns how many messages were missing right before it."""
        seq = info.get("publication_sequence_number") if isinstance(info, dict) else info
        if seq is None or seq <= 0 or seq >= 2**63:  # the RMW does not number samples
            return 0
        runs = self.runs
        for i, last in enumerate(runs):
            if last == seq - 1:
                runs[i] = seq
                return 0
        older = [i for i, last in enumerate(runs) if last < seq - 1]
        if seq > 1 and older:
            i = max(older, key=runs.__getitem__)
            gap = seq - 1 - runs[i]
            runs[i] = seq
            self.missing += gap
            return gap
        if len(runs) >= self.MAX_RUNS:
            runs.remove(min(runs))
        runs.append(seq)
        self.before_first += seq - 1
        return 0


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


class ParameterError(ValueError):
    """A node parameter of the wrong type or outside its range (one line; exit status 2)."""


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
    """Declare a parameter with a descriptor (and a range for numbers); returns its value.

    :raises ParameterError: when an override (``-p name:=value``, a ``--params-file``) has
        the wrong type or lies outside ``[lo, hi]``; one line naming the parameter, the
        value given and the type/range allowed (``run_node`` prints it and exits 2).
    """
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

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
    descriptor = ParameterDescriptor(**kwargs)
    if not isinstance(node, _DeclarationProbe) and _help_requested_for(node):
        # a node main not built on run_node (sim_bridge_node's): answer --help here, before
        # the node creates anything; run_node answers it before rclpy.init
        print(node_help(type(node)), flush=True)
        raise SystemExit(0)
    try:
        node.declare_parameter(name, default, descriptor)
    except (InvalidParameterTypeException, InvalidParameterValueException):
        raise ParameterError(_bad_parameter(node, name, default, descriptor)) from None
    return node.get_parameter(name).value


def _type_name(value) -> str:
    """ROS parameter type of ``value``: ``bool``, ``integer``, ``double``, ``string``, ..."""
    from rclpy.parameter import Parameter

    try:
        return Parameter.Type.from_parameter_value(value).name.lower()
    except TypeError:
        return type(value).__name__


def _range_text(descriptor: ParameterDescriptor) -> str:
    """``[lo, hi]`` of a descriptor's integer/floating point range ('' without one)."""
    for ranges in (descriptor.floating_point_range, descriptor.integer_range):
        if ranges:
            return f"[{ranges[0].from_value}, {ranges[0].to_value}]"
    return ""


def _value_text(value) -> str:
    """A parameter value the way it is written after ``-p name:=`` (YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value_text(v) for v in value) + "]"
    return str(value)


def _allowed_text(default, descriptor: ParameterDescriptor) -> str:
    kind = _type_name(default)
    text = f"{'an' if kind[0] in 'aeiou' else 'a'} {kind}"
    if kind == "bool":
        text += " (true | false)"
    bounds = _range_text(descriptor)
    return f"{text} in {bounds}" if bounds else text


def _bad_parameter(node, name: str, default, descriptor: ParameterDescriptor) -> str:
    """The one-line message of a rejected override of parameter ``name``."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    given = overrides[name].value if name in overrides else default
    node_name = node.get_name() if hasattr(node, "get_name") else "node"
    given_type = _type_name(given)
    problem = (
        "is out of range"
        if given_type == _type_name(default)
        else f"is {'an' if given_type[0] in 'aeiou' else 'a'} {given_type}"
    )
    message = (
        f"{node_name}: parameter {name}:={_value_text(given)} {problem}: "
        f"expected {_allowed_text(default, descriptor)}"
    )
    if isinstance(default, float) and isinstance(given, int) and not isinstance(given, bool):
        message += f" (write {float(given)})"
    return f"{message} ({descriptor.description})"


# --------------------------------------------------------------------------- --help

HELP_FLAGS: tuple[str, ...] = ("-h", "--help")


def help_requested(argv: list[str]) -> bool:
    """``-h``/``--help`` among a node program's own arguments (outside ``--ros-args ... --``)."""
    in_ros = False
    for arg in argv[1:]:
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--" and in_ros:
            in_ros = False
        elif not in_ros and arg in HELP_FLAGS:
            return True
    return False


def _help_requested_for(node) -> bool:
    """This process was started as ``node``'s own program (its console script, ``ros2 run``
    or ``python -m``) with ``--help``: only then does :func:`declare` answer it."""
    import os

    if not help_requested(sys.argv) or not sys.argv[0]:
        return False
    module = sys.modules.get(type(node).__module__)
    source = getattr(module, "__file__", None)
    if not source:
        return False
    stem = os.path.splitext(os.path.basename(sys.argv[0]))[0]
    return stem == os.path.splitext(os.path.basename(source))[0]


class _ProbeStopError(Exception):
    """The probed node class did something other than declaring parameters."""


class _DeclarationProbe:
    """Stands in for rclpy's ``Node``/``LifecycleNode`` under a node class (see
    :func:`node_parameters`): records ``declare_parameter`` calls, answers ``get_parameter``
    with the default and stops (:class:`_ProbeStopError`) at any other use of the rclpy base, so
    no context, DDS participant, publisher or thread is ever made."""

    _PROBE_API = frozenset({"declare_parameter", "get_parameter", "get_name", "has_parameter"})

    def __init__(self, node_name: str, *args, **kwargs) -> None:
        object.__setattr__(self, "_probe_name", node_name)
        object.__setattr__(self, "_probe_params", {})

    def declare_parameter(self, name, value=None, descriptor=None, ignore_override=False):
        from rclpy.parameter import Parameter

        self._probe_params[name] = (value, descriptor or ParameterDescriptor())
        return Parameter(name, value=value)

    def get_parameter(self, name):
        from rclpy.parameter import Parameter

        return Parameter(name, value=self._probe_params[name][0])

    def has_parameter(self, name) -> bool:
        return name in self._probe_params

    def get_name(self) -> str:
        return self._probe_name

    def __getattribute__(self, attr: str):
        if attr.startswith("__") or attr.startswith("_probe") or attr in ("_PROBE_API",):
            return object.__getattribute__(self, attr)
        if attr in object.__getattribute__(self, "_PROBE_API"):
            return object.__getattribute__(self, attr)
        if attr in object.__getattribute__(self, "__dict__"):
            return object.__getattribute__(self, "__dict__")[attr]
        for klass in type(self).__mro__:
            if attr in vars(klass):
                if klass.__module__.startswith("rclpy"):
                    raise _ProbeStopError(attr)
                break
        return object.__getattribute__(self, attr)


def node_parameters(node_class: type) -> tuple[str, dict[str, tuple[object, ParameterDescriptor]]]:
    """``(node name, {parameter: (default, descriptor)})`` declared by ``node_class``.

    Runs the class's ``__init__`` over :class:`_DeclarationProbe` instead of the rclpy
    base (no ``rclpy.init``, no DDS) up to the first thing that is not a declaration; the
    nodes declare everything first.
    """
    base = next((k for k in node_class.__mro__ if k.__module__.startswith("rclpy")), None)
    if base is None:
        raise TypeError(f"{node_class!r} is not an rclpy node class")
    probe_base = type("_ProbeBase", (_DeclarationProbe, base), {})
    probe_class = type(node_class.__name__, (node_class, probe_base), {})
    probe = probe_class.__new__(probe_class)
    # _ProbeStopError, or a failure after the declarations: list what was declared
    with contextlib.suppress(Exception):
        probe_class.__init__(probe)
    name = object.__getattribute__(probe, "__dict__").get("_probe_name", node_class.__name__)
    params = object.__getattribute__(probe, "__dict__").get("_probe_params", {})
    return name, dict(params)


def _program_name(node_class: type) -> str:
    import os

    argv0 = sys.argv[0] if sys.argv and sys.argv[0] else ""
    if argv0.endswith(".py"):
        module = node_class.__module__
        if module == "__main__":
            spec = getattr(sys.modules["__main__"], "__spec__", None)
            module = spec.name if spec is not None else os.path.basename(argv0)[:-3]
        return f"python -m {module}"
    return os.path.basename(argv0) or node_class.__name__


def node_help(node_class: type, prog: str | None = None) -> str:
    """The ``--help`` text of a node: its docstring's first line and a table of its
    parameters (name, type, default, range, description) from its own declarations."""
    name, params = node_parameters(node_class)
    prog = prog or _program_name(node_class)
    module = sys.modules.get(node_class.__module__)
    doc = getattr(module, "__doc__", None) or node_class.__doc__ or ""
    summary = doc.strip().split("\n")[0]
    rows = [("parameter", "type", "default", "range", "description")]
    for pname, (default, descriptor) in params.items():
        description = descriptor.description + (" (read-only)" if descriptor.read_only else "")
        rows.append(
            (
                pname,
                _type_name(default),
                _value_text(default),
                _range_text(descriptor) or "-",
                description,
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    table = [
        "  " + "  ".join(cell.ljust(w) for cell, w in zip(row[:4], widths)) + "  " + row[4]
        for row in rows
    ]
    lines = [
        f"usage: {prog} [-h] [--ros-args [-p NAME:=VALUE]... [--params-file FILE]]",
        "",
        summary,
        "",
        f"ROS parameters of node '{name}' (set with -p NAME:=VALUE or a --params-file;",
        "a wrong type or a value out of range exits with status 2):",
        *table,
        "",
        "Standard ROS arguments (remapping, use_sim_time, logging) work as for any rclpy node.",
    ]
    return "\n".join(line.rstrip() for line in lines)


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
    """Decode a ``vehicle_states`` message (or its serialized CDR bytes), or drop and count
    it (``None``).

    Checks the contract (:func:`contracts.states_to_table`) and that stamps increase
    (``monotonic``); episode 0 step 0 starts a new run, so the stamp order restarts there.
    """
    try:
        if isinstance(msg, bytes | bytearray | memoryview):  # a raw subscription's CDR
            states = contracts.states_from_cdr(msg)
        else:
            states = contracts.states_to_table(msg)
        if states.episode == 0 and states.step == 0:
            monotonic.reset()
        monotonic.check(states.stamp_ns)
    except contracts.ContractError as exc:
        drops.drop(exc.reason, str(exc))
        return None
    return states


def decoded(drops: DropCounter, decode: Callable[..., T], msg, *args) -> T | None:
    """``decode(msg, *args)`` (a :mod:`contracts` decoder), or None after counting the drop
    (a :class:`contracts.ContractError`, under its ``reason``)."""
    try:
        return decode(msg, *args)
    except contracts.ContractError as exc:
        drops.drop(exc.reason, str(exc))
        return None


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
    """The demo_nodes_py main: init, spin, clean shutdown on Ctrl-C or external shutdown.

    The node's shipped ``config/<node>.yaml`` is loaded first (:func:`with_default_params`;
    the command line's ``--params-file``/``-p`` override it), and a lifecycle node with
    ``autostart:=true`` is configured and activated before spinning.

    ``-h``/``--help`` prints the node's parameters (:func:`node_help`, read from the
    node class's declarations without ``rclpy.init``) and returns 0. A bad parameter
    (:class:`ParameterError` and the other ``ValueError`` of a node's setup), a parameter
    rclpy refuses, or unparsable ``--ros-args`` print one line on stderr and return 2.
    """
    from rclpy.exceptions import ParameterException

    argv = list(args if args is not None else sys.argv)
    if help_requested(argv) and isinstance(factory, type):
        print(node_help(factory), flush=True)
        return 0
    if isinstance(factory, type):
        argv = with_default_params(argv, factory)
    try:
        _init_quietly(argv)
    except RuntimeError as exc:  # rclpy's RCLError: --ros-args rclpy cannot parse
        print(f"bad ROS arguments: {_rcl_reason(exc)}", file=sys.stderr)
        return 2
    node = None
    rc = 0
    try:
        node = factory()
        executor = make_executor(executor_kind(), threads)
        executor.add_node(node)
        autostart(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:  # bad parameters (ParameterError) / checkpoint: exit 2
        print(_first_line(exc), file=sys.stderr)
        rc = 2
    except ParameterException as exc:  # one rclpy refused outside declare()
        print(f"bad parameter: {_first_line(exc)}", file=sys.stderr)
        rc = 2
    finally:
        if node is not None:
            shutdown_lifecycle(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _init_quietly(argv: list[str]) -> None:
    """``rclpy.init(args=argv)`` with rcl's own stderr lines held back: replayed when the
    init succeeds, dropped when it fails (the caller prints one line for it instead)."""
    import os
    import tempfile

    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        ok = False
        try:
            rclpy.init(args=argv)
            ok = True
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            if ok:
                held.seek(0)
                text = held.read()
                if text:
                    sys.stderr.buffer.write(text)
                    sys.stderr.flush()


def _rcl_reason(exc: BaseException) -> str:
    """An RCLError's message without rcl's prefix and source locations."""
    text = _first_line(exc).removeprefix("failed to initialize rcl: ")
    return text.split(", at /")[0]


# --------------------------------------------------------------------------- shipped defaults
def default_params_file(node_name: str, sections: tuple[str, ...]) -> str | None:
    """A params file giving node ``node_name`` the shipped defaults: the ``ros__parameters``
    of ``config/<section>.yaml`` for each of ``sections``, merged in order (later wins).

    The file is found in the source tree or the installed ``share/intent_decision/config``
    (:func:`intent_decision.resources.package_file`); None when none of them is there.
    The merged copy is written to a temporary file removed at exit.
    """
    import atexit
    import os
    import tempfile

    import yaml

    from intent_decision.resources import package_file

    merged: dict = {}
    found = False
    for section in sections:
        path = package_file(f"config/{section}.yaml")
        if not path.is_file():
            continue
        data = yaml.safe_load(path.read_text()) or {}
        params = (data.get(section) or {}).get("ros__parameters") or {}
        merged.update(params)
        found = True
    if not found:
        return None
    fd, name = tempfile.mkstemp(prefix=f"{node_name}_defaults_", suffix=".yaml")
    with os.fdopen(fd, "w") as f:
        yaml.safe_dump({node_name: {"ros__parameters": merged}}, f)
    atexit.register(lambda: os.path.exists(name) and os.unlink(name))
    return name


def with_default_params(argv: list[str], node_class) -> list[str]:
    """``argv`` with the node's shipped defaults (:func:`default_params_file` of the class's
    ``CONFIG_NAME`` and ``CONFIG_SECTIONS``) put before every other ROS argument, so a
    ``--params-file`` or ``-p`` of the command line overrides them."""
    name = getattr(node_class, "CONFIG_NAME", None)
    if not name:
        return argv
    path = default_params_file(name, tuple(getattr(node_class, "CONFIG_SECTIONS", (name,))))
    if path is None:
        return argv
    return [*argv[:1], "--ros-args", "--params-file", path, "--", *argv[1:]]


def declare_autostart(node) -> bool:
    return declare(
        node,
        "autostart",
        False,
        "configure and activate this lifecycle node at start (as nav2's lifecycle manager "
        "does); false: wait for lifecycle_msgs/srv/ChangeState on ~/change_state",
    )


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


# --------------------------------------------------------------------------- shield stage
def declare_shield(node) -> None:
    """The ``shield*`` parameters of planner_node and decision_node (defaults: those of
    :class:`~intent_decision.planning.shield.ShieldConfig`)."""
    from intent_decision.planning.shield import ShieldConfig as C

    declare(
        node,
        "shield",
        False,
        "prediction-based safety check (ours_shield): veto maneuvers whose kinematic "
        "rollout collides with the SVs' predicted futures",
    )
    declare(node, "shield_horizon_s", C.horizon_s, "shield rollout length [s]", lo=0.2, hi=3.2)
    declare(node, "shield_margin_m", C.margin, "shield collision clearance [m]", lo=0.0, hi=5.0)
    declare(
        node,
        "shield_max_wait_s",
        C.max_wait_s,
        "standing longer, move off when safe [s]",
        lo=0.0,
        hi=1e9,
    )
    declare(
        node, "shield_progress", "auto", "FASTER whenever safe: auto (per scenario) | true | false"
    )
    declare(node, "shield_predictions", C.predictions, "shield SV futures: decoded | cv | both")
    declare(
        node,
        "shield_keep_clear",
        C.keep_clear,
        "shield: standing still inside an intersection's box counts as a collision",
    )
    declare(
        node,
        "shield_cv_lanes",
        "auto",
        "shield: the SVs' constant-velocity futures follow auto (per scenario) | straight | "
        "nearest (the lane branch nearest the decoded future) | all (every lane branch) | "
        "contingent (every lane branch, answered once it shows)",
    )


def _progress(value: str) -> bool | None:
    """``shield_progress``: ``auto`` -> None (the scenario's default), ``true``/``false``."""
    if value not in ("auto", "true", "false"):
        raise ValueError(f"shield_progress must be auto, true or false, got {value!r}")
    return None if value == "auto" else value == "true"


def shield_config(node):
    """The :class:`~intent_decision.planning.shield.ShieldConfig` of the node's ``shield*``
    parameters (read now, so a cleanup -> configure picks up new values); None with
    ``shield:=false``.

    :raises ValueError: a parameter value the shield refuses.
    """
    from intent_decision.planning.shield import ShieldConfig, auto_value

    if not node.get_parameter("shield").value:
        return None
    return ShieldConfig(
        horizon_s=float(node.get_parameter("shield_horizon_s").value),
        margin=float(node.get_parameter("shield_margin_m").value),
        max_wait_s=float(node.get_parameter("shield_max_wait_s").value),
        progress=_progress(str(node.get_parameter("shield_progress").value)),
        predictions=str(node.get_parameter("shield_predictions").value),
        keep_clear=bool(node.get_parameter("shield_keep_clear").value),
        cv_lanes=auto_value(str(node.get_parameter("shield_cv_lanes").value)),
    )


# --------------------------------------------------------------------------- node shells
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


def declare_agent_parameters(node) -> None:
    """``checkpoint``, ``scenario``, ``stream_qos`` and ``backend`` (predictor, planner,
    decision_node)."""
    declare(node, "checkpoint", "", "agent checkpoint (.pt)")
    declare(node, "scenario", "", "expected scenario ('' = any)")
    declare(node, "stream_qos", "reliable", "reliable | sensor_data")
    declare(node, "backend", "", "inference backend: numpy | torch ('' = the checkpoint's: numpy)")


class AgentNode(LifecycleShell):
    """The lifecycle shell of predictor_node, planner_node and decision_node (a mixin
    before ``LifecycleNode``), as ros2/demos' lifecycle_py talker:

    * ``__init__`` names the node ``CONFIG_NAME`` (the section of its shipped defaults,
      see :func:`with_default_params`), declares the parameters
      (:func:`declare_agent_parameters`, the node's own of :meth:`_declare_parameters`,
      ``autostart``) and sets the state kept over the node's life; nothing is made there.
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
    agent = None
    pipeline = None  # the DecisionPipeline of the loaded agent, while configured
    drops: DropCounter | None = None

    def __init__(self, **kwargs) -> None:
        """The node ``CONFIG_NAME`` (``kwargs``: those of rclpy's ``LifecycleNode``), its
        parameters declared, the state kept over its life (counters, stamp checks) set."""
        super().__init__(self.CONFIG_NAME, **kwargs)
        declare_agent_parameters(self)
        self._declare_parameters()
        declare_autostart(self)
        self.agent = None
        self.pipeline = None
        self.drops = None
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
        self.drops.extra["weights_crc32"] = weights_checksum(self.agent.model)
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
        :func:`contracts.states_from_cdr` / :func:`contracts.intentions_from_cdr`)."""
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
        sm = accept_states(msg, self._mono, self.drops)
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
            contracts.trajectories_to_markers(ids, traj, sm.stamp_ns, sm.table)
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
        """The decision pipeline with the ``shield*`` parameters' safety layer (read now).

        :raises ValueError: ``shield*`` parameters that do not fit the checkpoint.
        """
        from intent_decision.planning.pipeline import DecisionPipeline

        try:
            return DecisionPipeline(self.agent, shield_config(self))
        except ValueError as exc:
            raise ValueError(f"the shield: {exc}") from None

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
            if now > vetoes and self._veto_log():
                last = self.pipeline.shield.stats.last
                self.get_logger().info(
                    f"shield: {last['proposal']} vetoed for {last['action']} "
                    f"({now} of {self.pipeline.shield.stats.decisions} so far)"
                )
        self.pub.publish(contracts.maneuver_cdr(action, sm.stamp_ns))
        self.decisions += 1

    def _show_maneuver(self, sm, action: int) -> None:
        """The name of ``action`` above the ego of state ``sm`` on ``maneuver_marker``,
        only while someone subscribes (display only, after the answer)."""
        if self.pub_maneuver_marker.get_subscription_count() > 0:
            self.pub_maneuver_marker.publish(
                contracts.maneuver_marker(action, sm.table, sm.stamp_ns)
            )
