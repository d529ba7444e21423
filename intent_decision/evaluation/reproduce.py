"""``intent-decision reproduce``: the paper's Table II (and learning curves) end to end.

Two modes:

* **quick** (``--quick``): re-evaluate the shipped checkpoints only, found as
  ``<checkpoints>/<scenario>/<method>[_seed<K>].{pt,zip}`` (``.zip`` with its ``.json``
  sidecar; an optional ``<method>_seed<K>.metrics.csv`` next to it feeds the learning
  curves);
* **full** (default): train every method x scenario x seed of the plan (the ``reproduce``
  section of ``config/baselines.yaml``, the one list of the runs: ours, ppo_ablation and
  sb3_ppo with 3 seeds, sb3_dqn and sb3_a2c with 1, a budget per scenario), each run a Ray
  task (:mod:`intent_decision.distributed`: a local Ray by default, ``--address`` to join
  a cluster) training through the same Python API as ``intent-decision train`` into its
  default ``<runs>/<scenario>/<method>_s<K>/`` (a finished run is not retrained, an
  interrupted one resumes from its last checkpoint, a failed one is retried
  ``--max-retries`` times and then reported), collect the final checkpoints under
  ``<runs>/checkpoints/`` in the quick-mode layout, then evaluate them exactly as quick
  mode does. ``<runs>/jobs.log`` gets a start and an end line per run.

Every checkpoint is evaluated on the same episodes (``--seed`` .. ``--seed + --episodes -
1``, evaluation range only). Per method and scenario, the per-seed success rate,
efficiency and safety are aggregated over seeds: mean, sample std and a 95 % interval
(Student t over the seed means for >= 2 seeds; for a single seed, the episode-level
interval of :func:`intent_decision.evaluation.metrics.summarize`: Wilson for rates,
Student t for efficiency). Outputs under ``--out``:

* ``table2.csv``: one row per method x scenario (percentages);
* ``table2.md``: the same next to the paper's numbers (``results/paper_table2.csv``, a copy
  of the paper's Table II shipped with the repository); the paper's "PPO" row is shown
  against both ``ppo_ablation`` (the paper's ablation) and ``sb3_ppo``;
* ``eval/<scenario>/<method>_seed<K>.json``: every evaluation report;
* ``curves_<scenario>.png``: learning curves of all methods (where metrics exist).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import shutil
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from scipy import stats

from intent_decision.methods import DERIVED, METHODS, REGISTRY, TRAINED

if TYPE_CHECKING:
    from intent_decision.distributed.executor import ClusterOptions
    from intent_decision.distributed.runs import RunSpec

#: Paired comparisons of the table (over the same evaluation episodes): (a, b) -> a - b.
PAIRS: tuple[tuple[str, str], ...] = (
    ("ours", "ppo_ablation"),
    ("ours_shield", "ours"),
    ("ours_plan", "ours"),
    ("ours_plan_shield", "ours_plan"),
)
#: Reference policies shown beside the learned rows (``results/reference/``).
REFERENCES: tuple[str, ...] = ("idle", "gap", "lookahead", "lookahead_cv")
#: Checkpoint suffix per method.
SUFFIX: dict[str, str] = {name: m.suffix for name, m in REGISTRY.items()}
#: Paper Table II row compared against each of our methods.
PAPER_ROW: dict[str, str] = {name: m.paper_row for name, m in REGISTRY.items()}
METRICS: tuple[str, ...] = ("success", "efficiency", "safety")
_SUMMARY_KEY = {"success": "success_rate", "efficiency": "efficiency", "safety": "safety"}
_SUMMARY_CI = {"success": "success_ci", "efficiency": "efficiency_ci", "safety": "safety_ci"}
_CKPT_RE = re.compile(r"^(?P<method>[a-z0-9_]+?)(?:_seed(?P<seed>\d+))?\.(?P<ext>pt|zip)$")

TABLE_COLUMNS: tuple[str, ...] = (
    "method",
    "scenario",
    "n_seeds",
    "seeds",
    "episodes",
    "eval_seed_first",
    "eval_seed_last",
    "train_timesteps",
    *(f"{m}_{s}" for m in METRICS for s in ("mean", "std", "ci_low", "ci_high")),
    "ci_method",
)


# --------------------------------------------------------------------------- plan


@dataclass
class Plan:
    """What full mode trains, and the evaluation protocol (``reproduce`` of the YAML)."""

    seeds: dict[str, list[int]] = field(default_factory=dict)
    """Training seeds per method (each seed is one run)."""
    timesteps: dict[str, int] = field(default_factory=dict)
    """Environment steps per run, per scenario."""
    eval_episodes: int = 100
    """Evaluation episodes per checkpoint."""
    eval_seed: int = 10000
    """First evaluation seed."""
    config: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per method, overrides of its training config (``JointPPOConfig`` fields, or the
    SB3 parameters); empty: the defaults, as the shipped runs were trained."""


def load_plan(path: str | Path | None = None) -> Plan:
    """The ``reproduce`` section of ``config/baselines.yaml`` (or of ``path``)."""
    from intent_decision.learning.baselines import load_yaml

    data = load_yaml(path).get("reproduce") or {}
    plan = Plan(
        seeds={str(k): [int(s) for s in v] for k, v in (data.get("seeds") or {}).items()},
        timesteps={str(k): int(v) for k, v in (data.get("timesteps") or {}).items()},
        eval_episodes=int(data.get("eval_episodes", 100)),
        eval_seed=int(data.get("eval_seed", 10000)),
        config={str(k): dict(v or {}) for k, v in (data.get("config") or {}).items()},
    )
    unknown = sorted((set(plan.seeds) | set(plan.config)) - set(TRAINED))
    if unknown:
        raise ValueError(f"reproduce plan: unknown method(s) {', '.join(unknown)}")
    return plan


def default_paper_table() -> Path:
    """``results/paper_table2.csv`` of the source tree (the paper's Table II)."""
    from intent_decision.resources import package_file

    return package_file("results/paper_table2.csv")


def load_paper_table(path: str | Path | None = None) -> dict[tuple[str, str], dict[str, float]]:
    """``{(paper method, scenario): {"success": %, "efficiency": %, "safety": %}}``;
    empty if the file is missing."""
    path = Path(path) if path is not None else default_paper_table()
    if not path.is_file():
        return {}
    out: dict[tuple[str, str], dict[str, float]] = {}
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            out[(row["method"], row["scenario"])] = {
                "success": float(row["success_pct"]),
                "efficiency": float(row["efficiency_pct"]),
                "safety": float(row["safety_pct"]),
            }
    return out


# --------------------------------------------------------------------------- training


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
            seeds = plan.seeds.get(method, []) if method in TRAINED else []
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


# --------------------------------------------------------------------------- evaluation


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


def aggregate(values: Sequence[float], single_ci: Sequence[float] | None = None) -> dict:
    """Mean, sample std and 95 % interval over seeds, in the units of ``values``."""
    vals = [float(v) for v in values if v is not None]
    n = len(vals)
    if n == 0:
        return {"mean": None, "std": None, "ci_low": None, "ci_high": None}
    mean = statistics.fmean(vals)
    if n == 1:
        std = 0.0
        lo, hi = single_ci if single_ci is not None else (mean, mean)
    else:
        std = statistics.stdev(vals)
        half = float(stats.t.ppf(0.975, n - 1)) * std / math.sqrt(n)
        lo, hi = mean - half, mean + half
    return {"mean": mean, "std": std, "ci_low": max(0.0, lo), "ci_high": min(100.0, hi)}


def table_row(
    method: str, scenario: str, runs: Sequence[dict[str, Any]], episodes: int, first_seed: int
) -> dict[str, Any]:
    """One ``table2.csv`` row from the evaluation reports of a method's seeds."""
    row: dict[str, Any] = {
        "method": method,
        "scenario": scenario,
        "n_seeds": len(runs),
        "seeds": " ".join("-" if r["train_seed"] is None else str(r["train_seed"]) for r in runs),
        "episodes": int(episodes),
        "eval_seed_first": int(first_seed),
        "eval_seed_last": int(first_seed) + int(episodes) - 1,
    }
    budgets = sorted({r["train_timesteps"] for r in runs if r["train_timesteps"] is not None})
    row["train_timesteps"] = " ".join(str(b) for b in budgets)
    for metric in METRICS:
        per_seed = [r["summary"][_SUMMARY_KEY[metric]] for r in runs]
        per_seed = [None if v is None else 100.0 * v for v in per_seed]
        ci = runs[0]["summary"][_SUMMARY_CI[metric]] if len(runs) == 1 else None
        agg = aggregate(per_seed, None if ci is None else [100.0 * c for c in ci])
        for key, value in agg.items():
            row[f"{metric}_{key}"] = value
    row["ci_method"] = (
        "t over seeds"
        if len(runs) > 1
        else "single seed: Wilson (succ., safety), t over episodes (eff.)"
    )
    return row


def evaluate_checkpoints(
    checkpoints_dir: Path,
    scenarios: Sequence[str],
    episodes: int,
    seed: int,
    out_dir: Path,
    methods: Sequence[str] = METHODS,
    progress: bool = True,
    jobs_n: int = 1,
) -> list[dict[str, Any]]:
    """Evaluate every checkpoint found (``jobs_n`` in parallel processes); the
    ``table2.csv`` rows (identical for any ``jobs_n``: each episode is seeded)."""
    from tqdm import tqdm

    from intent_decision.evaluation.evaluate import write_report
    from intent_decision.seeding import check_eval_seeds

    check_eval_seeds(int(seed), int(episodes))
    jobs = []
    for scenario in scenarios:
        for method, runs in find_checkpoints(checkpoints_dir, scenario, methods).items():
            jobs.extend((scenario, method, s, p) for s, p in runs)
    if not jobs:
        raise FileNotFoundError(
            f"no checkpoints under {checkpoints_dir}/<scenario>/<method>[_seedK].(pt|zip) "
            f"for {', '.join(scenarios)}"
        )
    reports: dict[tuple[str, str], list[dict[str, Any]]] = {}
    results: dict[int, dict[str, Any]] = {}
    for i, (scenario, method, train_seed, path) in enumerate(jobs):
        report_path = out_dir / "eval" / scenario / report_name(method, train_seed)
        cached = _cached_report(report_path, path)
        if (
            cached is not None
            and cached.get("seeds") == {"first": int(seed), "count": episodes}
            and cached.get("policy") == policy_spec(method, path)
        ):
            results[i] = cached
    todo = [(i, job) for i, job in enumerate(jobs) if i not in results]
    bar = tqdm(total=len(todo), desc="evaluate", unit="ckpt", disable=not progress)

    def out_of(i: int) -> str:
        scenario, method, train_seed, _ = jobs[i]
        return str(out_dir / "eval" / scenario / report_name(method, train_seed))

    if jobs_n <= 1:
        for i, (scenario, method, _, path) in todo:
            bar.set_postfix_str(f"{scenario}/{path.name}")
            results[i] = _evaluate_one(scenario, method, str(path), episodes, seed, out_of(i))
            bar.update()
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs_n, mp_context=ctx) as pool:
            futures = {
                pool.submit(_evaluate_one, sc, m, str(p), episodes, seed, out_of(i)): i
                for i, (sc, m, _, p) in todo
            }
            for fut in as_completed(futures):
                results[futures[fut]] = fut.result()
                bar.update()
    bar.close()
    for i, (scenario, method, train_seed, path) in enumerate(jobs):
        report = results[i]
        write_report(report, out_dir / "eval" / scenario / report_name(method, train_seed))
        report["train_seed"] = train_seed
        report["train_timesteps"] = train_budget(path)
        reports.setdefault((scenario, method), []).append(report)
    rows = []
    for scenario in scenarios:
        for method in methods:
            if (scenario, method) in reports:
                rows.append(table_row(method, scenario, reports[scenario, method], episodes, seed))
    return rows


def _evaluate_one(
    scenario: str, method: str, path: str, episodes: int, seed: int, out: str
) -> dict[str, Any]:
    """One checkpoint's evaluation report, written to ``out`` as soon as it is done (an
    interrupted evaluation continues after its last finished episode; top level: runs in
    worker processes)."""
    import torch

    from intent_decision.evaluation.evaluate import evaluate, write_report

    torch.set_num_threads(1)
    spec = policy_spec(method, Path(path))
    report = evaluate(
        scenario, spec, episodes=episodes, seed=seed, progress=False, method=method, out=out
    )
    report["checkpoint_sha256"] = file_sha256(Path(path))
    write_report(report, out)
    return report


def policy_spec(method: str, path: Path) -> str:
    """The ``evaluate`` policy spec of ``method``'s checkpoint ``path``."""
    prefix = REGISTRY[method].policy_prefix
    return f"{prefix}{path}"


def report_name(method: str, train_seed: int | None) -> str:
    """``<method>_seed<K>.json`` (``<method>.json`` without a seed)."""
    return f"{method}_seed{train_seed}.json" if train_seed is not None else f"{method}.json"


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _cached_report(report_path: Path, checkpoint: Path) -> dict[str, Any] | None:
    """An earlier evaluation report of exactly this checkpoint file (by SHA-256), if any.

    Lets ``reproduce`` re-run in seconds after only some checkpoints changed; the episode
    count and seed are checked by the caller.
    """
    try:
        report = json.loads(report_path.read_text())
    except (OSError, ValueError):
        return None
    if report.get("checkpoint_sha256") != file_sha256(checkpoint):
        return None
    return report


# --------------------------------------------------------------------------- outputs


def _fmt(value: Any, digits: int = 1) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def write_table_csv(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=TABLE_COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _fmt(row.get(k), 2) for k in TABLE_COLUMNS})
    return path


def _cell(row: dict[str, Any], metric: str) -> str:
    mean = row.get(f"{metric}_mean")
    if mean is None:
        return "-"
    text = f"{mean:.1f}"
    if row["n_seeds"] > 1:
        text += f" ± {row[f'{metric}_std']:.1f}"
    lo, hi = row.get(f"{metric}_ci_low"), row.get(f"{metric}_ci_high")
    if lo is not None and hi is not None:
        text += f" [{lo:.1f}, {hi:.1f}]"
    return text


def render_markdown(
    rows: Sequence[dict[str, Any]],
    paper: dict[tuple[str, str], dict[str, float]],
    mode: str,
    wall_s: float | None = None,
    out_dir: Path | None = None,
) -> str:
    """``table2.md``: per scenario, ours next to the paper's Table II."""
    lines = [
        "# Table II: success rate, efficiency and safety (%)",
        "",
        f"Mode: {mode}. Cells: mean over training seeds ± sample std, [95 % interval] "
        "(t over seeds; one seed: Wilson for succ./safety, t over episodes for eff.). "
        "Paper: the paper's Table II (its PPO row is the ablation; shown against both "
        "`ppo_ablation` and `sb3_ppo`).",
        "",
    ]
    if rows:
        r0 = rows[0]
        lines += [
            f"Evaluation: {r0['episodes']} episodes per checkpoint, seeds "
            f"{r0['eval_seed_first']}..{r0['eval_seed_last']} (never used in training).",
            "",
        ]
    lines += [*overview_table(rows, paper), ""]
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        lines += [
            f"## {scenario}",
            "",
            "| method | seeds | train steps | succ. | eff. | safety "
            "| paper succ. | paper eff. | paper safety |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for row in (r for r in rows if r["scenario"] == scenario):
            ref = paper.get((PAPER_ROW.get(row["method"], ""), scenario), {})
            paper_cells = [_fmt(ref.get(m), 0) if m in ref else "-" for m in METRICS]
            lines.append(
                f"| {row['method']} | {row['n_seeds']} | {row['train_timesteps'] or '-'} | "
                + " | ".join(_cell(row, m) for m in METRICS)
                + " | "
                + " | ".join(paper_cells)
                + " |"
            )
        lines.append("")
    if out_dir is not None:
        lines += _extra_sections(out_dir, list(dict.fromkeys(r["scenario"] for r in rows)))
    if wall_s is not None:
        lines += [f"Wall time: {wall_s:.0f} s.", ""]
    return "\n".join(lines)


def paired_differences(
    out_dir: Path, scenarios: Sequence[str], pairs: Sequence[tuple[str, str]] = PAIRS
) -> list[dict[str, Any]]:
    """Success of method a minus method b, paired over the same evaluation episodes of the
    same training seeds (``<out>/eval/<scenario>/<method>_seed<K>.json``), with the exact
    McNemar test on the discordant episodes (two-sided p)."""
    from scipy.stats import binomtest

    rows = []
    for a, b in pairs:
        for scenario in scenarios:
            folder = Path(out_dir) / "eval" / scenario
            pairs_ab = []
            for path_a in sorted(folder.glob(f"{a}_seed*.json")):
                path_b = folder / path_a.name.replace(f"{a}_seed", f"{b}_seed", 1)
                if not path_b.is_file():
                    continue
                ea = {e["seed"]: e["success"] for e in json.loads(path_a.read_text())["episodes"]}
                eb = {e["seed"]: e["success"] for e in json.loads(path_b.read_text())["episodes"]}
                pairs_ab += [(ea[k], eb[k]) for k in sorted(ea.keys() & eb.keys())]
            if not pairs_ab:
                continue
            only_a = sum(1 for x, y in pairs_ab if x and not y)
            only_b = sum(1 for x, y in pairs_ab if y and not x)
            n = len(pairs_ab)
            p_value = binomtest(only_a, only_a + only_b, 0.5).pvalue if only_a + only_b else 1.0
            rows.append(
                {
                    "a": a,
                    "b": b,
                    "scenario": scenario,
                    "episodes": n,
                    "diff": 100.0 * (only_a - only_b) / n,
                    "only_a": only_a,
                    "only_b": only_b,
                    "p": float(p_value),
                }
            )
    return rows


def reference_rows(out_dir: Path, scenarios: Sequence[str]) -> list[dict[str, Any]]:
    """Summaries of the reference policies evaluated on the same seeds
    (``<out>/reference/<scenario>_<policy>.json``, ``scripts/evaluate_references.sh``)."""
    rows = []
    for ref in REFERENCES:
        for scenario in scenarios:
            path = Path(out_dir) / "reference" / f"{scenario}_{ref}.json"
            if path.is_file():
                report = json.loads(path.read_text())
                rows.append({"policy": ref, "scenario": scenario, **report["summary"]})
    return rows


def _extra_sections(out_dir: Path, scenarios: Sequence[str]) -> list[str]:
    lines: list[str] = []
    diffs = paired_differences(out_dir, scenarios)
    if diffs:
        lines += [
            "## Paired differences in success (same episodes, same training seeds)",
            "",
            "a - b in percentage points over every (training seed, evaluation episode) "
            "pair; episodes only a / only b solved; p: exact McNemar test (two-sided).",
            "",
            "| a - b | scenario | pairs | diff. (pp) | only a | only b | p |",
            "|---|---|---|---|---|---|---|",
        ]
        lines += [
            f"| {d['a']} - {d['b']} | {d['scenario']} | {d['episodes']} | {d['diff']:+.1f} "
            f"| {d['only_a']} | {d['only_b']} | {d['p']:.3g} |"
            for d in diffs
        ]
        lines.append("")
    refs = reference_rows(out_dir, scenarios)
    if refs:
        lines += [
            "## Reference policies (same evaluation seeds)",
            "",
            "`lookahead` / `lookahead_cv` read the simulator (privileged; see "
            "intent_decision/planning/lookahead.py): the ceiling the learned rows are read "
            "against, not a method.",
            "",
            "| policy | scenario | episodes | succ. | eff. | safety |",
            "|---|---|---|---|---|---|",
        ]
        for r in refs:
            eff = r.get("efficiency")
            lines.append(
                f"| {r['policy']} | {r['scenario']} | {r['episodes']} | "
                f"{100 * r['success_rate']:.1f} | "
                f"{'-' if eff is None else f'{100 * eff:.1f}'} | {100 * r['safety']:.1f} |"
            )
        lines.append("")
    return lines


def overview_table(
    rows: Sequence[dict[str, Any]], paper: dict[tuple[str, str], dict[str, float]]
) -> list[str]:
    """The paper's Table II layout: one row per method, succ./eff./safety per scenario
    (our means over training seeds, then the paper's rows in italics); best succ. in bold."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    by_key = {(r["method"], r["scenario"]): r for r in rows}
    methods = [m for m in METHODS if any((m, sc) in by_key for sc in scenarios)]
    best = {
        sc: max(float(by_key[m, sc]["success_mean"]) for m in methods if (m, sc) in by_key)
        for sc in scenarios
    }
    head = "| method | " + " | ".join(f"{sc} succ. | eff. | safety" for sc in scenarios) + " |"
    lines = [
        "## Overview (mean over training seeds, %)",
        "",
        head,
        "|---|" + "---|---|---|" * len(scenarios),
    ]
    for m in methods:
        cells = []
        for sc in scenarios:
            row = by_key.get((m, sc))
            if row is None:
                cells += ["-", "-", "-"]
                continue
            values = [_fmt(row[f"{metric}_mean"], 1) or "-" for metric in METRICS]
            if float(row["success_mean"]) == best[sc]:
                values[0] = f"**{values[0]}**"
            cells += values
        seeds = sorted({int(by_key[m, sc]["n_seeds"]) for sc in scenarios if (m, sc) in by_key})
        label = f"{m} (seeds: {'/'.join(map(str, seeds))})"
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    for name in ("A2C", "PPO", "DQN", "Ours"):
        cells = []
        for sc in scenarios:
            ref = paper.get((name, sc), {})
            cells += [_fmt(ref.get(metric), 0) or "-" for metric in METRICS]
        if any(c != "-" for c in cells):
            lines.append(f"| *paper {name}* | " + " | ".join(f"*{c}*" for c in cells) + " |")
    return lines


def plot_curves(
    checkpoints_dir: Path, scenarios: Sequence[str], out_dir: Path, methods=METHODS
) -> list[Path]:
    """``curves_<scenario>.png``: learning curves of every method (mean over its training
    seeds with a min-max band), from the ``*.metrics.csv`` shipped next to the checkpoints."""
    from intent_decision.learning.plot import plot_groups

    written = []
    for scenario in scenarios:
        runs: dict[str, list[Path]] = {}
        trained = [m for m in methods if m in TRAINED]
        for method, found in find_checkpoints(checkpoints_dir, scenario, trained).items():
            csvs = [p.with_suffix(".metrics.csv") for _, p in found]
            csvs = [c for c in csvs if c.is_file()]
            if csvs:
                runs[method] = csvs
        if not runs:
            continue
        out = out_dir / f"curves_{scenario}.png"
        plot_groups(runs, out, title=f"{scenario}: learning curves (Savitzky-Golay smoothed)")
        written.append(out)
    return written


# --------------------------------------------------------------------------- entry point


def reproduce(
    quick: bool = False,
    scenarios: Sequence[str] | None = None,
    episodes: int | None = None,
    seed: int | None = None,
    out: str | Path = "results",
    checkpoints: str | Path = "checkpoints",
    runs: str | Path = "runs",
    methods: Sequence[str] = METHODS,
    config: str | Path | None = None,
    paper_table: str | Path | None = None,
    progress: bool = True,
    jobs: int = 1,
    cluster: ClusterOptions | None = None,
) -> dict[str, Any]:
    """Run the whole pipeline; returns ``{"rows", "table_csv", "table_md", "curves"}``.
    Full mode trains on Ray (``cluster``: where; default a local Ray, see
    :class:`~intent_decision.distributed.executor.ClusterOptions`)."""
    from intent_decision.scenarios import scenario_names

    started = time.perf_counter()
    plan = load_plan(config)
    scenarios = list(scenarios or scenario_names())
    episodes = int(episodes if episodes is not None else plan.eval_episodes)
    seed = int(seed if seed is not None else plan.eval_seed)
    out_dir = Path(out)
    if quick:
        ckpt_dir = Path(checkpoints)
    else:
        ckpt_dir = train_plan(plan, scenarios, Path(runs), methods, progress, cluster)
    rows = evaluate_checkpoints(
        ckpt_dir, scenarios, episodes, seed, out_dir, methods, progress, jobs_n=jobs
    )
    curves = plot_curves(ckpt_dir, scenarios, out_dir, methods)
    wall = time.perf_counter() - started
    table_csv = write_table_csv(rows, out_dir / "table2.csv")
    table_md = out_dir / "table2.md"
    table_md.write_text(
        render_markdown(
            rows,
            load_paper_table(paper_table),
            "quick" if quick else "full",
            wall_s=wall,
            out_dir=out_dir,
        )
    )
    return {
        "rows": rows,
        "table_csv": table_csv,
        "table_md": table_md,
        "curves": curves,
        "wall_s": wall,
    }


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``reproduce`` sub-command."""
    from intent_decision.scenarios import scenario_names

    p = subparsers.add_parser(
        "reproduce",
        help="train and evaluate every method (Table II), or re-evaluate checkpoints (--quick)",
        description=(
            "Reproduce the paper's Table II. Full mode trains every method x scenario x seed "
            "of the plan in config/baselines.yaml, each run a Ray task (a local Ray, or "
            "--address to join a cluster; finished runs are reused, interrupted ones resume "
            "from their last checkpoint) and evaluates the final checkpoints; --quick only "
            "re-evaluates the checkpoints under "
            "--checkpoints. Writes <out>/table2.csv, <out>/table2.md (next to the paper's "
            "numbers) and learning curves."
        ),
    )
    p.add_argument("--quick", action="store_true", help="evaluate shipped checkpoints only")
    p.add_argument(
        "--scenarios",
        nargs="+",
        choices=scenario_names(),
        default=None,
        help="scenarios (default: all four)",
    )
    p.add_argument(
        "--methods",
        nargs="+",
        choices=METHODS,
        default=list(METHODS),
        help="methods (default: all of them)",
    )
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="evaluation episodes per checkpoint (default: plan, 100)",
    )
    p.add_argument(
        "--seed", type=int, default=None, help="first evaluation seed (default: plan, 10000)"
    )
    p.add_argument("--out", default="results", help="output directory (default: results)")
    p.add_argument(
        "--checkpoints",
        default="checkpoints",
        help="quick mode: <dir>/<scenario>/<method>[_seedK].(pt|zip)",
    )
    p.add_argument(
        "--runs",
        default="runs/reproduce",
        help="full mode: training run directories (default: runs/reproduce)",
    )
    p.add_argument("--config", default=None, help="plan YAML (default: config/baselines.yaml)")
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="checkpoints evaluated in parallel processes (default 1)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    add_cluster_arguments(p)
    p.set_defaults(func=_main)


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """The Ray options of the commands that train many runs (``reproduce``, ``sweep``)."""
    g = p.add_argument_group("training on Ray (full mode)")
    g.add_argument(
        "--address",
        default=None,
        help="Ray cluster to join (HOST:6379 from `ray start --head`, or auto); "
        "default: a local Ray with one CPU per core",
    )
    g.add_argument(
        "--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: the cores)"
    )
    g.add_argument(
        "--cpus-per-run",
        type=float,
        default=1.0,
        help="CPUs each training run declares (default 1: one run per core at once)",
    )
    g.add_argument(
        "--max-concurrent",
        type=int,
        default=None,
        help="at most this many runs at once (default: as the CPUs allow)",
    )
    g.add_argument(
        "--max-retries",
        type=int,
        default=2,
        help="a failed run is retried this many times from its last checkpoint (default 2)",
    )


def cluster_options(args: argparse.Namespace) -> ClusterOptions:
    """:class:`~intent_decision.distributed.executor.ClusterOptions` from the arguments of
    :func:`add_cluster_arguments` (a bad value: one-line ``ValueError``)."""
    from intent_decision.distributed.executor import ClusterOptions

    if args.cpus_per_run <= 0:
        raise ValueError(f"--cpus-per-run must be > 0, got {args.cpus_per_run}")
    for name in ("num_cpus", "max_concurrent"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
    if args.max_retries < 0:
        raise ValueError(f"--max-retries must be >= 0, got {args.max_retries}")
    return ClusterOptions(
        address=args.address,
        num_cpus=args.num_cpus,
        cpus_per_run=args.cpus_per_run,
        max_concurrent=args.max_concurrent,
        max_retries=args.max_retries,
    )


def _main(args: argparse.Namespace) -> int:
    from intent_decision.distributed.executor import RunsFailedError, summary

    try:
        result = _reproduce(args)
    except RunsFailedError as exc:
        print(summary(exc.reports), file=sys.stderr)
        print(f"intent-decision reproduce: {exc}", file=sys.stderr)
        return 1
    print(result["table_md"].read_text())
    print(f"wrote {result['table_csv']} and {result['table_md']} ({result['wall_s']:.0f} s)")
    return 0


def _reproduce(args: argparse.Namespace) -> dict[str, Any]:
    return reproduce(
        quick=args.quick,
        scenarios=args.scenarios,
        episodes=args.episodes,
        seed=args.seed,
        out=args.out,
        checkpoints=args.checkpoints,
        runs=args.runs,
        methods=args.methods,
        config=args.config,
        progress=not args.no_progress,
        jobs=args.jobs,
        cluster=cluster_options(args),
    )
