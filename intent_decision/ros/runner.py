"""The process of a node program: :func:`run_node` (its ``main``: ``--help``, the
shipped defaults, ``rclpy.init`` with one-line errors, autostart, spin, the shutdown
transition at exit), the executor it spins (:func:`make_executor`, env
``INTENT_DECISION_EXECUTOR``) and :func:`freeze_gc`, called once a node is configured."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.node import Node

from intent_decision.ros.help import help_requested, node_help
from intent_decision.ros.lifecycle import autostart, shutdown_lifecycle
from intent_decision.ros.parameters import with_default_params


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


def run_node(
    factory: Callable[[], Node],
    args: list[str] | None = None,
    threads: int = 2,
    *,
    check: Callable[[Node], object] | None = None,
    until: Callable[[Node], bool] | None = None,
) -> int:
    """The main of every node program (demo_nodes_py's): init, spin, clean shutdown on
    Ctrl-C or external shutdown.

    The node's shipped ``config/<node>.yaml`` is loaded first (:func:`with_default_params`;
    the command line's ``--params-file``/``-p`` override it), and a lifecycle node with
    ``autostart:=true`` is configured and activated before spinning. ``check(node)`` runs
    right after the node is made, before autostart (sim_bridge_node's check of its
    parameters); with ``until``, the program spins until ``until(node)`` is true
    (sim_bridge_node: its run is over), else until Ctrl-C or an external shutdown.

    ``-h``/``--help`` prints the node's parameters (:func:`node_help`, read from the
    node class's declarations) and returns 0, with no side effect: no ``rclpy.init``, no
    log file, no params file, nothing on the ROS graph. A bad parameter
    (:class:`ParameterError` and the other ``ValueError`` of a node's setup or ``check``),
    a parameter rclpy refuses, or unparsable ``--ros-args`` print one line on stderr and
    return 2.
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
        if check is not None:
            check(node)
        autostart(node)
        _spin(executor, node, until)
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


def _spin(executor, node: Node, until: Callable[[Node], bool] | None) -> None:
    """Spin ``executor`` until shutdown, or until ``until(node)`` is true."""
    if until is None:
        executor.spin()
        return
    while rclpy.ok() and not until(node):
        executor.spin_once(timeout_sec=0.1)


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
