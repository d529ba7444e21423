"""The settings of a stack run and the parameters of its nodes: the ``stack:`` section of
a demo-style YAML (:func:`load_stack_config`), the run's settings from the arguments over
it (:func:`stack_settings`), what the supervisor sets on each node
(:func:`node_overrides`) and the ROS params file of them all (:func:`write_params_file`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

NODES = ("predictor", "planner", "trainer")
LAYOUTS = {"split": NODES, "fused": ("decision", "trainer")}
#: The settings of a run (:class:`StackSettings`) that its arguments name, in this order.
SETTINGS = ("scenario", "checkpoint", "episodes", "seed", "bag", "layout")


def load_stack_config(path: str | None) -> dict:
    """The ``stack:`` section plus per-node ``ros__parameters`` of a demo-style YAML."""
    if not path:
        return {}
    data = yaml.safe_load(Path(path).read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping")
    return data


def write_params_file(
    config: dict, overrides: dict[str, dict], out: Path, nodes: tuple[str, ...] = NODES
) -> Path:
    """Write a ROS params YAML (node: ros__parameters) merging config and overrides.

    decision_node takes the predictor's, then the planner's, then its own section (the
    fused node runs with the settings of the pair it replaces)."""
    sections = {"decision": ("predictor", "planner", "decision")}
    params: dict[str, dict] = {}
    for node in ("sim_bridge", *nodes):
        p: dict = {}
        for section in sections.get(node, (node,)):
            p.update((config.get(section) or {}).get("ros__parameters", {}))
        p.update(overrides.get(node, {}))
        params[node] = {"ros__parameters": p}
    out.write_text(yaml.safe_dump(params))
    return out


@dataclass(frozen=True)
class StackSettings:
    """What one closed-loop run uses: the arguments of :func:`run_stack`, else the
    config's ``stack:`` section, else the defaults."""

    scenario: str
    episodes: int
    seed: int
    bag: str | None  # None: ``<run_dir>/bag``; '': no bag
    layout: str
    nodes: tuple[str, ...]
    checkpoint: Path


def stack_settings(config: dict, **given: Any) -> StackSettings:
    """The run's settings, checked: a known layout and a checkpoint that exists and fits
    the scenario (a one-line error otherwise, before anything starts).

    ``given``: the arguments of :func:`~intent_decision.ros.stack.run_stack` of the names
    in :data:`SETTINGS` (``None`` or missing: the config's ``stack:`` value, else the
    default)."""
    from intent_decision.models.runtime import load_runtime
    from intent_decision.ros.checkpoints import resolve_checkpoint

    unknown = sorted(set(given) - set(SETTINGS))
    if unknown:
        raise TypeError(f"stack_settings: unknown setting(s) {', '.join(unknown)}")
    scenario, checkpoint, episodes, seed, bag, layout = (given.get(k) for k in SETTINGS)
    stack_cfg = dict(config.get("stack") or {})
    scenario = scenario or stack_cfg.get("scenario", "straight_road")
    episodes = int(episodes if episodes is not None else stack_cfg.get("episodes", 3))
    seed = int(seed if seed is not None else stack_cfg.get("seed", 0))
    bag = bag if bag is not None else stack_cfg.get("bag")
    layout = layout or stack_cfg.get("layout", "split")
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {sorted(LAYOUTS)}, got {layout!r}")
    # default: the shipped runtime weights the nodes load by default (no torch in them)
    ckpt = checkpoint or stack_cfg.get("checkpoint") or resolve_checkpoint("", scenario)
    ckpt_path = Path(ckpt)
    if not ckpt_path.is_file():
        raise FileNotFoundError(
            f"checkpoint not found: {ckpt} (train one with `intent-decision train --scenario "
            f"{scenario} ...` or pass --checkpoint)"
        )
    # fail early with a one-line mismatch error
    if ckpt_path.suffix == ".npz":
        load_runtime(ckpt_path, scenario)
    else:
        from intent_decision.models.checkpoint import load_checkpoint

        load_checkpoint(ckpt_path, scenario)
    return StackSettings(
        scenario=scenario,
        episodes=episodes,
        seed=seed,
        bag=bag,
        layout=layout,
        nodes=LAYOUTS[layout],
        checkpoint=ckpt_path,
    )


def node_overrides(
    config: dict, s: StackSettings, run_dir: Path, bag: str, bridge_overrides: dict | None
) -> dict[str, dict]:
    """The parameters the supervisor sets on each node over the config's: the run's
    checkpoint, scenario and sim time, ``autostart:=false`` (the supervisor brings the
    nodes up), the bridge's episodes in lockstep and the subscribers it waits for."""
    agent_params = {
        "checkpoint": str(s.checkpoint),
        "scenario": s.scenario,
        "use_sim_time": True,
        "autostart": False,  # the supervisor brings them up
    }
    overrides = {
        "sim_bridge": {
            "scenario": s.scenario,
            "episodes": s.episodes,
            "seed": s.seed,
            "mode": "lockstep",
            "wait_for_subscribers": len(s.nodes) + (1 if bag else 0),
            "overrides": json.dumps(bridge_overrides or {}),
            "autostart": False,  # configured beside the others, activated after them
        },
        "predictor": dict(agent_params),
        "planner": dict(agent_params),
        "decision": dict(agent_params),
        "trainer": {
            **agent_params,
            "checkpoint": str(_trainable(s.checkpoint)),
            "output_dir": str(run_dir / "trainer"),
            "reload_nodes": ",".join(n for n in s.nodes if n != "trainer"),
        },
    }
    if "reload_nodes" in ((config.get("trainer") or {}).get("ros__parameters") or {}):
        del overrides["trainer"]["reload_nodes"]  # the config's own choice
    return overrides


def _trainable(checkpoint: Path) -> Path:
    """The checkpoint the trainer learns from: ``checkpoint``, or for runtime weights
    (``.npz``, what the inference nodes run) the ``.pt`` they were exported from, beside
    them (the trainer's reloads then swap its new weights into the nodes' engines)."""
    pt = checkpoint.with_suffix(".pt")
    return pt if checkpoint.suffix == ".npz" and pt.is_file() else checkpoint
