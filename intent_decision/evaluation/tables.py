"""The tables of ``intent-decision reproduce``: statistics over seeds and their outputs.

Per method and scenario, the per-seed success rate, efficiency and safety are
aggregated over seeds (:func:`aggregate`): mean, sample std and a 95 % interval (Student
t over the seed means for >= 2 seeds; for a single seed, the episode-level interval of
:func:`intent_decision.evaluation.metrics.summarize`: Wilson for rates, Student t for
efficiency). Outputs:

* ``table2.csv`` (:func:`write_table_csv`): one row per method x scenario (percentages,
  :func:`table_row`);
* ``table2.md`` (:func:`render_markdown`): the overview in the paper's layout, then per
  scenario the rows next to the paper's numbers (``results/paper_table2.csv``, a copy of
  the paper's Table II shipped with the repository; its "PPO" row is shown against both
  ``ppo_ablation`` and ``sb3_ppo``), the paired differences in success over the same
  episodes (:func:`paired_differences`, exact McNemar test) and the reference policies
  (:func:`reference_rows`).
"""

from __future__ import annotations

import csv
import json
import math
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from intent_decision.methods import METHODS, REGISTRY

#: Paired comparisons of the table (over the same evaluation episodes): (a, b) -> a - b.
PAIRS: tuple[tuple[str, str], ...] = (
    ("ours", "ppo_ablation"),
    ("ours_shield", "ours"),
    ("ours_plan", "ours"),
    ("ours_plan_shield", "ours_plan"),
    ("ours_plan_shield", "ours_shield"),
    ("ours_plan", "ppo_ablation_plan"),
    ("sb3_ppo_plan", "sb3_ppo"),
    ("sb3_ppo_plan", "ppo_ablation_plan"),
    ("sb3_ppo_plan", "ours_plan"),
    ("sb3_ppo_plan", "ours_plan_shield"),
    ("ours_teacher", "ours_plan"),
    ("ours_teacher_shield", "ours_plan_shield"),
    ("ours_plan_interactive", "ours_plan_shield"),
    ("ours_plan_interactive", "ours_plan"),
)
#: Reference policies shown beside the learned rows (``results/reference/``).
REFERENCES: tuple[str, ...] = ("idle", "gap", "lookahead", "lookahead_cv")
#: Paper Table II row compared against each of our methods.
PAPER_ROW: dict[str, str] = {name: m.paper_row for name, m in REGISTRY.items()}
METRICS: tuple[str, ...] = ("success", "efficiency", "safety")
_SUMMARY_KEY = {"success": "success_rate", "efficiency": "efficiency", "safety": "safety"}
_SUMMARY_CI = {"success": "success_ci", "efficiency": "efficiency_ci", "safety": "safety_ci"}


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


# --------------------------------------------------------------------------- paper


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


# --------------------------------------------------------------------------- statistics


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
        from scipy import stats  # here: importing it costs ~1 s at the CLI's start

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


def paired_success(files: Sequence[tuple[Path, Path]]) -> dict[str, Any] | None:
    """Success of a minus b over the episodes the evaluation reports of each pair
    ``(report of a, report of b)`` share (by episode seed), with the exact McNemar test on
    the discordant episodes (two-sided p): ``{episodes, diff [points], only_a, only_b,
    p}``; None when they share no episode."""
    from scipy.stats import binomtest

    pairs_ab = []
    for path_a, path_b in files:
        ea = {e["seed"]: e["success"] for e in json.loads(Path(path_a).read_text())["episodes"]}
        eb = {e["seed"]: e["success"] for e in json.loads(Path(path_b).read_text())["episodes"]}
        pairs_ab += [(ea[k], eb[k]) for k in sorted(ea.keys() & eb.keys())]
    if not pairs_ab:
        return None
    only_a = sum(1 for x, y in pairs_ab if x and not y)
    only_b = sum(1 for x, y in pairs_ab if y and not x)
    n = len(pairs_ab)
    p_value = binomtest(only_a, only_a + only_b, 0.5).pvalue if only_a + only_b else 1.0
    return {
        "episodes": n,
        "diff": 100.0 * (only_a - only_b) / n,
        "only_a": only_a,
        "only_b": only_b,
        "p": float(p_value),
    }


def paired_differences(
    out_dir: Path, scenarios: Sequence[str], pairs: Sequence[tuple[str, str]] = PAIRS
) -> list[dict[str, Any]]:
    """:func:`paired_success` of method a against method b on each scenario, over the same
    evaluation episodes of the same training seeds
    (``<out>/eval/<scenario>/<method>_seed<K>.json``)."""
    rows = []
    for a, b in pairs:
        for scenario in scenarios:
            folder = Path(out_dir) / "eval" / scenario
            files = []
            for path_a in sorted(folder.glob(f"{a}_seed*.json")):
                path_b = folder / path_a.name.replace(f"{a}_seed", f"{b}_seed", 1)
                if path_b.is_file():
                    files.append((path_a, path_b))
            result = paired_success(files)
            if result is not None:
                rows.append({"a": a, "b": b, "scenario": scenario, **result})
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
