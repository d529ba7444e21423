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
1``, evaluation range only); an evaluation report of the same checkpoint file (by
SHA-256), episodes and policy is reused. Outputs under ``--out``:

* ``table2.csv`` and ``table2.md`` (:mod:`intent_decision.evaluation.tables`: the
  statistics over seeds and the tables);
* ``eval/<scenario>/<method>_seed<K>.json``: every evaluation report;
* ``curves_<scenario>.png``: learning curves of all methods (where metrics exist).

The plan, the run dirs and the checkpoint layout: :mod:`intent_decision.distributed.plan`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from intent_decision.cli_args import Command, add_commands, forwarded
from intent_decision.distributed.plan import (
    find_checkpoints,
    load_plan,
    train_budget,
    train_plan,
)
from intent_decision.evaluation.tables import (
    load_paper_table,
    render_markdown,
    table_row,
    write_table_csv,
)
from intent_decision.methods import METHODS, REGISTRY, TRAINED

if TYPE_CHECKING:
    from intent_decision.distributed.executor import ClusterOptions

# --------------------------------------------------------------------------- evaluation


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


# --------------------------------------------------------------------------- curves


def plot_curves(
    checkpoints_dir: Path, scenarios: Sequence[str], out_dir: Path, methods=METHODS
) -> list[Path]:
    """``curves_<scenario>.png``: learning curves of every method (mean over its training
    seeds with a min-max band), from the ``*.metrics.csv`` shipped next to the checkpoints."""
    from intent_decision.learning.plot import plot_groups
    from intent_decision.scenarios import get_scenario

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
        step_s = 1.0 / get_scenario(scenario).policy_frequency  # [s] per env step
        title = f"{scenario}: learning curves (Savitzky-Golay smoothed)"
        plot_groups(runs, out, title=title, step_s=step_s)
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
    add_commands(subparsers, REPRODUCE)


def _arguments(p: argparse.ArgumentParser) -> None:
    from intent_decision.distributed.executor import add_cluster_arguments
    from intent_decision.scenarios import scenario_names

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


#: The options that :func:`reproduce` takes by the same name.
_SAME_NAMES = ("quick", "scenarios", "episodes", "seed", "out", "checkpoints", "runs", "methods")
_SAME_NAMES += ("config", "jobs")


def _reproduce(args: argparse.Namespace) -> dict[str, Any]:
    from intent_decision.distributed.executor import cluster_options

    return reproduce(
        **forwarded(args, *_SAME_NAMES),
        progress=not args.no_progress,
        cluster=cluster_options(args),
    )


REPRODUCE = Command(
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
    arguments=_arguments,
    run=_main,
)
