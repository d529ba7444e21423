"""Bring-up of the nodes (no ros2 launch): processes by default, or one executor.

Layouts: ``split`` (default) runs predictor_node and planner_node, ``fused`` runs
decision_node (both in one process and one callback) instead; sim_bridge and trainer in
both. The supervisor (this process) drives the lifecycle nodes through configure ->
activate (``lifecycle_msgs/srv/ChangeState``; they run with ``autostart:=false``), records
the contract topics into a bag (:class:`bags.Recorder`, a node and executor thread of its
own), starts the bridge last, prints each episode's outcome and the summary, and shuts
down in an order that loses nothing: the bridge exits once its reliable messages are
acknowledged, the recorder drains its queues and waits for every recorded state's
answers, then the other nodes stop, the recorder drains again and the bag is closed.
What the bag still misses is counted per topic (sequence holes, and the messages the end
events say were published) and reported in the summary and on /diagnostics.

:func:`run_stack` runs it; the run's settings and the nodes' parameters are
:mod:`~intent_decision.ros.stack_config`'s, the supervisor
:mod:`~intent_decision.ros.supervisor`'s, the processes and executors
:mod:`~intent_decision.ros.stack_run`'s (their names are importable from here too).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from intent_decision.ros.stack_config import (
    LAYOUTS,
    NODES,
    StackSettings,
    load_stack_config,
    node_overrides,
    stack_settings,
    write_params_file,
)
from intent_decision.ros.stack_run import CLASSES, CONSOLE, StackRun, stack_env, stop_processes
from intent_decision.ros.supervisor import Supervisor

__all__ = [
    "CLASSES",
    "CONSOLE",
    "LAYOUTS",
    "NODES",
    "StackSettings",
    "Supervisor",
    "load_stack_config",
    "make_untrained_checkpoint",
    "run_stack",
    "stack_settings",
    "stop_processes",
    "summarize_results",
]


def make_untrained_checkpoint(path: str | Path, scenario: str, seed: int = 0) -> Path:
    """A freshly initialised agent checkpoint (stand-in until trained weights ship)."""
    import torch

    from intent_decision.learning.config import JointPPOConfig
    from intent_decision.learning.joint_ppo import _scenario_info
    from intent_decision.models.checkpoint import save_checkpoint
    from intent_decision.models.networks import IntentModel

    torch.manual_seed(seed)
    n_svs, dt, state_matrix = _scenario_info(scenario)
    # the model a default training run builds for the scenario
    model = IntentModel(JointPPOConfig(scenario=scenario).model_config(n_svs, dt))
    return save_checkpoint(
        path,
        model,
        scenario=scenario,
        method="ours",
        state_matrix=state_matrix,
        training={"note": "untrained (random init) stand-in"},
    )


def summarize_results(results: list[dict], scenario: str) -> dict:
    """The evaluation summary of end events (the same summarize as ``evaluate``)."""
    from intent_decision.ros.replay import episode_results, summary_of

    return summary_of(episode_results(results), scenario)


def _new_run_dir(base: Path) -> Path:
    """``base``, or ``base-1``, ``base-2``, ... when a stack started in the same second."""
    base.parent.mkdir(parents=True, exist_ok=True)
    for k in range(1000):
        path = base if k == 0 else base.with_name(f"{base.name}-{k}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise RuntimeError(f"cannot create a run directory next to {base}")


def _print_report(
    config: dict, s: StackSettings, bag: str, bag_report: dict, summary: dict, wall_s: float
) -> None:
    """The summary lines: the metrics, the bag's counts and the in-process command that
    gives the same numbers."""
    from intent_decision.evaluation.metrics import format_summary

    print(f"summary ({wall_s:.1f} s wall): {format_summary(summary)}", flush=True)
    if bag_report:
        counts = ", ".join(f"{t} {n}" for t, n in bag_report["recorded"].items())
        print(f"bag: {bag} ({counts}; missing {sum(bag_report['missing'].values())})", flush=True)
    deciding = (config.get("planner" if s.layout == "split" else "decision") or {}).get(
        "ros__parameters"
    ) or {}
    policy = f"shield:{s.checkpoint}" if deciding.get("shield") else str(s.checkpoint)
    print(
        f"same numbers in process: intent-decision evaluate --scenario {s.scenario} "
        f"--policy {policy} --episodes {s.episodes} --seed {s.seed}",
        flush=True,
    )


def _print_start(s: StackSettings, run_dir: Path) -> None:
    """The first line: what runs, what starts, where the logs go."""
    print(
        f"stack: {s.scenario}, {s.episodes} episodes from seed {s.seed}, checkpoint "
        f"{s.checkpoint}, lockstep, layout {s.layout}; starting "
        f"{', '.join([*s.nodes, 'sim_bridge'])} (logs in {run_dir})",
        flush=True,
    )


def run_stack(
    *,
    config_path: str | None = None,
    scenario: str | None = None,
    checkpoint: str | None = None,
    episodes: int | None = None,
    seed: int | None = None,
    bag: str | None = None,
    processes: bool = True,
    domain_id: int | None = None,
    bridge_overrides: dict | None = None,
    quiet: bool = False,
    timeout_s: float = 3600.0,
    layout: str | None = None,
    run_dir: str | None = None,
) -> dict:
    """Run the closed loop; returns ``{"results": [...], "summary": {...}, "bag": path,
    "bag_report": {"recorded": {topic: n}, "missing": {topic: n}}, "run_dir": ...}``.

    ``layout``: ``split`` (predictor_node + planner_node, the default) or ``fused``
    (decision_node); default: the config's ``stack: layout:``, else ``split``.
    ``run_dir``: where the node logs, the parameters file and (without ``bag``) the bag go
    (created; default: a new ``runs/stack/<date-time>``).
    """
    config = load_stack_config(config_path)
    s = stack_settings(
        config,
        scenario=scenario,
        checkpoint=checkpoint,
        episodes=episodes,
        seed=seed,
        bag=bag,
        layout=layout,
    )
    if run_dir is None:
        run_dir = _new_run_dir(Path("runs") / "stack" / time.strftime("%Y%m%d-%H%M%S"))
    else:
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
    bag = s.bag if s.bag is not None else str(run_dir / "bag")
    overrides = node_overrides(config, s, run_dir, bag, bridge_overrides)
    params = write_params_file(config, overrides, run_dir / "params.yaml", s.nodes)
    stream_qos = str(
        ((config.get("sim_bridge") or {}).get("ros__parameters") or {}).get(
            "stream_qos", "reliable"
        )
    )
    if not quiet:
        _print_start(s, run_dir)
    stack = StackRun(params, run_dir, s.nodes, bag, stream_qos, processes, stack_env(domain_id))
    t_start = time.monotonic()
    try:
        stack.run(s, quiet, timeout_s)
    finally:
        bag_report = stack.close()
    results = sorted(stack.sup.results, key=lambda r: r["episode"])
    summary = summarize_results(results, s.scenario)
    missing = {t: n for t, n in bag_report.get("missing", {}).items() if n}
    if missing:
        print(
            "warning: messages missing from the bag: "
            + ", ".join(f"{t} {n}" for t, n in missing.items())
            + f" (recorded: {bag_report['recorded']})",
            file=sys.stderr,
            flush=True,
        )
    if not quiet:
        _print_report(config, s, bag, bag_report, summary, time.monotonic() - t_start)
    return {
        "results": results,
        "summary": summary,
        "bag": bag,
        "bag_report": bag_report,
        "layout": s.layout,
        "run_dir": str(run_dir),
    }
