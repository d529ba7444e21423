"""``--help`` of a node program, answered without ROS: :func:`help_requested` finds the
flag among the program's own arguments, :func:`node_parameters` reads a node class's
declarations over :class:`_DeclarationProbe` (no ``rclpy.init``, no DDS participant, no
log file) and :func:`node_help` formats them as a table."""

from __future__ import annotations

import contextlib
import os
import sys

from rcl_interfaces.msg import ParameterDescriptor

from intent_decision.ros.parameters import range_text, type_name, value_text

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
                type_name(default),
                value_text(default),
                range_text(descriptor) or "-",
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
