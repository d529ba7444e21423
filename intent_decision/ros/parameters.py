"""Node parameters: :func:`declare` (a descriptor, a range for numbers, one-line
:class:`ParameterError` for a bad override), the shipped defaults each node program loads
first (:func:`with_default_params`: ``config/<node>.yaml``) and the parameter sets several
nodes share (``autostart``, ``frame_id``, the agent's, the shield's).

Every default is written in the node's declaration here or in its module, and the
shipped ``config/<node>.yaml`` repeats it with the same value (``ros2 run`` loads that
file; test/test_ros_params.py keeps the two equal): a node made in Python, ``--help`` and
``ros2 run`` all get the same defaults.
"""

from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node

from intent_decision.ros.contracts import FRAME_ID

#: the ``scenario`` default of every node (``config/<node>.yaml`` repeats it)
DEFAULT_SCENARIO = "straight_road"
#: the ``frame_id`` default of every node that takes or publishes vehicle states
#: (``config/<node>.yaml`` repeats it)
DEFAULT_FRAME_ID = FRAME_ID

FRAME_ID_TEXT = (
    "frame of the vehicle_states taken (header.frame_id; others are dropped and counted, "
    "reason frame_id) and of the intentions, maneuvers and markers published"
)

AUTOSTART_TEXT = (
    "configure and activate this lifecycle node at start (as nav2's lifecycle manager "
    "does); false: wait for lifecycle_msgs/srv/ChangeState on ~/change_state"
)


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
    try:
        node.declare_parameter(name, default, descriptor)
    except (InvalidParameterTypeException, InvalidParameterValueException):
        raise ParameterError(_bad_parameter(node, name, default, descriptor)) from None
    return node.get_parameter(name).value


def type_name(value) -> str:
    """ROS parameter type of ``value``: ``bool``, ``integer``, ``double``, ``string``, ..."""
    from rclpy.parameter import Parameter

    try:
        return Parameter.Type.from_parameter_value(value).name.lower()
    except TypeError:
        return type(value).__name__


def range_text(descriptor: ParameterDescriptor) -> str:
    """``[lo, hi]`` of a descriptor's integer/floating point range ('' without one)."""
    for ranges in (descriptor.floating_point_range, descriptor.integer_range):
        if ranges:
            return f"[{ranges[0].from_value}, {ranges[0].to_value}]"
    return ""


def value_text(value) -> str:
    """A parameter value the way it is written after ``-p name:=`` (YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(value_text(v) for v in value) + "]"
    return str(value)


def _allowed_text(default, descriptor: ParameterDescriptor) -> str:
    kind = type_name(default)
    text = f"{'an' if kind[0] in 'aeiou' else 'a'} {kind}"
    if kind == "bool":
        text += " (true | false)"
    bounds = range_text(descriptor)
    return f"{text} in {bounds}" if bounds else text


def _bad_parameter(node, name: str, default, descriptor: ParameterDescriptor) -> str:
    """The one-line message of a rejected override of parameter ``name``."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    given = overrides[name].value if name in overrides else default
    node_name = node.get_name() if hasattr(node, "get_name") else "node"
    given_type = type_name(given)
    problem = (
        "is out of range"
        if given_type == type_name(default)
        else f"is {'an' if given_type[0] in 'aeiou' else 'a'} {given_type}"
    )
    message = (
        f"{node_name}: parameter {name}:={value_text(given)} {problem}: "
        f"expected {_allowed_text(default, descriptor)}"
    )
    if isinstance(default, float) and isinstance(given, int) and not isinstance(given, bool):
        message += f" (write {float(given)})"
    return f"{message} ({descriptor.description})"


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


# --------------------------------------------------------------------------- shared sets
def declare_autostart(node, default: bool = False, description: str = AUTOSTART_TEXT) -> bool:
    """``autostart`` (read by :func:`intent_decision.ros.lifecycle.autostart`), default
    ``default``: the node class's own (its shipped YAML repeats it)."""
    return declare(node, "autostart", default, description)


def declare_frame_id(node, description: str = FRAME_ID_TEXT) -> str:
    """``frame_id`` (default :data:`DEFAULT_FRAME_ID`), read by :func:`frame_id`."""
    return declare(node, "frame_id", DEFAULT_FRAME_ID, description)


def frame_id(node) -> str:
    """The node's ``frame_id`` parameter (read now, so a cleanup -> configure picks up a new
    value).

    :raises ValueError: an empty frame id (one line).
    """
    value = str(node.get_parameter("frame_id").value)
    if not value:
        raise ValueError("frame_id must name a frame (e.g. world or map), got ''")
    return value


def declare_agent_parameters(node) -> None:
    """``checkpoint``, ``scenario``, ``stream_qos``, ``backend`` and ``frame_id``
    (predictor, planner, decision_node)."""
    declare(node, "checkpoint", "", "agent checkpoint (.pt; '' = the shipped weights of scenario)")
    declare(node, "scenario", DEFAULT_SCENARIO, "expected scenario ('' = any)")
    declare(node, "stream_qos", "reliable", "reliable | sensor_data")
    declare(node, "backend", "", "inference backend: numpy | torch ('' = the checkpoint's: numpy)")
    declare_frame_id(node)


def declare_shield(node) -> None:
    """The ``shield*`` parameters of planner_node and decision_node (defaults: those of
    :class:`~intent_decision.planning.shield.ShieldConfig`), ``map`` and ``interactive``."""
    from intent_decision.planning.shield import ShieldConfig as C

    declare(
        node,
        "map",
        "",
        "Lanelet2 map (.osm) the plan check, the shield and the planner plan on ('' = the "
        "scenario's road, as evaluate; shipped: intent_decision/maps/data/<scenario>.osm)",
    )
    declare(
        node,
        "interactive",
        False,
        "the interactive planner as the safety layer instead of the shield: maneuver "
        "sequences against SVs that react, each on its most likely route; the policy proposes",
    )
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
        "nearest (the lane branch nearest the decoded future) | all (every lane branch)",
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
    from intent_decision.planning.shield_config import ShieldConfig, auto_value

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
