"""Each parameter default is the same wherever it is written.

A node's defaults are declared in code (what ``--help`` lists and a node made in Python
gets) and repeated in its shipped ``config/<node>.yaml`` (what ``ros2 run`` and the node
programs load first, :func:`~intent_decision.ros.parameters.with_default_params`;
decision_node: predictor.yaml, then planner.yaml). The two must agree, value and type
(a YAML ``5`` for a double is refused by rclpy), so neither can drift from the other.
The declarations are read with the ``--help`` probe: no ``rclpy.init``, no DDS.
"""

from __future__ import annotations

import importlib

import pytest
import yaml

from intent_decision.ros.help import node_parameters
from intent_decision.ros.parameters import default_params_file

NODES = {
    "sim_bridge_node": "SimBridgeNode",
    "predictor_node": "PredictorNode",
    "planner_node": "PlannerNode",
    "decision_node": "DecisionNode",
    "trainer_node": "TrainerNode",
}

#: YAML keys no declaration of the node writes, and why
NOT_DECLARED = {
    # rclpy's own parameter (declared by rclpy's Node, default false): only the YAML sets it
    "use_sim_time": "*",
    # planner.yaml's; decision_node computes the intentions itself, so it has no wait
    "intention_timeout_s": "decision_node",
}

#: ``autostart`` per node: the code and the YAML agree on these (docs/ros.md#parameters)
AUTOSTART = {
    "sim_bridge_node": True,
    "predictor_node": False,
    "planner_node": True,
    "decision_node": True,
    "trainer_node": False,
}


def _node_class(module: str) -> type:
    return getattr(importlib.import_module(f"intent_decision.ros.{module}"), NODES[module])


def _declared(module: str) -> dict[str, object]:
    _, params = node_parameters(_node_class(module))
    return {name: default for name, (default, _) in params.items()}


def _shipped(module: str) -> dict[str, object]:
    """The ``ros__parameters`` the node program loads first: its shipped YAML (merged)."""
    cls = _node_class(module)
    sections = tuple(getattr(cls, "CONFIG_SECTIONS", (cls.CONFIG_NAME,)))
    path = default_params_file(cls.CONFIG_NAME, sections)
    assert path is not None, f"{module}: no shipped config/{cls.CONFIG_NAME}.yaml"
    with open(path) as f:
        data = yaml.safe_load(f)
    return data[cls.CONFIG_NAME]["ros__parameters"]


def _same(a, b) -> bool:
    """Equal value and equal ROS type (bool is not an integer, an integer not a double)."""
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("module", NODES)
def test_every_declared_default_is_the_shipped_yaml_value(module):
    declared, shipped = _declared(module), _shipped(module)
    assert declared, f"{module}: the probe found no declarations"
    missing = sorted(set(declared) - set(shipped))
    assert missing == [], f"{module}: declared but not in its shipped YAML: {missing}"
    differ = {
        name: (default, shipped[name])
        for name, default in declared.items()
        if not _same(default, shipped[name])
    }
    assert differ == {}, f"{module}: (code default, YAML value) differ: {differ}"


@pytest.mark.parametrize("module", NODES)
def test_the_shipped_yaml_sets_only_declared_parameters(module):
    declared, shipped = _declared(module), _shipped(module)
    extra = sorted(
        name for name in set(shipped) - set(declared) if NOT_DECLARED.get(name) not in ("*", module)
    )
    assert extra == [], f"{module}: in its shipped YAML but never declared: {extra}"


@pytest.mark.parametrize("module", NODES)
def test_autostart_is_owned_by_the_node_class(module):
    """``autostart`` is declared with the class's own default (``AUTOSTART`` of the
    agent nodes), equal to its YAML: planner_node and decision_node start active, as the
    documented plug-in command needs; predictor and trainer wait for a lifecycle manager;
    the bridge runs its episodes and exits."""
    assert _declared(module)["autostart"] is AUTOSTART[module]
    assert _shipped(module)["autostart"] is AUTOSTART[module]


def test_the_shield_defaults_are_those_of_its_config_dataclass():
    """planner_node's ``shield*`` defaults (and so planner.yaml's) give
    :class:`ShieldConfig`'s defaults, the shield of ``evaluate --policy shield:CKPT``."""
    from rclpy.parameter import Parameter

    from intent_decision.planning.shield import ShieldConfig
    from intent_decision.ros.parameters import shield_config

    declared = {**_declared("planner_node"), "shield": True}

    class Defaults:
        def get_parameter(self, name: str) -> Parameter:
            return Parameter(name, value=declared[name])

    assert shield_config(Defaults()) == ShieldConfig()
