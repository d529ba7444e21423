"""Per-decision latency of the interactive planner (8 SVs, one CPU thread).

One decision is :meth:`~intent_decision.planning.interactive.InteractivePlanner.choose`
on a vehicle table: the SVs' route belief, the ego's maneuver sequences, the SVs' reactive
rollouts against each of them (in every world the configuration keeps) and the
collision test at every simulation frame. The tables are those of real episodes of the
scenario (the planner with the default configuration driving, proposer IDLE, validation
seeds 900000..), replayed in order, each planner reset at every episode start; the
configurations take turns in blocks of 50 decisions after 100 warm-up decisions each.
Target: p99 <= 20 ms (the decision period is 200 ms).

Usage: ``python bench/bench_interactive.py [--scenario intersection_v1] [--decisions 1000]
[--compare key=value,key=value ...]`` (each ``--compare`` entry is one more
configuration: :class:`~intent_decision.planning.interactive.InteractiveConfig` fields as
in an ``interactive:`` policy spec).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from intent_decision.evaluation.policy_specs import parse_interactive_spec
from intent_decision.maneuvers import IDLE
from intent_decision.planning.interactive import InteractiveConfig, InteractivePlanner
from intent_decision.scenarios import make_env, scenario_names


def episode_tables(scenario: str, n: int) -> list[tuple[bool, np.ndarray]]:
    """At least ``n`` tables ``(episode_start, table)`` of episodes the planner drives."""
    env = make_env(scenario)
    planner = InteractivePlanner(scenario)
    out: list[tuple[bool, np.ndarray]] = []
    seed = 900000
    while len(out) < n:
        table, _ = env.reset(seed=seed)
        planner.reset()
        first = True
        while True:
            out.append((first, table.copy()))
            first = False
            table, _, term, trunc, _ = env.step(planner.choose(table, IDLE))
            if term or trunc:
                break
        seed += 1
    env.close()
    return out


def measure(planners: dict, tables: list, decisions: int, block: int = 50) -> dict:
    """Latencies [ms] per configuration, taking turns in blocks of ``block``."""
    lat: dict[str, list[float]] = {name: [] for name in planners}
    pos = dict.fromkeys(planners, 0)

    def run(name: str, count: int, keep: bool) -> None:
        planner = planners[name]
        for _ in range(count):
            start, table = tables[pos[name] % len(tables)]
            pos[name] += 1
            if start:
                planner.reset()
            t0 = time.perf_counter()
            planner.choose(table, IDLE)
            if keep:
                lat[name].append((time.perf_counter() - t0) * 1e3)

    for name in planners:
        run(name, 100, keep=False)
    while min(len(v) for v in lat.values()) < decisions:
        for name in planners:
            run(name, block, keep=True)
    return {name: np.asarray(v[:decisions]) for name, v in lat.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="intersection_v1", choices=scenario_names())
    parser.add_argument("--decisions", type=int, default=1000)
    parser.add_argument(
        "--compare", nargs="*", default=[], help="more configurations: key=value,key=value"
    )
    args = parser.parse_args(argv)
    if args.decisions < 1:
        parser.error(f"--decisions must be >= 1, got {args.decisions}")
    configs = {"default": InteractiveConfig.for_scenario(args.scenario)}
    for options in args.compare:
        try:
            configs[options] = parse_interactive_spec(f"interactive:x,{options}")[1]
        except ValueError as exc:
            parser.error(str(exc))
    tables = episode_tables(args.scenario, max(100, args.decisions // 2))
    planners = {name: InteractivePlanner(args.scenario, cfg) for name, cfg in configs.items()}
    lat = measure(planners, tables, args.decisions)
    print(
        f"{args.scenario}: {args.decisions} decisions per configuration "
        f"({len(tables)} episode tables), one thread"
    )
    for name, v in lat.items():
        print(
            f"  {name:40s} median {np.median(v):6.2f} ms  p99 {np.percentile(v, 99):6.2f} ms  "
            f"max {v.max():6.2f} ms"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
