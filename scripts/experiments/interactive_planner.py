"""Evaluate the interactive planner (route hypotheses + reactive SVs) with a proposer.

Drives episodes with a proposer (a ``.pt`` checkpoint, or ``idle`` for none: IDLE is
proposed at every decision) whose proposal the
:class:`~intent_decision.planning.interactive.InteractivePlanner` replaces by the first
maneuver of its best maneuver sequence (the proposal only breaks ties). No simulator copy,
no true routes: the planner sees the vehicle table and the static map.

Usage::

    python scripts/experiments/interactive_planner.py CKPT|idle --scenario intersection_v0 \\
        --episodes 100 [--seed 900000] [--table2] [--no-reactions] [--no-hypotheses] \\
        [--hypotheses] [--true-routes] \\
        [--set key=value ...] [--out OUT.json]

``--set`` overrides :class:`InteractiveConfig` fields (numbers, booleans, tuples of ints
as ``1:3:8``). ``--true-routes`` is a privileged diagnostic: each SV's route hypotheses are
replaced by its true route, read from the simulator at every decision (a row to read
beside ``lookahead``, not a planner). Without ``--table2`` the seeds must be validation seeds
(:func:`~intent_decision.seeding.check_validation_seeds`); with it, Table II's
10000..10099.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import simulator_vehicles, true_branch

from intent_decision.evaluation.evaluate import run_episode
from intent_decision.evaluation.metrics import format_summary, summarize, table_row
from intent_decision.evaluation.policy_specs import load_policy
from intent_decision.planning.interactive import InteractiveConfig, InteractivePolicy
from intent_decision.planning.traffic import TrafficParams
from intent_decision.scenarios import get_scenario, make_env, scenario_names
from intent_decision.seeding import TABLE2_SEEDS, check_eval_seeds, check_validation_seeds


def parse_fields(items: list[str], cls, flag: str) -> dict:
    """``["key=value", ...]`` -> keyword arguments of dataclass ``cls`` (numbers,
    booleans, ``none`` for an optional field, tuples of ints as ``1:3:8``)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"{flag} {item!r}: use key=value with key in {', '.join(fields)}")
        default = getattr(cls(), key)
        if value.lower() == "none" and "None" in str(fields[key].type):
            out[key] = None
        elif isinstance(default, bool):
            out[key] = value.lower() in ("1", "true", "yes")
        elif isinstance(default, tuple):
            out[key] = tuple(int(x) for x in value.split(":"))
        elif isinstance(default, int):
            out[key] = int(value)
        else:
            out[key] = float(value)
    return out


def parse_sets(items: list[str]) -> dict:
    """``["key=value", ...]`` -> InteractiveConfig keyword arguments."""
    return parse_fields(items, InteractiveConfig, "--set")


class TrueRoutes:
    """Privileged: wraps a planner's route belief so that each SV's hypotheses are its
    true route only (the simulator's ``route``, read from ``env`` at every decision)."""

    def __init__(self, planner, env) -> None:
        self.env, self.road = env, planner.road
        self._update = planner.belief.update
        planner.belief.update = self.update

    def update(self, table: np.ndarray):
        hyps, off_map = self._update(table)
        vehicles = simulator_vehicles(self.env)
        out = []
        for h in hyps:
            k = true_branch(self.road, h.branches, vehicles.get(h.vid))
            if k is not None:
                h = type(h)(
                    h.row,
                    h.vid,
                    [h.branches[k]],
                    np.ones(1),
                    h.s0[k : k + 1],
                    h.lat0[k : k + 1],
                    h.speed,
                )
            out.append(h)
        return out, off_map


def parse_traffic(items: list[str]) -> dict:
    """``["key=value", ...]`` -> TrafficParams keyword arguments."""
    return parse_fields(items, TrafficParams, "--traffic")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("proposer", help="a .pt checkpoint, or 'idle' (no proposer)")
    parser.add_argument("--scenario", required=True, choices=scenario_names())
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument(
        "--seed", type=int, default=None, help="first seed (900000; --table2: 10000)"
    )
    parser.add_argument("--table2", action="store_true", help="Table II's seeds 10000..")
    parser.add_argument("--no-reactions", action="store_true", help="SVs at constant speed")
    parser.add_argument("--no-hypotheses", action="store_true", help="most likely route only")
    parser.add_argument(
        "--hypotheses", action="store_true", help="route hypotheses (contingent, see --set)"
    )
    parser.add_argument(
        "--true-routes", action="store_true", help="privileged: each SV on its true route"
    )
    parser.add_argument("--set", nargs="*", default=[], help="InteractiveConfig key=value")
    parser.add_argument(
        "--traffic", nargs="*", default=[], help="TrafficParams key=value (the SVs' model)"
    )
    parser.add_argument("--out", default=None, help="write the report JSON here")
    args = parser.parse_args(argv)
    seed = args.seed if args.seed is not None else (TABLE2_SEEDS.start if args.table2 else 900000)
    try:
        if args.table2:
            check_eval_seeds(seed, args.episodes)
        else:
            check_validation_seeds(seed, args.episodes)
        overrides = parse_sets(args.set)
        traffic = parse_traffic(args.traffic)
    except ValueError as exc:
        parser.error(str(exc))
    if args.no_reactions:
        overrides["reactive"] = False
    if args.no_hypotheses:
        overrides["hypotheses"] = False
    if args.hypotheses:
        overrides["hypotheses"] = True
    if traffic:
        overrides["traffic"] = dataclasses.replace(
            TrafficParams.for_scenario(args.scenario), **traffic
        )
    config = InteractiveConfig.for_scenario(args.scenario, **overrides)
    proposer = None if args.proposer == "idle" else load_policy(args.proposer, args.scenario)
    policy = InteractivePolicy(args.scenario, proposer, config)
    sc = get_scenario(args.scenario)
    env = make_env(args.scenario)
    if args.true_routes:
        TrueRoutes(policy.planner, env)
    seeds = range(seed, seed + args.episodes)
    started = time.perf_counter()
    results = []
    bar = tqdm(seeds, desc=f"interactive {args.scenario}", file=sys.stderr)
    for s in bar:
        results.append(run_episode(env, policy, s))
        outcomes = [r.outcome for r in results]
        bar.set_postfix(succ=outcomes.count("success"), col=outcomes.count("collision"))
    env.close()
    wall = time.perf_counter() - started
    summary = summarize(results, sc.t_min, sc.t_max)
    stats = policy.planner.stats
    lat = np.asarray(stats.latency_s) * 1e3  # [ms]
    latency = {
        "mean_ms": float(lat.mean()),
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": float(np.percentile(lat, 99)),
        "max_ms": float(lat.max()),
    }
    print(format_summary(summary))
    print(table_row(policy.name, summary))
    print(
        f"decisions {stats.decisions}, overrides {stats.overrides}, all-unsafe "
        f"{stats.all_unsafe}, worlds/decision {stats.worlds / max(stats.decisions, 1):.2f}, "
        f"latency mean {latency['mean_ms']:.1f} p50 {latency['p50_ms']:.1f} "
        f"p99 {latency['p99_ms']:.1f} ms, wall {wall:.0f} s"
    )
    if args.out:
        cfg = dataclasses.asdict(config)
        report = {
            "proposer": args.proposer,
            "true_routes": bool(args.true_routes),
            "traffic": args.traffic,
            "scenario": args.scenario,
            "seeds": {"first": seed, "count": args.episodes},
            "config": cfg,
            "summary": summary,
            "table_row": table_row(policy.name, summary),
            "planner": {
                "decisions": stats.decisions,
                "overrides": stats.overrides,
                "all_unsafe": stats.all_unsafe,
                "worlds_per_decision": stats.worlds / max(stats.decisions, 1),
                "latency": latency,
            },
            "episodes": [r.to_dict() for r in results],
        }
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
