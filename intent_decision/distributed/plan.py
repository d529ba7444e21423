"""What ``intent-decision reproduce`` trains, and where its runs and checkpoints live.

* :class:`Plan` / :func:`load_plan`: the ``reproduce`` section of ``config/baselines.yaml``
  (the one list of the runs: training seeds per method, a budget per scenario, the
  evaluation protocol, optional per-method config overrides);
* :func:`plan_runs` / :func:`train_plan`: every run of the plan as a
  :class:`~intent_decision.distributed.runs.RunSpec` in ``intent-decision train``'s
  default run dir ``<runs>/<scenario>/<method>_s<K>/``, trained as Ray tasks;
* the checkpoint layout that quick mode reads and :func:`export_checkpoint` writes:
  ``<checkpoints>/<scenario>/<method>[_seed<K>].{pt,zip}`` (``.zip`` with its ``.json``
  sidecar, an optional ``.metrics.csv`` beside it), found by :func:`find_checkpoints`.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from intent_decision.methods import DERIVED, METHODS, REGISTRY, TRAINED

if TYPE_CHECKING:
    from intent_decision.distributed.executor import ClusterOptions
    from intent_decision.distributed.runs import RunSpec

#: Checkpoint suffix per method.
SUFFIX: dict[str, str] = {name: m.suffix for name, m in REGISTRY.items()}
_CKPT_RE = re.compile(r"^(?P<method>[a-z0-9_]+?)(?:_seed(?P<seed>\d+))?\.(?P<ext>pt|zip)$")


# --------------------------------------------------------------------------- plan


@dataclass
class Plan:
    """What full mode trains, and the evaluation protocol (``reproduce`` of the YAML)."""

    seeds: dict[str, list[int] | dict[str, list[int]]] = field(default_factory=dict)
    """Training seeds per method (each seed is one run): a list for every scenario, or
    a mapping ``{scenario: [seeds]}`` for a method trained on some scenarios only
    (:meth:`seeds_for`)."""
    timesteps: dict[str, int] = field(default_factory=dict)
    """Environment steps per run, per scenario."""
    eval_episodes: int = 100
    """Evaluation episodes per checkpoint."""
    eval_seed: int = 10000
    """First evaluation seed."""
    config: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per method, overrides of its training config (``JointPPOConfig`` fields, its
    ``model`` section nested as in a training YAML, or the SB3 parameters); empty: the
    defaults, as the shipped runs were trained."""

    def seeds_for(self, method: str, scenario: str) -> list[int]:
        """The training seeds of ``method`` on ``scenario`` (empty: not trained there)."""
        seeds = self.seeds.get(method, [])
        if isinstance(seeds, dict):
            return list(seeds.get(scenario, []))
        return list(seeds)


def load_plan(path: str | Path | None = None) -> Plan:
    """The ``reproduce`` section of ``config/baselines.yaml`` (or of ``path``)."""
    from intent_decision.learning.baselines import load_yaml

    data = load_yaml(path).get("reproduce") or {}

    def _seeds(value: Any) -> list[int] | dict[str, list[int]]:
        if isinstance(value, dict):
            return {str(sc): [int(s) for s in v or []] for sc, v in value.items()}
        return [int(s) for s in value or []]

    plan = Plan(
        seeds={str(k): _seeds(v) for k, v in (data.get("seeds") or {}).items()},
        timesteps={str(k): int(v) for k, v in (data.get("timesteps") or {}).items()},
        eval_episodes=int(data.get("eval_episodes", 100)),
        eval_seed=int(data.get("eval_seed", 10000)),
        config={str(k): dict(v or {}) for k, v in (data.get("config") or {}).items()},
    )
    unknown = sorted((set(plan.seeds) | set(plan.config)) - set(TRAINED))
    if unknown:
        raise ValueError(f"reproduce plan: unknown method(s) {', '.join(unknown)}")
    for method, seeds in plan.seeds.items():
        stray = sorted(set(seeds) - set(plan.timesteps)) if isinstance(seeds, dict) else []
        if stray:
            raise ValueError(
                f"reproduce plan: seeds of {method} on scenario(s) without timesteps: "
                f"{', '.join(stray)}"
            )
    return plan


# --------------------------------------------------------------------------- runs


def run_dir_of(runs_dir: Path, scenario: str, method: str, seed: int) -> Path:
    """``<runs>/<scenario>/<method>_s<seed>``: ``intent-decision train``'s default layout."""
    return Path(runs_dir) / scenario / f"{method}_s{seed}"


def final_checkpoint(run_dir: Path, method: str) -> Path:
    """Where a finished run of ``method`` keeps its final checkpoint."""
    return Path(run_dir) / f"final{SUFFIX[method]}"


def export_checkpoint(run_dir: Path, method: str, seed: int, dest_dir: Path) -> Path:
    """Copy a run's final checkpoint (+ sidecar, + metrics.csv) into the quick layout."""
    src = final_checkpoint(run_dir, method)
    dest_dir.mkdir(parents=True, exist_ok=True)
    dest = dest_dir / f"{method}_seed{seed}{SUFFIX[method]}"
    shutil.copy2(src, dest)
    if src.with_suffix(".json").is_file():
        shutil.copy2(src.with_suffix(".json"), dest.with_suffix(".json"))
    if (run_dir / "metrics.csv").is_file():
        shutil.copy2(run_dir / "metrics.csv", dest.with_suffix(".metrics.csv"))
    return dest


def plan_runs(
    plan: Plan, scenarios: Sequence[str], runs_dir: Path, methods: Sequence[str] = METHODS
) -> list[RunSpec]:
    """Every training run of the plan for ``scenarios`` x ``methods``, in the plan's order
    (scenario, then method, then seed), each in ``<runs>/<scenario>/<method>_s<seed>``."""
    from intent_decision.distributed.runs import RunSpec

    specs = []
    for scenario in scenarios:
        for method in methods:
            seeds = plan.seeds_for(method, scenario) if method in TRAINED else []
            if seeds and scenario not in plan.timesteps:
                raise ValueError(f"reproduce plan: no timesteps for scenario {scenario!r}")
            for seed in seeds:
                specs.append(
                    RunSpec(
                        method=method,
                        scenario=scenario,
                        seed=int(seed),
                        timesteps=int(plan.timesteps[scenario]),
                        run_dir=str(run_dir_of(runs_dir, scenario, method, seed).resolve()),
                        config=dict(plan.config.get(method, {})),
                    )
                )
    return specs


def train_plan(
    plan: Plan,
    scenarios: Sequence[str],
    runs_dir: Path,
    methods: Sequence[str] = METHODS,
    progress: bool = True,
    cluster: ClusterOptions | None = None,
) -> Path:
    """Train every run of the plan not finished yet, each as a Ray task
    (:func:`~intent_decision.distributed.executor.execute_runs`: local by default,
    ``cluster.address`` to join a cluster; interrupted runs resume, failed ones are
    retried), then collect the final checkpoints in the quick layout; returns that dir.
    Raises :class:`~intent_decision.distributed.executor.RunsFailedError` if a run
    still failed (the finished ones stay on disk for the next attempt)."""
    from intent_decision.distributed.executor import RunsFailedError, execute_runs

    runs_dir = Path(runs_dir)
    specs = plan_runs(plan, scenarios, runs_dir, methods)
    reports = execute_runs(specs, cluster, progress=progress, jobs_log=runs_dir / "jobs.log")
    if any(r.status == "failed" for r in reports):
        raise RunsFailedError(reports)
    ckpt_dir = runs_dir / "checkpoints"
    for spec in specs:
        export_checkpoint(Path(spec.run_dir), spec.method, spec.seed, ckpt_dir / spec.scenario)
    return ckpt_dir


# --------------------------------------------------------------------------- checkpoints


def find_checkpoints(
    checkpoints_dir: str | Path, scenario: str, methods: Sequence[str] = METHODS
) -> dict[str, list[tuple[int | None, Path]]]:
    """``{method: [(seed or None, path), ...]}`` under ``<checkpoints_dir>/<scenario>/``."""
    found: dict[str, list[tuple[int | None, Path]]] = {}
    folder = Path(checkpoints_dir) / scenario
    if not folder.is_dir():
        return found
    for path in sorted(folder.iterdir()):
        m = _CKPT_RE.match(path.name)
        if not m or m["method"] not in methods or SUFFIX[m["method"]] != path.suffix:
            continue
        seed = int(m["seed"]) if m["seed"] is not None else None
        found.setdefault(m["method"], []).append((seed, path))
    for method in DERIVED:
        base = REGISTRY[method].base
        found.pop(method, None)
        if method in methods:
            base_found = find_checkpoints(checkpoints_dir, scenario, (base,)).get(base)
            if base_found:
                found[method] = list(base_found)
    for runs in found.values():
        runs.sort(key=lambda r: -1 if r[0] is None else r[0])
    return found


def train_budget(path: Path) -> int | None:
    """Environment steps a checkpoint was trained for (None if not recorded)."""
    try:
        if path.suffix == ".zip":
            return int(json.loads(path.with_suffix(".json").read_text())["timesteps"])
        import torch

        data = torch.load(path, map_location="cpu", weights_only=True)
        return int(data.get("training", {}).get("global_step"))
    except Exception:
        return None
