"""``intent-decision sweep``: a grid of training runs for the experiments, each a Ray task.

The grid is the product of the scenarios, methods, seeds and every axis of config
fields (``--set FIELD=V1,V2``: ``JointPPOConfig`` fields for ours and the ablation, a
field of its ``model`` section by its dotted key, ``model.policy_hidden`` or
``model.spectral.n_fft``; the SB3 parameters for a baseline) and training-only reward
weights (``--reward WEIGHT=V1,V2``), optionally read from a YAML file (``--grid``; the
command line adds to and overrides it)::

    tag: ent_and_collision
    scenarios: [intersection_v0]
    methods: [ours, sb3_ppo]
    seeds: [1, 2]
    timesteps: 30000
    config: {ent_coef: [0.0, 0.01]}
    reward: {w_col: [-5, -20]}
    episodes: 100          # evaluation episodes per run (0: train only)
    eval_seed: 900000      # the validation seeds (neither training nor Table II)

Every run trains into ``<runs>/<tag>/<point>/<scenario>/<method>_s<seed>/`` (``<point>``:
``ent_coef=0.01+w_col=-20``, or ``base`` without axes), then its final checkpoint is
evaluated into ``<out>/<tag>/<point>/<scenario>_<method>_s<seed>.json`` (with the run's
``.metrics.csv`` beside it), inside the same task. ``<out>/<tag>/sweep.csv`` and
``sweep.md`` list every run's success, efficiency and safety, and the means over seeds.
Finished runs are skipped and interrupted ones resume, as for ``reproduce``.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import statistics
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from intent_decision.cli_args import Command, add_commands
from intent_decision.distributed.runs import RUN_METHODS, RunSpec

if TYPE_CHECKING:
    from intent_decision.distributed.executor import ClusterOptions

#: Keys a grid file may hold.
GRID_KEYS: tuple[str, ...] = (
    "tag",
    "scenarios",
    "methods",
    "seeds",
    "timesteps",
    "config",
    "reward",
    "config_file",
    "episodes",
    "eval_seed",
)
SUMMARY_COLUMNS: tuple[str, ...] = (
    "point",
    "scenario",
    "method",
    "seed",
    "timesteps",
    "episodes",
    "success_pct",
    "efficiency_pct",
    "safety_pct",
    "report",
)


@dataclass
class Grid:
    """A sweep: what is crossed with what, and how each run is evaluated."""

    tag: str = "sweep"
    """Name of the sweep: its folder under the runs and results dirs."""
    scenarios: list[str] = field(default_factory=list)
    """Scenarios of every point."""
    methods: list[str] = field(default_factory=lambda: ["ours"])
    """Methods of every point."""
    seeds: list[int] = field(default_factory=lambda: [1])
    """Training seeds of every point."""
    timesteps: int = 0
    """Environment steps per run."""
    config: dict[str, list[Any]] = field(default_factory=dict)
    """Config axes: field (a dotted key for a nested one, ``model.policy_hidden``) -> the
    values it takes."""
    reward: dict[str, list[float]] = field(default_factory=dict)
    """Reward-weight axes: weight -> the values it takes."""
    config_file: str | None = None
    """Base ``JointPPOConfig`` YAML of ours and the ablation (``train --config``)."""
    episodes: int = 100
    """Evaluation episodes per run (0: train only)."""
    eval_seed: int = 900000
    """First evaluation seed (default: the validation seeds)."""

    def points(self) -> list[tuple[str, dict[str, Any], dict[str, float]]]:
        """``[(label, config overrides, reward overrides)]``: the product of the axes
        (the label names the axes with more than one value; ``base`` if none)."""
        axes = [("config", k, v) for k, v in self.config.items()]
        axes += [("reward", k, v) for k, v in self.reward.items()]
        out = []
        for values in itertools.product(*(vals for _, _, vals in axes)):
            config: dict[str, Any] = {}
            reward: dict[str, float] = {}
            parts = []
            for (kind, key, vals), value in zip(axes, values, strict=True):
                (config if kind == "config" else reward)[key] = value
                if len(vals) > 1:  # a constant is no axis of the label
                    parts.append(f"{key}={_text(value)}")
            out.append(("+".join(parts) or "base", config, reward))
        return out

    def runs(self, runs_dir: Path, out_dir: Path) -> list[RunSpec]:
        """Every run of the sweep (point, then scenario, method, seed)."""
        specs = []
        for label, config, reward in self.points():
            for scenario in self.scenarios:
                for method in self.methods:
                    for seed in self.seeds:
                        run = runs_dir / self.tag / label / scenario / f"{method}_s{seed}"
                        report = out_dir / self.tag / label / f"{scenario}_{method}_s{seed}.json"
                        specs.append(
                            RunSpec(
                                method=method,
                                scenario=scenario,
                                seed=int(seed),
                                timesteps=int(self.timesteps),
                                run_dir=str(run.resolve()),
                                config=dict(config),
                                reward=dict(reward),
                                config_file=(
                                    str(Path(self.config_file).resolve())
                                    if self.config_file and method in ("ours", "ppo_ablation")
                                    else None
                                ),
                                label="" if label == "base" else label,
                                eval_episodes=int(self.episodes),
                                eval_seed=int(self.eval_seed),
                                eval_out=str(report.resolve()) if self.episodes > 0 else None,
                            )
                        )
        return specs


def _text(value: Any) -> str:
    """A grid value as it appears in a point's label (and folder name)."""
    text = json.dumps(value, separators=(",", ":")) if not isinstance(value, str) else value
    return text.replace("/", "_").replace(" ", "")


def split_values(text: str) -> list[str]:
    """``"0,0.01"`` -> ``["0", "0.01"]``, commas inside brackets kept
    (``"[64,64],[128]"`` -> ``["[64,64]", "[128]"]``)."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    return [p.strip() for p in parts]


def parse_axis(item: str, flag: str) -> tuple[str, list[Any]]:
    """``"KEY=V1,V2"`` -> ``("KEY", [V1, V2])``, each value read as YAML (``0.01``,
    ``true``, ``[64, 64]``)."""
    key, sep, values = item.partition("=")
    if not sep or not key.strip() or not values.strip():
        raise ValueError(f"{flag} expects KEY=V1[,V2...], got {item!r}")
    parsed = [yaml.safe_load(v) for v in split_values(values)]
    if any(v is None for v in parsed):
        raise ValueError(f"{flag} {item!r}: an empty value")
    return key.strip(), parsed


def load_grid(path: str | Path | None) -> Grid:
    """A grid file (see module doc); an empty grid without a file."""
    from intent_decision.learning.config import read_mapping_file

    if path is None:
        return Grid()
    data = read_mapping_file(path, "grid", ", ".join(GRID_KEYS))
    path = Path(path)
    unknown = sorted(set(data) - set(GRID_KEYS))
    if unknown:
        raise ValueError(f"{path}: unknown grid key(s): {', '.join(unknown)}")
    grid = Grid()
    for key in ("tag", "config_file"):
        if key in data:
            setattr(grid, key, None if data[key] is None else str(data[key]))
    for key in ("scenarios", "methods"):
        if key in data:
            setattr(grid, key, [str(x) for x in _as_list(data[key])])
    if "seeds" in data:
        grid.seeds = [int(x) for x in _as_list(data["seeds"])]
    for key in ("timesteps", "episodes", "eval_seed"):
        if key in data:
            setattr(grid, key, int(data[key]))
    for key in ("config", "reward"):
        axes = data.get(key) or {}
        if not isinstance(axes, dict):
            raise ValueError(f"{path}: {key} must map names to lists of values")
        setattr(grid, key, {str(k): _as_list(v) for k, v in axes.items()})
    return grid


def _as_list(value: Any) -> list[Any]:
    return list(value) if isinstance(value, list | tuple) else [value]


def grid_from_args(args: argparse.Namespace) -> Grid:
    """The grid file (if any) with the command line's values over it."""
    from intent_decision.scenarios import scenario_names
    from intent_decision.scenarios.config import check_reward_overrides

    grid = load_grid(args.grid)
    for key in ("tag", "scenarios", "methods", "seeds", "timesteps", "episodes", "eval_seed"):
        value = getattr(args, key)
        if value is not None:
            setattr(grid, key, value)
    if args.config is not None:
        grid.config_file = args.config
    for item in args.set:
        key, values = parse_axis(item, "--set")
        grid.config[key] = values
    for item in args.reward:
        key, values = parse_axis(item, "--reward")
        grid.reward[key] = values
    if not grid.scenarios:
        raise ValueError("no scenarios (--scenarios, or scenarios: in the grid file)")
    unknown = sorted(set(grid.scenarios) - set(scenario_names()))
    if unknown:
        raise ValueError(f"unknown scenario(s): {', '.join(unknown)}")
    unknown = sorted(set(grid.methods) - set(RUN_METHODS))
    if unknown:
        known = ", ".join(RUN_METHODS)
        raise ValueError(f"unknown method(s): {', '.join(unknown)} (one of {known})")
    if grid.timesteps < 1:
        raise ValueError("--timesteps must be >= 1 (or timesteps: in the grid file)")
    if not grid.seeds or not grid.methods:
        raise ValueError("a sweep needs at least one method and one seed")
    if grid.episodes < 0:
        raise ValueError(f"--episodes must be >= 0, got {grid.episodes}")
    if not grid.tag or "/" in grid.tag or grid.tag in (".", ".."):
        raise ValueError(f"--tag must be a folder name, got {grid.tag!r}")
    for key, values in grid.reward.items():
        for value in values:
            check_reward_overrides({key: value})
    if grid.episodes:
        from intent_decision.seeding import check_eval_seeds

        check_eval_seeds(int(grid.eval_seed), int(grid.episodes))
    return grid


# --------------------------------------------------------------------------- summary


def summary_rows(specs: Sequence[RunSpec]) -> list[dict[str, Any]]:
    """One row per evaluated run (from its report): the point, the run and its metrics."""
    rows = []
    for spec in specs:
        if not spec.eval_out or not Path(spec.eval_out).is_file():
            continue
        s = json.loads(Path(spec.eval_out).read_text())["summary"]
        pct = {
            k: None if s.get(v) is None else 100.0 * float(s[v])
            for k, v in (
                ("success_pct", "success_rate"),
                ("efficiency_pct", "efficiency"),
                ("safety_pct", "safety"),
            )
        }
        rows.append(
            {
                "point": spec.label or "base",
                "scenario": spec.scenario,
                "method": spec.method,
                "seed": spec.seed,
                "timesteps": spec.timesteps,
                "episodes": s.get("episodes"),
                **pct,
                "report": spec.eval_out,
            }
        )
    return rows


def write_summary(rows: Sequence[dict[str, Any]], grid: Grid, out_dir: Path) -> tuple[Path, Path]:
    """``sweep.csv`` (every run) and ``sweep.md`` (means over seeds per point)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, md_path = out_dir / "sweep.csv", out_dir / "sweep.md"
    with csv_path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: f"{v:.2f}" if isinstance(v, float) else v for k, v in row.items()})
    lines = [
        f"# Sweep {grid.tag}",
        "",
        f"{grid.timesteps} env steps per run; evaluation: {grid.episodes} episodes per run, "
        f"seeds {grid.eval_seed}..{grid.eval_seed + grid.episodes - 1}. Cells: mean over "
        "training seeds (%).",
        "",
        "| point | scenario | method | seeds | succ. | eff. | safety |",
        "|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["point"], row["scenario"], row["method"]), []).append(row)
    for (point, scenario, method), group in groups.items():
        cells = []
        for key in ("success_pct", "efficiency_pct", "safety_pct"):
            vals = [r[key] for r in group if r[key] is not None and not math.isnan(r[key])]
            cells.append(f"{statistics.fmean(vals):.1f}" if vals else "-")
        seeds = " ".join(str(r["seed"]) for r in group)
        lines.append(f"| {point} | {scenario} | {method} | {seeds} | " + " | ".join(cells) + " |")
    md_path.write_text("\n".join(lines) + "\n")
    return csv_path, md_path


# --------------------------------------------------------------------------- command


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` sub-command."""
    add_commands(subparsers, SWEEP)


def _add_axis(p: argparse.ArgumentParser, flag: str, metavar: str, help: str) -> None:
    """A repeatable option of one axis of the grid, ``KEY=V1,V2``."""
    p.add_argument(flag, action="append", default=[], metavar=metavar, help=help)


def _arguments(p: argparse.ArgumentParser) -> None:
    from intent_decision.distributed.executor import add_cluster_arguments

    p.add_argument("--grid", default=None, help="grid YAML (keys: " + ", ".join(GRID_KEYS) + ")")
    p.add_argument("--tag", default=None, help="sweep name (default: the grid's, or sweep)")
    p.add_argument("--scenarios", nargs="+", default=None, help="scenarios")
    p.add_argument("--methods", nargs="+", default=None, help="methods (default: ours)")
    p.add_argument("--seeds", nargs="+", type=int, default=None, help="training seeds (default 1)")
    p.add_argument("--timesteps", type=int, default=None, help="environment steps per run")
    _add_axis(
        p,
        "--set",
        "FIELD=V1,V2",
        "a config axis (JointPPOConfig field, a model field by its dotted key, or an "
        "SB3 parameter), e.g. ent_coef=0,0.01 or model.policy_hidden=64,128",
    )
    _add_axis(
        p, "--reward", "WEIGHT=V1,V2", "a training-only reward-weight axis, e.g. w_col=-5,-20"
    )
    p.add_argument("--config", default=None, help="base JointPPOConfig YAML (ours, ablation)")
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="evaluation episodes per run (default 100; 0: train only)",
    )
    p.add_argument(
        "--eval-seed",
        type=int,
        default=None,
        help="first evaluation seed (default 900000: validation seeds)",
    )
    p.add_argument("--runs", default="runs/sweeps", help="run directories (default: runs/sweeps)")
    p.add_argument(
        "--out",
        default="results/experiments",
        help="reports and summary under <out>/<tag>/ (default: results/experiments)",
    )
    p.add_argument("--dry-run", action="store_true", help="list the runs and exit")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_cluster_arguments(p)


def sweep(
    grid: Grid,
    runs_dir: str | Path = "runs/sweeps",
    out_dir: str | Path = "results/experiments",
    cluster: ClusterOptions | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the sweep; ``{"reports", "rows", "csv", "md"}`` (failed runs in the reports)."""
    from intent_decision.distributed.executor import execute_runs

    runs_dir, out_dir = Path(runs_dir), Path(out_dir)
    specs = grid.runs(runs_dir, out_dir)
    reports = execute_runs(
        specs, cluster, progress=progress, jobs_log=runs_dir / grid.tag / "jobs.log"
    )
    rows = summary_rows(specs)
    csv_path, md_path = write_summary(rows, grid, out_dir / grid.tag)
    return {"reports": reports, "rows": rows, "csv": csv_path, "md": md_path}


def _main(args: argparse.Namespace) -> int:
    from intent_decision.distributed.executor import cluster_options, summary

    grid = grid_from_args(args)
    cluster = cluster_options(args)
    if args.dry_run:
        from intent_decision.distributed.runs import check_spec

        for spec in grid.runs(Path(args.runs), Path(args.out)):
            check_spec(spec)
            print(f"{spec.name}  ->  {spec.run_dir}")
        return 0
    result = sweep(grid, args.runs, args.out, cluster, progress=not args.no_progress)
    print(summary(result["reports"]))
    print(f"wrote {result['csv']} and {result['md']}")
    failed = [r for r in result["reports"] if r.status == "failed"]
    if failed:
        print(f"intent-decision sweep: {len(failed)} run(s) failed", file=sys.stderr)
        return 1
    return 0


SWEEP = Command(
    "sweep",
    help="train (and evaluate) a grid of runs on Ray: config fields, reward weights, "
    "scenarios, methods, seeds",
    description=(
        "Train every point of a grid (config fields x reward weights x scenarios x "
        "methods x seeds) as Ray tasks, evaluate each final checkpoint on validation "
        "episodes, and write <out>/<tag>/sweep.{csv,md}. Finished runs are skipped, "
        "interrupted ones resume."
    ),
    arguments=_arguments,
    run=_main,
)
